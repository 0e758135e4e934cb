"""LeRobot's hardware behind our robot link: any LeRobot robot (``lerobot_robot_*``
plugins included) as a :class:`~imle_gym.real.driver.RobotDriver` for ``imle serve
--driver lerobot:TYPE``, and any LeRobot teleoperator (a leader arm) as the demo source
of ``imle record --teleop lerobot:TYPE``. Needs LeRobot's package (its own venv,
docs/envs/lerobot.md).

LeRobot's robots name their features (``shoulder_pan.pos`` ..., cameras by name) and give
no action limits, which our safety layer needs: they come from the user (a JSON file or
a dict ``{name: [low, high]}``) or, for motors whose normalisation fixes the range
(LeRobot's ``RANGE_M100_100`` and ``RANGE_0_100``), from the robot's motor bus. The
server refuses to start without a limit for every action.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from imle_gym.errors import InvalidInput
from imle_gym.real.driver import RobotDriver


def _lerobot():
    try:
        from lerobot.utils.import_utils import register_third_party_plugins
    except ImportError as err:
        raise InvalidInput("lerobot:TYPE needs LeRobot's package: install it in its own "
                           "venv (docs/envs/lerobot.md)") from err
    register_third_party_plugins()  # lerobot_robot_* / lerobot_teleoperator_* plugins


def _config(base, kind: str, type_name: str, options: dict[str, Any]):
    """LeRobot's config of ``type_name`` (a robot or teleoperator), parsed from
    ``key=value`` options by LeRobot's own parser (draccus), as its CLIs parse them."""
    import draccus

    known = sorted(base.get_known_choices())
    if type_name not in known:
        raise InvalidInput(f"no LeRobot {kind} type {type_name!r} is installed here (known: "
                           f"{', '.join(known) or 'none'}); install its package, e.g. pip "
                           f"install lerobot_{kind}_{type_name}")
    cls = base.get_choice_class(type_name)
    args = [f"--{k}={v if isinstance(v, str) else json.dumps(v)}" for k, v in options.items()]
    try:
        return draccus.parse(config_class=cls, args=args)
    except SystemExit as err:  # draccus prints the reason and exits
        raise InvalidInput(f"bad options {options} for LeRobot {kind} {type_name!r}") from err


def read_limits(limits: str | Path | dict | None) -> dict[str, tuple[float, float]]:
    """``{action name: (low, high)}`` from a dict or a JSON file of ``{name: [low, high]}``."""
    if limits is None:
        return {}
    if not isinstance(limits, dict):
        path = Path(limits)
        if not path.exists():
            raise InvalidInput(f"action limits file {path} does not exist")
        try:
            limits = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise InvalidInput(f"{path} is not valid JSON ({err}); write "
                               '{"name": [low, high], ...}') from err
    out = {}
    for name, pair in limits.items():
        low, high = (float(v) for v in pair)
        if not low < high:
            raise InvalidInput(f"action limit of {name!r}: low {low} must be below high {high}")
        out[name] = (low, high)
    return out


def limits_from_motors(robot) -> dict[str, tuple[float, float]]:
    """Limits of ``<motor>.pos`` actions whose normalisation fixes their range."""
    from lerobot.motors import MotorNormMode

    fixed = {MotorNormMode.RANGE_M100_100: (-100.0, 100.0), MotorNormMode.RANGE_0_100: (0.0, 100.0)}
    motors = getattr(getattr(robot, "bus", None), "motors", None) or {}
    return {f"{name}.pos": fixed[m.norm_mode] for name, m in motors.items()
            if m.norm_mode in fixed}


