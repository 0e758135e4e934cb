"""What the robot-proxy tests share: the token, a client connected to a server, a free
port (the ``serve`` fixture is in this folder's conftest.py)."""

import socket

from imle_gym.envs.real_robot import RealRobotEnv

TOKEN = "test-token-0123"


def connect(server, **kwargs) -> RealRobotEnv:
    return RealRobotEnv(server.endpoint, token=kwargs.pop("token", TOKEN), **kwargs)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
