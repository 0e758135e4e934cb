"""What a robot must provide to be served: the :class:`RobotDriver` interface, and a
:class:`SimDriver` that serves any ``imle/`` env as if it were a robot."""

from __future__ import annotations

import abc
import time
from typing import Any

import numpy as np
from gymnasium import spaces

from imle_gym.envs.protocol import StatefulEnv


class RobotDriver(abc.ABC):
    """Implement this for your arm; ``imle serve --driver mymodule:MyDriver`` serves it.

    The server calls these from one thread only. ``observe`` returns the newest camera
    images and proprioception (an array or a dict of arrays matching
    ``observation_space``) and an info dict; put sensor timestamps in it
    (``info["timestamp"]``, seconds since the epoch). A real robot has no reward: leave
    ``reward``/``terminated`` out of info, or compute a task signal if you have one.
    """

    observation_space: spaces.Space
    action_space: spaces.Box
    #: Control rate the server's loop keeps in real-time mode.
    control_hz: float = 10.0
    #: Steps after which the client's episode is truncated (None: never).
    max_episode_steps: int | None = None
    #: Demo-file key of a Box observation (Dict observations keep their own keys).
    obs_key: str = "obs"
    #: The env a recorded demo file should name (None: ``imle/RealRobot-v0``).
    env_id: str | None = None
    env_kwargs: dict[str, Any] | None = None

    @abc.abstractmethod
    def observe(self) -> tuple[Any, dict[str, Any]]:
        """The newest observation and an info dict (with a ``timestamp``)."""

    @abc.abstractmethod
    def act(self, action: np.ndarray) -> None:
        """Command the robot; the server has already checked and limited the action."""

    @abc.abstractmethod
    def home(self, seed: int | None = None) -> None:
        """Move to the start pose of an episode (a sim may use ``seed`` for its start)."""

    @abc.abstractmethod
    def hold(self) -> None:
        """Stop in place now: the watchdog and the emergency stop call this."""

    def hold_action(self) -> np.ndarray | None:
        """The command that keeps the robot where it is (the start of the per-step change
        limit after a reset); None if the driver cannot tell."""
        return None

    def render(self) -> np.ndarray | None:
        """An RGB frame for people to watch (None: no camera for that)."""
        return None

    def close(self) -> None:  # noqa: B027 - optional hook, a no-op by default
        """Release the hardware."""


class SimDriver(RobotDriver):
    """An ``imle/`` env served as a robot: the embedded default, and what tests run against.

    In lockstep mode (the server's ``lockstep=True``) each client step steps the sim
    once; in real-time mode the server steps it at ``control_hz`` with the newest
    command. ``hold()`` freezes the sim until the next command or reset, as brakes would.
    Rewards and termination of the sim are passed on in the info dict.
    """

    def __init__(self, env_id: str = "imle/PushT-v0", **env_kwargs: Any) -> None:
        import imle_gym

        self.env_id, self.env_kwargs = env_id, env_kwargs
        self.env = imle_gym.make(env_id, **env_kwargs)
        self.observation_space = self.env.observation_space
        self.action_space = self.env.action_space
        self.control_hz = float(self.env.metadata.get("render_fps") or 10.0)
        self.max_episode_steps = self.env.spec.max_episode_steps if self.env.spec else None
        self.obs_key = env_kwargs.get("obs_type", "state")
        self.held = True
        self._obs, self._info = None, {}
        self._last = {"reward": 0.0, "terminated": False, "truncated": False}

    def home(self, seed: int | None = None) -> None:
        self._obs, self._info = self.env.reset(seed=seed)
        self._last = {"reward": 0.0, "terminated": False, "truncated": False}
        self.held = True

    def act(self, action: np.ndarray) -> None:
        if self._obs is None:
            raise RuntimeError("SimDriver.act before home(): reset the episode first")
        self.held = False
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._obs, self._info = obs, info
        self._last = {"reward": float(reward), "terminated": bool(terminated),
                      "truncated": bool(truncated)}

    def hold(self) -> None:
        self.held = True

    def hold_action(self) -> np.ndarray | None:
        if not isinstance(self.env.unwrapped, StatefulEnv):  # an env without the extras
            return None
        return np.asarray(self.env.unwrapped.hold_action(), dtype=self.action_space.dtype)

    def observe(self) -> tuple[Any, dict[str, Any]]:
        if self._obs is None:
            self.home()
        return self._obs, {**self._info, **self._last, "timestamp": time.time(),
                           "held": self.held}

    def render(self) -> np.ndarray | None:
        return self.env.render() if self.env.render_mode == "rgb_array" else None

    def close(self) -> None:
        self.env.close()


def load_driver(spec: str, **kwargs: Any) -> RobotDriver:
    """``sim:ENV_ID`` (a SimDriver), ``lerobot:TYPE`` (a LeRobot robot,
    :class:`~imle_gym.real.lerobot_link.LeRobotDriver`) or ``package.module:ClassName``
    (yours)."""
    kind, _, rest = spec.partition(":")
    from imle_gym.errors import InvalidInput

    if not rest:
        raise InvalidInput(f"driver {spec!r}: use sim:imle/PushT-v0, lerobot:TYPE or "
                           "package.module:ClassName")
    if kind == "sim":
        return SimDriver(rest, **kwargs)
    if kind == "lerobot":
        from imle_gym.real.lerobot_link import LeRobotDriver

        return LeRobotDriver(rest, **kwargs)
    import importlib

    try:
        cls = getattr(importlib.import_module(kind), rest)
    except (ImportError, AttributeError) as err:
        raise InvalidInput(f"cannot load driver {spec!r}: {err} (is the module importable "
                           "from here, on PYTHONPATH or installed?)") from err
    driver = cls(**kwargs)
    if not isinstance(driver, RobotDriver):
        raise TypeError(f"{spec} is not a RobotDriver subclass")
    return driver
