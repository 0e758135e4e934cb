"""Demo files of the robomimic tasks in robomimic's own form, so robomimic's tools read them.

A file recorded in ``imle/Lift-v0`` ... ``imle/Transport-v0`` is written as robomimic
writes its datasets:

- ``env_args``: robosuite's task name (``"PickPlaceCan"``), ``type`` 1 (robosuite) and
  ``env_kwargs`` in robomimic's format (the pre-1.5 ``OSC_POSE`` controller block,
  ``robots``, ``control_freq`` ...), which ``FileUtils.get_env_metadata_from_dataset``
  returns and :mod:`imle_gym.envs.robomimic.config` converts back for robosuite 1.5;
- ``obs/<key>`` and ``next_obs/<key>`` under robomimic's low-dim keys
  (``robot0_eef_pos``, ``robot0_eef_quat``, ``robot0_gripper_qpos``, ``object``) and
  image keys (``agentview_image`` ...), never the flat ``state`` our envs observe;
- ``model_file`` per demo (the MJCF the demo ran in), ``states``, ``rewards``, ``dones``.

Our own env id and keyword arguments (``obs_type`` ...) go in the extra attribute
``data.attrs["imle_env_args"]``, so our loader rebuilds the same ``imle/`` env and adds the
flat ``state`` back (:func:`imle_gym.demos.load`). Files of the earlier form (flat
``obs/state``, ``type`` 2) still load as before; :func:`imle_gym.demos.convert.convert`
rewrites one.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import numpy as np

from imle_gym.demos.env_meta import ROBOSUITE_TYPE
from imle_gym.demos.episode import Episode
from imle_gym.robomimic_tasks import (
    ENV_CONFIGURATIONS,
    ROBOMIMIC_DEFAULTS,
    ROBOMIMIC_OSC_POSE,
    TASKS,
    Task,
    split_state,
    task_for,
)

#: data.attrs key holding our env id and make() kwargs beside robomimic's env_args.
IMLE_ENV_ATTR = "imle_env_args"


def is_robomimic_task(env_id: str | None) -> bool:
    return env_id in TASKS


def robomimic_env_kwargs(task: Task, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """``env_kwargs`` as robomimic's datasets write them for ``task`` (robosuite <= 1.4
    names), from our defaults and any ``robosuite_kwargs`` the env was made with."""
    # robomimic's 1.4-era names of the two-arm configurations: config.py's map, inverted.
    old_names = {new: old for old, new in ENV_CONFIGURATIONS.items() if old != "bimanual"}

    image_obs = env_kwargs.get("obs_type", "state") != "state"
    size = int(env_kwargs.get("camera_size", 84))
    kwargs: dict[str, Any] = {
        "has_renderer": False, "has_offscreen_renderer": image_obs, "ignore_done": True,
        "use_object_obs": True, "use_camera_obs": image_obs, **ROBOMIMIC_DEFAULTS,
        "controller_configs": ROBOMIMIC_OSC_POSE, "robots": ["Panda"] * task.n_robots,
        "camera_depths": False, "camera_heights": size, "camera_widths": size,
    }
    if image_obs:
        kwargs["camera_names"] = list(task.cameras)
    if task.n_robots == 2:
        kwargs["env_configuration"] = "single-arm-opposed"
    own = dict(env_kwargs.get("robosuite_kwargs") or {})
    if own.get("env_configuration") in old_names:
        own["env_configuration"] = old_names[own["env_configuration"]]
    return {**kwargs, **own}


def file_env_args(env_id: str, env_kwargs: dict[str, Any] | None) -> tuple[dict, dict]:
    """(robomimic's ``env_args``, ours) for a file recorded in ``env_id``."""
    task = task_for(env_id)
    env_kwargs = dict(env_kwargs or {})
    robomimic = {"env_name": task.robosuite_name, "type": ROBOSUITE_TYPE,
                 "env_kwargs": robomimic_env_kwargs(task, env_kwargs)}
    ours = {"env_name": task.env_id, "env_kwargs": env_kwargs}
    return robomimic, ours


def _per_key(obs: dict[str, np.ndarray], task: Task) -> dict[str, np.ndarray]:
    """Observations under robomimic's keys: a flat ``state`` is split into the low-dim keys."""
    out = {k: v for k, v in obs.items() if k != "state"}
    if "state" in obs:
        out.update({k: v for k, v in split_state(obs["state"], task).items() if k not in out})
    return out


def robomimic_episode(episode: Episode, env_id: str) -> Episode:
    """``episode`` with robomimic's observation keys in ``obs`` and ``next_obs``; without a
    recorded ``next_obs`` the last row repeats the final ``obs`` row (marked in attrs)."""
    task = task_for(env_id)
    obs = _per_key(episode.obs, task)
    attrs = dict(episode.attrs)
    if episode.next_obs is not None:
        next_obs = _per_key(episode.next_obs, task)
    else:
        next_obs = {k: np.concatenate([v[1:], v[-1:]]) for k, v in obs.items()}
        attrs["next_obs_last_row"] = "repeats obs (the final observation was not recorded)"
    return dataclasses.replace(episode, obs=obs, attrs=attrs, next_obs=next_obs)


def read_imle_env_args(raw: Any) -> dict[str, Any] | None:
    """Our env args from ``data.attrs["imle_env_args"]`` (None where a file has none)."""
    if raw is None:
        return None
    meta = json.loads(raw)
    meta.setdefault("env_kwargs", {})
    return meta
