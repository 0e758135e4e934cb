"""Reading and writing demo files in robomimic's HDF5 layout.

::

    data/                 attrs: total, env_args (JSON: env_name, type, env_kwargs)
      demo_<i>/           attrs: num_samples (+ seed, expert, success, model_file ...)
        actions (N, A)  rewards (N,)  dones (N,)  states (N, S)  obs/<key> (N, ...)
        next_obs/<key> (N, ...)   where recorded
    mask/<filter_key>     names of demos (bytes), e.g. train / valid

robomimic names the env type ``type`` inside ``env_args`` (1 robosuite, 2 gym); we write
that key so robomimic's tools read our files, and accept ``env_type`` on reading too.
Files of the robomimic tasks are written in robomimic's own form (robosuite type, its
observation keys, ``model_file``; :mod:`imle_gym.demos.robomimic_layout`).
Writes go to a temporary file beside the target that is renamed into place when complete,
so a crash never leaves a half-written file under the real name.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from imle_gym import CONTROL_HZ
from imle_gym.demos import robomimic_layout
from imle_gym.demos.env_meta import GYM_TYPE
from imle_gym.demos.episode import Episode
from imle_gym.errors import InvalidInput, MissingKey, refuse_to_overwrite

_DEMO_NAME = re.compile(r"^demo_(\d+)$")


class DemoFileError(InvalidInput):
    """A demo file that is missing, not HDF5, truncated, or not in robomimic's layout."""


def demo_sort_key(name: str) -> tuple[int, str]:
    """Order demos by their number, so demo_10 follows demo_9 (not demo_1)."""
    match = _DEMO_NAME.match(name)
    return (int(match.group(1)), name) if match else (1 << 62, name)


class DemoWriter:
    """Append episodes to a new demo file, flushing each as it is added.

    The file is written as ``<path>.partial`` and renamed to ``path`` by :meth:`close`;
    an interrupted recording leaves the ``.partial`` file, which :func:`load` reads with
    every episode that was added before the interruption.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        env_id: str,
        env_kwargs: dict[str, Any] | None = None,
        env_type: int = GYM_TYPE,
        overwrite: bool = False,
        attrs: dict[str, Any] | None = None,
    ) -> None:
        self.path = Path(path)
        refuse_to_overwrite(self.path, overwrite)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.partial = self.path.with_name(self.path.name + ".partial")
        self._file = h5py.File(self.partial, "w")
        self._data = self._file.create_group("data")
        # A robomimic task's file is robomimic's: robosuite's name and kwargs, our env aside.
        self._robomimic_env = env_id if env_type == GYM_TYPE and \
            robomimic_layout.is_robomimic_task(env_id) else None
        if self._robomimic_env:
            env_args, ours = robomimic_layout.file_env_args(env_id, env_kwargs)
            self._data.attrs[robomimic_layout.IMLE_ENV_ATTR] = json.dumps(ours)
        else:
            env_args = {"env_name": env_id, "type": env_type, "env_kwargs": env_kwargs or {}}
        self._data.attrs["env_args"] = json.dumps(env_args)
        attrs = dict(attrs or {})
        if "fps" not in attrs and env_id in CONTROL_HZ:  # the rate travels with the demos
            attrs["fps"] = CONTROL_HZ[env_id]
        for key, value in attrs.items():
            self._data.attrs[key] = value
        self._total = 0
        self._names: list[str] = []

    def add(self, episode: Episode) -> str:
        """Write one episode as the next ``demo_<i>`` and flush it to disk."""
        name = f"demo_{len(self._names)}"
        if self._robomimic_env:
            episode = robomimic_layout.robomimic_episode(episode, self._robomimic_env)
        episode.check(where=name)
        group = self._data.create_group(name)
        group.attrs["num_samples"] = len(episode)
        for key, value in episode.attrs.items():
            group.attrs[key] = value
        group.create_dataset("actions", data=episode.actions)
        for key in ("rewards", "dones", "states", "executed_actions"):
            value = getattr(episode, key)
            if value is not None:
                group.create_dataset(key, data=value)
        for group_name, arrays in (("obs", episode.obs), ("next_obs", episode.next_obs)):
            if arrays is None:
                continue
            obs = group.create_group(group_name)
            for key, value in arrays.items():
                # Images compress ~20x losslessly; low-dim arrays are too small to bother.
                compress = ({"compression": "gzip", "compression_opts": 4} if value.ndim >= 3
                            else {})
                obs.create_dataset(key, data=value, **compress)
        self._names.append(name)
        self._total += len(episode)
        self._data.attrs["total"] = self._total
        self._file.flush()
        return name

    def close(self, masks: dict[str, Iterable[str]] | None = None) -> Path:
        """Write the masks, close, and rename the finished file into place."""
        for key, names in (masks or {}).items():
            encoded = np.array([n.encode() for n in names], dtype="S")
            self._file.create_dataset(f"mask/{key}", data=encoded)
        self._file.close()
        os.replace(self.partial, self.path)
        return self.path

    def abort(self) -> None:
        """Close without renaming: the ``.partial`` file keeps what was flushed."""
        if self._file.id.valid:
            self._file.close()


def save(
    path: str | os.PathLike,
    episodes: Iterable[Episode],
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    env_type: int = GYM_TYPE,
    masks: dict[str, Iterable[str]] | None = None,
    overwrite: bool = False,
    attrs: dict[str, Any] | None = None,
) -> Path:
    """Write episodes to ``path`` atomically; refuses to replace a file unless ``overwrite``."""
    writer = DemoWriter(path, env_id, env_kwargs, env_type, overwrite, attrs)
    try:
        for episode in episodes:
            writer.add(episode)
    except BaseException:
        writer.abort()
        writer.partial.unlink(missing_ok=True)
        raise
    return writer.close(masks)


def _open(path: Path) -> h5py.File:
    if not path.exists():
        raise FileNotFoundError(f"demo file not found: {path}")
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise DemoFileError(
            f"{path} is not a readable HDF5 file (truncated or another format?): {err}"
        ) from err


def read_env_meta(data: h5py.Group, path: Path) -> dict[str, Any]:
    """``env_args`` as a dict with ``env_name``, ``type`` and ``env_kwargs`` (may be empty)."""
    raw = data.attrs.get("env_args")
    if raw is None:
        return {"env_name": None, "type": None, "env_kwargs": {}}
    try:
        meta = json.loads(raw)
    except (TypeError, json.JSONDecodeError) as err:
        raise DemoFileError(f"{path}: data.attrs['env_args'] is not valid JSON: {err}") from err
    meta.setdefault("type", meta.pop("env_type", None))
    meta.setdefault("env_kwargs", {})
    try:
        ours = robomimic_layout.read_imle_env_args(data.attrs.get(robomimic_layout.IMLE_ENV_ATTR))
    except (TypeError, json.JSONDecodeError) as err:
        raise DemoFileError(f"{path}: data.attrs[{robomimic_layout.IMLE_ENV_ATTR!r}] is not "
                            f"valid JSON: {err}") from err
    if ours is not None:
        meta["imle"] = ours
    return meta


def read_meta(path: str | os.PathLike) -> dict[str, Any]:
    """Only the ``env_args`` of a demo file (no episodes are read)."""
    path = Path(path)
    with _open(path) as f:
        return read_env_meta(_data_group(f, path), path)


def read_attrs(path: str | os.PathLike) -> dict[str, Any]:
    """The file's own attributes (``data.attrs``: ``env_args``, ``total``, ``fps`` ...)."""
    path = Path(path)
    with _open(path) as f:
        return {k: _plain(v) for k, v in _data_group(f, path).attrs.items()}


