"""robomimic's robosuite tasks (extra ``robomimic``): envs, settings, file compatibility.

``tasks`` and ``config`` import no robosuite, so robomimic files can be read and their
settings converted without it; ``env`` needs it.
"""

from __future__ import annotations

import os

from imle_gym.envs.robomimic.tasks import TASKS, Task, flat_state, task_for
from imle_gym.errors import InvalidInput


def make_from_demo_file(path: str | os.PathLike, **overrides):
    """Rebuild the env that recorded a robomimic HDF5 file, from its ``env_args``.

    Works for robomimic's own files (robosuite type, any robosuite version's controller
    format) and for files written here. ``overrides`` go to the env (``obs_type``,
    ``render_mode``...).
    """
    import imle_gym
    from imle_gym.demos import store
    from imle_gym.demos.dataset import gym_env_of

    env_id, kwargs = gym_env_of(store.read_meta(path))
    if not env_id:
        raise InvalidInput(f"{path} names no env in data.attrs['env_args']")
    return imle_gym.make(env_id, **{**kwargs, **overrides})


def __getattr__(name: str):
    if name in ("RobomimicEnv", "import_robosuite"):
        from imle_gym.envs.robomimic import env

        return getattr(env, name)
    raise AttributeError(name)


__all__ = ["TASKS", "Task", "flat_state", "task_for", "make_from_demo_file"]
