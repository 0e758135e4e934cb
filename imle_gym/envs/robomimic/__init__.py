"""robomimic's robosuite tasks (extra ``robomimic``): envs and settings.

The task table is :mod:`imle_gym.robomimic_tasks` and ``config`` converts robomimic's
controller settings; neither imports robosuite, so robomimic files can be read and
their settings converted without it; ``env`` needs it. The env that recorded a demo
file: :func:`imle_gym.demos.make_from_demo_file`.
"""

from __future__ import annotations

from imle_gym.robomimic_tasks import TASKS, Task, flat_state, task_for


def __getattr__(name: str):
    if name in ("RobomimicEnv", "import_robosuite"):
        from imle_gym.envs.robomimic import env

        return getattr(env, name)
    raise AttributeError(name)


__all__ = ["TASKS", "Task", "flat_state", "task_for"]
