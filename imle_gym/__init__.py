"""imle_gym: Gymnasium environments, scripted experts and HDF5 demos for imitation learning.

Importing the package registers every environment under the ``imle/`` namespace::

    import gymnasium as gym
    import imle_gym  # noqa: F401
    env = gym.make("imle/PushT-v0", obs_type="pixels", render_mode="rgb_array")
"""

from __future__ import annotations

import os

import gymnasium as gym

if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")  # headless MuJoCo rendering (read at its import)

from imle_gym.robomimic_tasks import ROBOMIMIC_DEFAULTS  # noqa: E402
from imle_gym.robomimic_tasks import TASKS as ROBOMIMIC_TASKS  # noqa: E402

__version__ = "0.1.0"

#: Every environment of the pack: id -> (entry point, max_episode_steps, extra to install,
#: keyword arguments the id fixes).
ENVS: dict[str, tuple[str, int | None, str, dict]] = {
    "imle/PushT-v0": ("imle_gym.envs.pusht:PushTEnv", 300, "pusht", {}),
    "imle/UR3BlockPush-v0": ("imle_gym.envs.ur3:UR3BlockPushEnv", 350, "mujoco", {}),
    "imle/Kitchen-v0": ("imle_gym.envs.kitchen:KitchenEnv", 280, "kitchen", {}),
    # The server says the episode length; the env truncates itself.
    "imle/RealRobot-v0": ("imle_gym.envs.real_robot:RealRobotEnv", None, "real", {}),
    **{task.env_id: ("imle_gym.envs.robomimic.env:RobomimicEnv", task.horizon, "robomimic",
                     {"task": task.robosuite_name}) for task in ROBOMIMIC_TASKS.values()},
}


#: Control rate (Hz) of each simulated env, the same as its ``metadata["render_fps"]``
#: (tests/imle_gym/test_registration.py checks it), so that a demo file's rate is known
#: without building its env (whose extra may not be installed): LeRobot export, timing.
CONTROL_HZ: dict[str, float] = {
    "imle/PushT-v0": 10.0,
    "imle/UR3BlockPush-v0": 10.0,
    "imle/Kitchen-v0": 12.0,
    **{task.env_id: float(ROBOMIMIC_DEFAULTS["control_freq"])
       for task in ROBOMIMIC_TASKS.values()},
}


def _register_all() -> None:
    for env_id, (entry_point, max_steps, _extra, kwargs) in ENVS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, max_episode_steps=max_steps,
                         kwargs=kwargs)


def make(env_id: str, **kwargs) -> gym.Env:
    """``gym.make`` with an error that lists this pack's envs and names the missing extra."""
    if env_id not in gym.registry:
        known = ", ".join(sorted(ENVS))
        raise gym.error.UnregisteredEnv(
            f"unknown env id {env_id!r}; imle_gym provides: {known}"
        )
    from imle_gym.errors import MissingExtra

    try:
        return gym.make(env_id, **kwargs)
    except MissingExtra:
        raise
    except ImportError as err:
        extra = ENVS.get(env_id, ("", 0, "all", {}))[2]
        raise MissingExtra(f"{env_id} needs the package {err.name or err}: pip install -e "
                           f"'.[{extra}]' -c constraints.txt") from err


_register_all()
