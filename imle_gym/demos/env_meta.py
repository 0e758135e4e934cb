"""What a demo file says about its env (``data.attrs["env_args"]``), read in one place.

The store, the loader, rendering and replay all need "which env is this file of"; this
module answers it from the file's metadata alone, so none of them imports another for it.
"""

from __future__ import annotations

from typing import Any

from imle_gym.errors import InvalidInput
from imle_gym.robomimic_tasks import task_for

#: ``env_args["type"]`` values: a Gymnasium env of ours, or a robosuite env (robomimic's).
GYM_TYPE, ROBOSUITE_TYPE = 2, 1


def gym_env_of(env_meta: dict[str, Any]) -> tuple[str | None, dict[str, Any]]:
    """(env id, make kwargs) for a file's ``env_args``. Our robomimic-task files name our
    env beside robomimic's (``imle_env_args``), which wins. A robosuite-type file of
    robomimic's own names robosuite's task, mapped to our id, and its robosuite arguments
    travel whole as ``robosuite_kwargs``."""
    if env_meta.get("imle"):
        return env_meta["imle"].get("env_name"), dict(env_meta["imle"]["env_kwargs"])
    name = env_meta.get("env_name")
    kwargs = dict(env_meta.get("env_kwargs") or {})
    if env_meta.get("type") == ROBOSUITE_TYPE and name:
        return task_for(name).env_id, {"robosuite_kwargs": kwargs}
    return name, kwargs


def env_from_meta(env_meta: dict[str, Any], **overrides):
    """The env a file's ``env_args`` describe, with keyword overrides (``obs_type``,
    ``render_mode``...): ours, or robomimic's own files (robosuite type, any robosuite
    version's controller format)."""
    import imle_gym  # the registry (imported here: this module stays free of the envs)

    env_id, kwargs = gym_env_of(env_meta)
    if not env_id:
        raise InvalidInput("this demo file names no env in data.attrs['env_args']")
    return imle_gym.make(env_id, **{**kwargs, **overrides})
