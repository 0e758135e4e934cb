"""Rewrite a robomimic-task file of the earlier form in robomimic's own form: load it,
replay each demo for its ``model_file`` and exact final observation, save it again.

A pipeline over the loader, the env and the store, kept out of
:mod:`~imle_gym.demos.robomimic_layout` (the key mapping itself), which imports none of
them (``imle export-demos OLD.hdf5 --format robomimic -o NEW.hdf5``).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from imle_gym.demos.dataset import load
from imle_gym.demos.episode import Episode
from imle_gym.demos.robomimic_layout import IMLE_ENV_ATTR, is_robomimic_task
from imle_gym.demos.store import read_attrs, save
from imle_gym.envs.protocol import RESET_TO_STATE
from imle_gym.errors import InvalidInput
from imle_gym.robomimic_tasks import TASKS


def convert(src: str | os.PathLike, dst: str | os.PathLike, overwrite: bool = False,
            model_files: bool = True) -> Path:
    """Rewrite a robomimic-task file of the earlier form (flat ``obs/state``, our env id
    with ``type`` 2) in robomimic's form. With ``model_files`` (robosuite needed) each demo
    gets its ``model_file`` and its exact final observation, by replaying it from its
    first state."""
    ds = load(src)
    if not is_robomimic_task(ds.env_id):
        raise InvalidInput(f"{src} was recorded in {ds.env_id!r}, not a robomimic task "
                           f"({sorted(TASKS)})")
    episodes = list(ds.episodes)
    if model_files:
        from tqdm.auto import tqdm

        env = ds.make_env()
        try:
            episodes = [_with_model_and_final_obs(env, ds, ep)
                        for ep in tqdm(episodes, desc=f"replay {Path(src).name}", unit="demo")]
        finally:
            env.close()
    attrs = {k: v for k, v in _file_attrs(ds.path).items() if k not in ("env_args", "total",
                                                                          IMLE_ENV_ATTR)}
    return save(dst, episodes, ds.env_id, ds.env_kwargs, masks=ds.masks or None,
                      overwrite=overwrite, attrs=attrs)


def _file_attrs(path: Path | None) -> dict[str, Any]:
    return read_attrs(path) if path is not None else {}


def _with_model_and_final_obs(env, ds, episode: Episode) -> Episode:
    """Replay ``episode`` in ``env`` from its first state; keep the model and final obs."""
    obs, _ = env.reset(options={RESET_TO_STATE: episode.states[0]})
    for action in episode.played_actions:
        obs, *_ = env.step(action)
    model = env.unwrapped.recording_attrs()
    obs_type = ds.env_kwargs.get("obs_type", "state")
    final = dict(obs) if isinstance(obs, dict) else {obs_type: obs}
    next_obs = {k: np.concatenate([v[1:], np.asarray(final[k])[None]])
                for k, v in episode.obs.items() if k in final}
    return dataclasses.replace(episode, attrs={**episode.attrs, **model}, next_obs=next_obs)
