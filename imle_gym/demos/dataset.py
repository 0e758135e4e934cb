"""A loaded demo file: episodes plus the env they came from, with subsets and splits."""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from imle_gym.demos import rendering, store
from imle_gym.demos.env_meta import ROBOSUITE_TYPE, env_from_meta, gym_env_of
from imle_gym.demos.episode import Episode
from imle_gym.errors import InvalidInput


class DemoDataset(Sequence):
    """Episodes of one demo file, in demo-number order.

    Files from any source load (a user's own robot data included): the env named in
    ``env_meta`` is only needed by :meth:`make_env` and :meth:`render_obs`.
    """

    def __init__(
        self,
        episodes: list[Episode],
        env_meta: dict[str, Any] | None = None,
        masks: dict[str, list[str]] | None = None,
        path: Path | None = None,
    ) -> None:
        if not episodes:
            raise InvalidInput("a DemoDataset needs at least one episode")
        self.episodes = list(episodes)
        self.env_meta = env_meta or {"env_name": None, "type": None, "env_kwargs": {}}
        self.masks = masks or {}
        self.path = path

    # -- sequence protocol -------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.episodes)

    def __getitem__(self, index):
        if isinstance(index, slice):
            return self._replace(self.episodes[index])
        return self.episodes[index]

    def __repr__(self) -> str:
        return (f"DemoDataset({len(self)} episodes, {self.num_steps} steps, "
                f"env={self.env_id!r}, obs_keys={self.obs_keys})")

    def _replace(self, episodes: list[Episode]) -> DemoDataset:
        return DemoDataset(episodes, self.env_meta, self.masks, self.path)

    # -- properties --------------------------------------------------------------------
    @property
    def is_robosuite(self) -> bool:
        """A robosuite-type file (robomimic's own datasets): ``env_name`` is robosuite's
        task name and ``env_kwargs`` are robosuite arguments."""
        return self.env_meta.get("type") == ROBOSUITE_TYPE

    @property
    def env_id(self) -> str | None:
        """The Gymnasium id to evaluate in (``imle/Lift-v0`` for robosuite's ``Lift``)."""
        return gym_env_of(self.env_meta)[0]

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``imle_gym.make(env_id)``."""
        return gym_env_of(self.env_meta)[1]

    @property
    def obs_keys(self) -> list[str]:
        return sorted(self.episodes[0].obs)

    @property
    def action_dim(self) -> int:
        return int(self.episodes[0].actions.shape[1])

    @property
    def num_steps(self) -> int:
        return sum(len(e) for e in self.episodes)

    @property
    def success_rate(self) -> float | None:
        flags = [e.success for e in self.episodes]
        return None if any(f is None for f in flags) else float(np.mean(flags))

    # -- selections --------------------------------------------------------------------
    def subset(self, n_episodes: int, seed: int = 0) -> DemoDataset:
        """``n_episodes`` episodes drawn without replacement, the same for the same seed."""
        if not 1 <= n_episodes <= len(self):
            raise InvalidInput(f"subset size must be in 1..{len(self)}, got {n_episodes}")
        picked = np.random.default_rng(seed).choice(len(self), n_episodes, replace=False)
        return self._replace([self.episodes[i] for i in sorted(picked)])

    def split(self, valid_fraction: float = 0.1,
              seed: int = 0) -> tuple[DemoDataset, DemoDataset | None]:
        """(train, valid): the file's ``train``/``valid`` masks if it has both, else random.

        With a single episode, or ``valid_fraction=0``, valid is None.
        """
        names = {e.name for e in self.episodes}
        if "train" in self.masks and "valid" in self.masks:
            train_names, valid_names = set(self.masks["train"]), set(self.masks["valid"])
            train = [e for e in self.episodes if e.name in train_names]
            valid = [e for e in self.episodes if e.name in valid_names]
            if train and names <= train_names | valid_names:
                return self._replace(train), (self._replace(valid) if valid else None)
        valid_idx = set(random_valid_indices(len(self), valid_fraction, seed))
        if not valid_idx:
            return self, None
        train = [e for i, e in enumerate(self.episodes) if i not in valid_idx]
        valid = [e for i, e in enumerate(self.episodes) if i in valid_idx]
        return self._replace(train), self._replace(valid)

    # -- the env behind the data -------------------------------------------------------
    def make_env(self, **overrides):
        """Rebuild the env that recorded this file (``env_args``), with keyword overrides."""
        return env_from_meta(self.env_meta, **overrides)

    def render_obs(self, obs_type: str = "pixels", **env_kwargs) -> DemoDataset:
        """A copy whose episodes also hold observations of ``obs_type``.

        Keys the file already stores (``imle render-obs``) are used as they are; missing
        ones are re-rendered from ``states`` by the recording env (made with ``obs_type``
        and ``env_kwargs``, e.g. ``obs_size``) and kept in a bounded in-memory cache
        (:mod:`imle_gym.demos.rendering`).
        """
        env = self.make_env(obs_type=obs_type, **env_kwargs)
        try:
            space = env.observation_space
            wanted = dict(space.spaces) if hasattr(space, "spaces") else {obs_type: space}
            if all(k in ep.obs and ep.obs[k].shape[1:] == wanted[k].shape
                   for ep in self.episodes for k in wanted):
                return self
            if any(e.states is None for e in self.episodes):
                raise InvalidInput("re-rendering needs 'states' in every demo; this file has "
                                   "none")
            episodes = []
            for ep in self.episodes:
                key = (str(self.path), _mtime(self.path), ep.name, obs_type,
                       json.dumps(env_kwargs, sort_keys=True))
                rendered = rendering.CACHE.get(key)
                if rendered is None:
                    rendered = rendering.as_obs_dict(rendering.render_episode(env, ep.states),
                                                     obs_type)
                    rendering.CACHE.put(key, rendered)
                obs = {**ep.obs, **{k: v for k, v in rendered.items()
                                    if k not in ep.obs or v.ndim == 4}}
                episodes.append(dataclasses.replace(ep, obs=obs, next_obs=None))
        finally:
            env.close()
        return self._replace(episodes)

    def summary(self) -> dict[str, Any]:
        """What ``imle info`` prints: sizes, keys and shapes, success, env."""
        ep = self.episodes[0]
        lengths = [len(e) for e in self.episodes]
        return {
            "path": str(self.path) if self.path else None,
            "env": self.env_id,
            "env_kwargs": self.env_kwargs,
            "episodes": len(self),
            "steps": self.num_steps,
            "episode_length": {"min": min(lengths), "median": float(np.median(lengths)),
                               "max": max(lengths)},
            "actions": list(ep.actions.shape[1:]),
            "obs": {k: [str(v.dtype), *v.shape[1:]] for k, v in sorted(ep.obs.items())},
            "states": None if ep.states is None else list(ep.states.shape[1:]),
            "success_rate": self.success_rate,
            "masks": {k: len(v) for k, v in self.masks.items()},
        }


def make_from_demo_file(path: str | os.PathLike, **overrides):
    """Rebuild the env that recorded the demo file at ``path`` (see :func:`env_from_meta`)."""
    return env_from_meta(store.read_meta(path), **overrides)


def random_valid_indices(n: int, valid_fraction: float, seed: int = 0) -> list[int]:
    """Indices of the validation episodes of a random split (none for a single episode)."""
    n_valid = int(round(valid_fraction * n)) if n >= 2 else 0
    return sorted(np.random.default_rng(seed).permutation(n)[:n_valid].tolist())


def _mtime(path: Path | None) -> float | None:
    return os.path.getmtime(path) if path is not None and Path(path).exists() else None


def load(path: str | os.PathLike, filter_key: str | None = None,
         obs_keys: Sequence[str] | None = None) -> DemoDataset:
    """Load a demo file in robomimic's layout (ours or robomimic's own).

    :param filter_key: keep only the demos listed in ``mask/<filter_key>``.
    :param obs_keys: observation keys to read (default all); asking for a key the file
        lacks is a ``KeyError`` that lists the keys it has.
    """
    read_keys = obs_keys
    env_meta = store.read_meta(path)
    if env_meta.get("type") == ROBOSUITE_TYPE and obs_keys is not None and \
            "state" in obs_keys:
        read_keys = _state_from_low_dim_keys(obs_keys, env_meta["env_name"])
    episodes, env_meta, masks = store.read(path, filter_key, read_keys)
    if env_meta.get("type") == ROBOSUITE_TYPE:
        episodes = [_with_flat_state(e, env_meta["env_name"]) for e in episodes]
    if read_keys is not obs_keys:
        episodes = [_only(e, obs_keys) for e in episodes]
    return DemoDataset(episodes, env_meta, masks, Path(path))


def _state_from_low_dim_keys(obs_keys: Sequence[str], env_name: str | None) -> list[str]:
    """The keys to read from a robosuite-type file for ``obs_keys`` with ``state`` in it:
    the task's low-dim keys stand in for ``state``, which is built from them."""
    from imle_gym.robomimic_tasks import BY_ROBOSUITE_NAME

    task = BY_ROBOSUITE_NAME.get(env_name or "")
    if task is None:
        return list(obs_keys)
    return sorted({k for k in obs_keys if k != "state"} | set(task.low_dim_keys))


def _only(episode: Episode, keys: Sequence[str]) -> Episode:
    def pick(obs):
        return None if obs is None else {k: obs[k] for k in keys if k in obs}

    return dataclasses.replace(episode, obs=pick(episode.obs), next_obs=pick(episode.next_obs))


def _with_flat_state(episode: Episode, env_name: str | None) -> Episode:
    """Add ``obs/state`` (the low-dim keys concatenated, as ``obs_type="state"`` of the
    robomimic envs observes) to an episode of a robomimic file that lacks it."""
    from imle_gym.robomimic_tasks import BY_ROBOSUITE_NAME, flat_state

    task = BY_ROBOSUITE_NAME.get(env_name or "")
    if task is None or "state" in episode.obs or not all(
            k in episode.obs for k in task.low_dim_keys):
        return episode
    obs = {**episode.obs, "state": flat_state(episode.obs, task)}
    next_obs = episode.next_obs
    if next_obs is not None and all(k in next_obs for k in task.low_dim_keys):
        next_obs = {**next_obs, "state": flat_state(next_obs, task)}
    return dataclasses.replace(episode, obs=obs, next_obs=next_obs)
