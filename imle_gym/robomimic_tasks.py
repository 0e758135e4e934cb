"""The five robomimic tasks: robosuite name, horizon, observation keys and cameras, and
robomimic's own settings for all of them (20 Hz, its arm controller).

Plain data with no robosuite import, so demo files can be read and checked where
robosuite is not installed. Both the demo store (``imle_gym.demos``) and the envs
(``imle_gym.envs.robomimic``) read it; neither imports the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from imle_gym.errors import MissingKey

#: The arm controller of robomimic's datasets, in the old (robosuite <= 1.4) format.
ROBOMIMIC_OSC_POSE: dict[str, Any] = {
    "type": "OSC_POSE", "input_max": 1, "input_min": -1,
    "output_max": [0.05, 0.05, 0.05, 0.5, 0.5, 0.5],
    "output_min": [-0.05, -0.05, -0.05, -0.5, -0.5, -0.5],
    "kp": 150, "damping": 1, "impedance_mode": "fixed", "kp_limits": [0, 300],
    "damping_limits": [0, 10], "position_limits": None, "orientation_limits": None,
    "uncouple_pos_ori": True, "control_delta": True, "interpolation": None, "ramp_ratio": 0.2,
}
#: robosuite 1.4 two-arm configuration names -> 1.5 names.
ENV_CONFIGURATIONS = {"single-arm-opposed": "opposed", "single-arm-parallel": "parallel",
                      "bimanual": "default"}
#: robomimic's settings for every task: 20 Hz, sparse reward, its OSC_POSE controller.
ROBOMIMIC_DEFAULTS: dict[str, Any] = {"control_freq": 20, "reward_shaping": False}


@dataclass(frozen=True)
class Task:
    env_id: str  # our id, e.g. "imle/Lift-v0"
    robosuite_name: str  # robosuite's env name, as robomimic's env_args["env_name"] has it
    horizon: int  # episode steps at 20 Hz (the paper's table)
    n_robots: int
    cameras: tuple[str, ...]  # robosuite camera names for pixel observations
    render_camera: str

    @property
    def low_dim_keys(self) -> tuple[str, ...]:
        """robomimic's low-dim observation keys, in the order ``state`` concatenates them."""
        per_robot = ("eef_pos", "eef_quat", "gripper_qpos")
        return tuple(f"robot{i}_{k}" for i in range(self.n_robots) for k in per_robot) + (
            "object",)

    @property
    def image_keys(self) -> tuple[str, ...]:
        return tuple(f"{c}_image" for c in self.cameras)


TASKS: dict[str, Task] = {t.env_id: t for t in (
    Task("imle/Lift-v0", "Lift", 400, 1, ("agentview", "robot0_eye_in_hand"), "agentview"),
    Task("imle/Can-v0", "PickPlaceCan", 400, 1, ("agentview", "robot0_eye_in_hand"),
         "agentview"),
    Task("imle/Square-v0", "NutAssemblySquare", 400, 1, ("agentview", "robot0_eye_in_hand"),
         "agentview"),
    Task("imle/ToolHang-v0", "ToolHang", 700, 1, ("sideview", "robot0_eye_in_hand"),
         "sideview"),
    Task("imle/Transport-v0", "TwoArmTransport", 700, 2,
         ("shouldercamera0", "shouldercamera1", "robot0_eye_in_hand", "robot1_eye_in_hand"),
         "agentview"),
)}
BY_ROBOSUITE_NAME = {t.robosuite_name: t for t in TASKS.values()}


def task_for(name: str) -> Task:
    """The task for our env id or robosuite's env name; a clear error for anything else."""
    if name in TASKS:
        return TASKS[name]
    if name in BY_ROBOSUITE_NAME:
        return BY_ROBOSUITE_NAME[name]
    raise MissingKey(f"{name!r} is not a robomimic task here; known: "
                     f"{sorted(BY_ROBOSUITE_NAME)} (robosuite names) or {sorted(TASKS)}")


def flat_state(obs: dict[str, np.ndarray], task: Task) -> np.ndarray:
    """Concatenate the low-dim keys into the ``state`` vector (last axis), as float32."""
    missing = [k for k in task.low_dim_keys if k not in obs]
    if missing:
        raise MissingKey(f"{task.env_id} state needs observation keys {list(task.low_dim_keys)}; "
                         f"missing {missing} (the file has {sorted(obs)})")
    return np.concatenate([np.asarray(obs[k], np.float32) for k in task.low_dim_keys], axis=-1)


#: Values per robot of the per-robot low-dim keys (eef_pos, eef_quat xyzw, gripper_qpos).
ROBOT_KEY_SIZES = (3, 4, 2)


def split_state(state: np.ndarray, task: Task) -> dict[str, np.ndarray]:
    """The inverse of :func:`flat_state`: the ``state`` vector(s) (last axis) back into
    robomimic's low-dim keys; ``object`` takes what the robots' keys leave."""
    state = np.asarray(state, np.float32)
    robot_size = sum(ROBOT_KEY_SIZES) * task.n_robots
    if state.shape[-1] <= robot_size:
        raise MissingKey(f"a {task.env_id} state has more than {robot_size} values "
                         f"(robots, then object), got {state.shape[-1]}")
    sizes = list(ROBOT_KEY_SIZES) * task.n_robots + [state.shape[-1] - robot_size]
    parts = np.split(state, np.cumsum(sizes)[:-1], axis=-1)
    return dict(zip(task.low_dim_keys, parts))