def _data_group(f: h5py.File, path: Path) -> h5py.Group:
    if "data" not in f:
        raise DemoFileError(
            f"{path} has no 'data' group, so it is not a robomimic-layout demo file "
            f"(top-level keys: {sorted(f.keys())})"
        )
    return f["data"]


def _read_episode(group: h5py.Group, name: str, obs_keys, path: Path) -> Episode:
    where = f"{path}: data/{name}"
    if "actions" not in group:
        raise DemoFileError(f"{where} has no 'actions' dataset")
    obs_group = group.get("obs")
    available = sorted(obs_group.keys()) if obs_group is not None else []
    keys = available if obs_keys is None else list(obs_keys)
    missing = [k for k in keys if k not in available]
    if missing:
        raise MissingKey(
            f"{where}: no observation key(s) {missing}; the file has {available}"
            + (" (image keys can be re-rendered from states: see DemoDataset.render_obs)"
               if "states" in group else "")
        )
    next_group = group.get("next_obs")
    next_keys = [k for k in keys if next_group is not None and k in next_group]
    try:
        episode = Episode(
            actions=group["actions"][()],
            obs={k: obs_group[k][()] for k in keys},
            next_obs={k: next_group[k][()] for k in next_keys} if next_keys else None,
            rewards=group["rewards"][()] if "rewards" in group else None,
            dones=group["dones"][()] if "dones" in group else None,
            states=group["states"][()] if "states" in group else None,
            executed_actions=(group["executed_actions"][()] if "executed_actions" in group
                              else None),
            attrs={k: _plain(v) for k, v in group.attrs.items()},
            name=name,
        )
    except OSError as err:
        raise DemoFileError(f"{where} could not be read (truncated file?): {err}") from err
    declared = episode.attrs.get("num_samples")
    if declared is not None and int(declared) != len(episode):
        raise DemoFileError(
            f"{where}: attrs num_samples={declared} but actions has {len(episode)} rows"
        )
    try:
        episode.check(where=where)
    except ValueError as err:
        raise DemoFileError(str(err)) from err
    return episode


def _plain(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def read(path: str | os.PathLike, filter_key: str | None = None, obs_keys=None):
    """Read a file into ``(episodes, env_meta, masks)``; see :func:`imle_gym.demos.load`."""
    path = Path(path)
    with _open(path) as f:
        data = _data_group(f, path)
        env_meta = read_env_meta(data, path)
        masks = {}
        if "mask" in f:
            masks = {k: [_plain(n) for n in f["mask"][k][()]] for k in f["mask"]}
        names = sorted((k for k in data.keys() if isinstance(data[k], h5py.Group)),
                       key=demo_sort_key)
        if filter_key is not None:
            if filter_key not in masks:
                raise MissingKey(f"{path}: no mask {filter_key!r}; the file has {sorted(masks)}")
            wanted = set(masks[filter_key])
            names = [n for n in names if n in wanted]
        if not names:
            raise DemoFileError(f"{path} holds no demos under data/")
        episodes = [_read_episode(data[n], n, obs_keys, path) for n in names]
    return episodes, env_meta, masks