class LeRobotDriver(RobotDriver):
    """A LeRobot robot served by ``imle serve --driver lerobot:TYPE [key=value ...]``.

    Observations: the robot's scalar features as one vector (``state``; ``agent_pos``
    beside cameras, as LeRobot's datasets name them) and each camera as an image.
    Actions: the robot's action features, in their order, bounded by ``action_limits``.
    ``hold()`` commands the current position (where each action names an observed
    feature, as position-controlled arms do) and ``home()`` holds too: moving a real arm
    to a start pose is yours to do slowly, before serving.
    """

    def __init__(self, robot_type: str, action_limits: str | dict | None = None,
                 control_hz: float = 30.0, max_episode_steps: int | None = None,
                 **options: Any) -> None:
        _lerobot()
        from lerobot.robots import RobotConfig, make_robot_from_config

        self.robot = make_robot_from_config(_config(RobotConfig, "robot", robot_type, options))
        self.control_hz, self.max_episode_steps = float(control_hz), max_episode_steps
        features = self.robot.observation_features
        self.vector_names = [k for k, v in features.items() if not isinstance(v, tuple)]
        self.cameras = {k: tuple(v) for k, v in features.items() if isinstance(v, tuple)}
        self.action_names = list(self.robot.action_features)
        limits = {**limits_from_motors(self.robot), **read_limits(action_limits)}
        missing = [n for n in self.action_names if n not in limits]
        if missing:
            raise InvalidInput(
                f"no action limits for {missing} of LeRobot robot {robot_type!r}: LeRobot gives "
                "none and the server needs them; pass action_limits=FILE.json "
                '({"name": [low, high], ...})')
        bounds = np.array([limits[n] for n in self.action_names], np.float32)
        self.action_space = spaces.Box(bounds[:, 0], bounds[:, 1], dtype=np.float32)
        vector = spaces.Box(-np.inf, np.inf, (len(self.vector_names),), np.float32)
        if self.cameras:
            self.obs_key = "agent_pos"
            self.observation_space = spaces.Dict({"agent_pos": vector, **{
                cam: spaces.Box(0, 255, shape, np.uint8) for cam, shape in self.cameras.items()}})
        else:
            self.obs_key, self.observation_space = "state", vector
        self.robot.connect()
        self._last: dict[str, Any] = {}

    def observe(self) -> tuple[Any, dict[str, Any]]:
        raw = self.robot.get_observation()
        self._last = raw
        vector = np.array([raw[n] for n in self.vector_names], np.float32)
        if not self.cameras:
            return vector, {"timestamp": time.time()}
        obs = {"agent_pos": vector, **{c: np.asarray(raw[c], np.uint8) for c in self.cameras}}
        return obs, {"timestamp": time.time()}

    def act(self, action: np.ndarray) -> None:
        self.robot.send_action({n: float(a) for n, a in zip(self.action_names, action)})

    def hold_action(self) -> np.ndarray | None:
        if not set(self.action_names) <= set(self.vector_names):
            return None  # actions that are not observed positions: nothing to hold to
        raw = self._last or self.robot.get_observation()
        held = np.array([raw[n] for n in self.action_names], np.float32)
        return np.clip(held, self.action_space.low, self.action_space.high)

    def hold(self) -> None:
        self._last = self.robot.get_observation()
        held = self.hold_action()
        if held is not None:
            self.act(held)

    def home(self, seed: int | None = None) -> None:
        self.hold()

    def close(self) -> None:
        if self.robot.is_connected:
            self.robot.disconnect()


class LeRobotTeleop:
    """A LeRobot teleoperator (a leader arm) as the source of ``imle record``: its
    action, in the served robot's action order (``action_names`` of the server). An
    episode ends after ``episode_steps`` steps, or where the server truncates it."""

    def __init__(self, teleop_type: str, action_names: list[str],
                 episode_steps: int | None = None, **options: Any) -> None:
        _lerobot()
        from lerobot.teleoperators import TeleoperatorConfig, make_teleoperator_from_config

        config = _config(TeleoperatorConfig, "teleoperator", teleop_type, options)
        self.device = make_teleoperator_from_config(config)
        missing = [n for n in action_names if n not in self.device.action_features]
        if missing:
            raise InvalidInput(f"LeRobot teleoperator {teleop_type!r} gives no {missing} of the "
                               f"robot's actions (it gives {list(self.device.action_features)})")
        self.action_names = list(action_names)
        self.episode_steps, self.steps = episode_steps, 0
        self.device.connect()

    def reset(self, seed: int | None) -> None:
        """A person moves the leader arm: only the episode's step count restarts."""
        self.steps = 0

    def act(self, obs) -> np.ndarray | None:
        if self.episode_steps is not None and self.steps >= self.episode_steps:
            return None
        self.steps += 1
        action = self.device.get_action()
        return np.array([action[n] for n in self.action_names], np.float32)

    def close(self) -> None:
        if self.device.is_connected:
            self.device.disconnect()
