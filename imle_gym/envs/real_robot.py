"""``imle/RealRobot-v0``: a Gymnasium env whose robot is served by ``imle serve``."""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np

from imle_gym.errors import InvalidInput
from imle_gym.real import protocol
from imle_gym.real.client import RobotClient
from imle_gym.spaces_json import space_from_dict


class RealRobotEnv(gym.Env):
    """A robot over the network, with the same API as every other ``imle/`` env.

    ## Description
    Proxies ``reset``/``step`` to a robot server (``imle serve --driver ...``), which
    owns the hardware, its control loop and its safety limits. The spaces, control rate
    and episode length come from the server at connect.

    ## Action and Observation Spaces
    Whatever the served driver declares (e.g. ``SimDriver`` over ``imle/PushT-v0``:
    ``Box(0, 512, (2,))`` actions and the env's observations). The server clips actions
    to the bounds, caps their change per step if configured, and refuses NaN or inf.

    ## Rewards and Episode End
    A sim driver passes on its env's reward, ``terminated`` and ``truncated``; a real
    driver's info may carry them, else the reward is 0. Truncated after the server's
    ``max_episode_steps``, counted here.

    ## Arguments
    ``address`` (``host:port``, default ``127.0.0.1:5555``), ``token`` (default
    ``$IMLE_ROBOT_TOKEN``), ``timeout_s`` (every wait's limit, default 5),
    ``render_mode`` (``"rgb_array"``: frames from the driver's ``render``),
    ``server_key`` (the server's CURVE public key file, ``server.key``, where it was
    started with ``--curve``: the link is then encrypted; :mod:`imle_gym.real.curve`).

    Errors: :class:`~imle_gym.real.client.RobotConnectionError` when the server does not
    answer in time, :class:`~imle_gym.real.client.RobotRefused` with a ``code`` (``auth``,
    ``preempted``, ``estop``, ``bad_action``, ...) when it refuses. A new env connecting
    to the same server takes control over; this one's next request is then refused with
    ``preempted`` (see docs/envs/real_robot.md).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, address: str = f"127.0.0.1:{protocol.DEFAULT_PORT}",
                 token: str | None = None, timeout_s: float = 5.0,
                 render_mode: str | None = None,
                 server_key: str | os.PathLike | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InvalidInput(f"unknown render_mode {render_mode!r}; choose 'rgb_array' or None")
        self.render_mode = render_mode
        self.client = RobotClient(address, token, timeout_s, server_key=server_key)
        try:
            welcome = self.client.request("hello").fields
        except Exception:
            self.client.close()
            raise
        self.observation_space = space_from_dict(welcome["observation_space"])
        self.action_space = space_from_dict(welcome["action_space"])
        self.metadata = {**self.metadata, "render_fps": welcome["control_hz"]}
        self.max_episode_steps: int | None = welcome.get("max_episode_steps")
        self.server_info = welcome
        self._steps = 0
        #: When the driver took the newest observation (its clock, seconds since the epoch).
        self.observation_time: float | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        reply = self.client.request("reset", {"seed": seed})
        self._steps = 0
        return self._obs(reply), reply.fields["info"]

    def step(self, action):
        action = np.asarray(action, dtype=self.action_space.dtype)
        if action.shape != self.action_space.shape:
            raise InvalidInput(f"action has shape {action.shape}; this robot takes "
                               f"{self.action_space.shape}")
        reply = self.client.request("step", arrays={"action": action})
        info = reply.fields["info"]
        self._steps += 1
        truncated = bool(info.get("truncated", False)) or (
            self.max_episode_steps is not None and self._steps >= self.max_episode_steps)
        return (self._obs(reply), float(info.get("reward", 0.0)),
                bool(info.get("terminated", False)), truncated, info)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self.client.request("render").arrays.get("frame")

    def emergency_stop(self) -> None:
        """Latch the server's emergency stop: the robot holds, and steps and resets are
        refused (code ``estop``) until :meth:`clear_emergency_stop`. Any client may stop."""
        self.client.request("estop")

    def clear_emergency_stop(self) -> None:
        """Clear a latched emergency stop (logged on the server, with this client's name);
        only the controlling client may. The robot moves again only after a ``reset``."""
        self.client.request("clear_estop")

    def status(self) -> dict[str, Any]:
        """The server's counters: steps, refusals, watchdog trips, tick jitter."""
        return self.client.request("status").fields

    def close(self) -> None:
        client = getattr(self, "client", None)
        if client is None:
            return
        client.timeout_s = min(client.timeout_s, 1.0)
        try:
            client.request("bye")
        except Exception:  # noqa: BLE001 - the server may already be gone
            pass
        client.close()
        self.client = None

    def _obs(self, reply: protocol.Message):
        self.observation_time = reply.fields.get("timestamp")
        obs = protocol.join_obs(reply.arrays)
        if isinstance(obs, dict):  # the space's key order
            return {k: obs[k] for k in self.observation_space.spaces}
        return obs
