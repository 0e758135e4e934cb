"""D4RL and Minari files (the offline-RL layouts) to our demo files.

- **D4RL** (one HDF5 file, every episode end to end): ``observations (N, D)``,
  ``actions (N, A)``, ``rewards``, ``terminals`` and ``timeouts (N,)``; an episode ends
  at a step whose ``terminals`` or ``timeouts`` flag is set (the steps after the last
  flag, if any, are a final episode, as D4RL's own ``sequence_dataset`` yields them).
- **Minari** (a dataset folder ``<id>/data/`` with ``metadata.json`` and
  ``main_data.hdf5``): one group ``episode_<i>`` per episode holding ``observations``
  (nested groups for Dict spaces), ``actions``, ``rewards``, ``terminations``,
  ``truncations``; ``observations`` hold one row more than ``actions`` (the final
  observation), which becomes the last ``next_obs`` row. Read with the ``minari``
  package where it is installed, with h5py where it is not.

Franka Kitchen files are recognised and named as ``imle/Kitchen-v0``: D4RL's 60-value
``kitchen-*-v0`` observations as its ``qpos`` obs type with the goal appended (the tasks
read off the goal values), Minari's ``FrankaKitchen-v1`` observations as ``state``.
Other files keep their own env id (or the one you pass) and a flat ``state`` key.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from imle_gym.demos.episode import Episode
from imle_gym.demos.store import DemoFileError
from imle_gym.errors import refuse_to_overwrite

KITCHEN = "imle/Kitchen-v0"


def _check(episode: Episode, where: str) -> Episode:
    try:
        episode.check(where=where)
    except ValueError as err:
        raise DemoFileError(str(err)) from err
    return episode


def kitchen_tasks_from_goal(goal: np.ndarray) -> list[str] | None:
    """The Kitchen tasks whose goal values a D4RL 30-value goal vector holds (None if it
    is not a Kitchen goal vector)."""
    try:
        from gymnasium_robotics.envs.franka_kitchen.kitchen_env import (
            OBS_ELEMENT_GOALS,
            OBS_ELEMENT_INDICES,
        )
    except ImportError as err:
        raise ImportError("reading Franka Kitchen files needs the kitchen extra: pip install "
                          "'imle-policy[kitchen]'") from err
    tasks, covered = [], np.zeros(30, bool)
    for task, index in OBS_ELEMENT_INDICES.items():
        if np.allclose(goal[index], OBS_ELEMENT_GOALS[task], atol=1e-3):
            tasks.append(task)
            covered[index] = True
    if not tasks or np.abs(goal[~covered]).max() > 1e-6:
        return None
    return tasks


# -- D4RL -----------------------------------------------------------------------------
def read_d4rl(path: str | os.PathLike) -> tuple[list[Episode], str | None, dict[str, Any]]:
    """(episodes, env id, env kwargs) of a D4RL HDF5 file."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"D4RL file not found: {path}")
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise DemoFileError(f"{path} is not a readable HDF5 file (truncated?): {err}") from err
    with f:
        keys = set(f.keys())
        if "observations" not in keys or "actions" not in keys:
            hint = (" It is in robomimic's layout: load it directly." if "data" in keys else
                    " It looks like a Minari file: use --format minari." if any(
                        k.startswith("episode_") for k in keys) else "")
            raise DemoFileError(f"{path} is not a D4RL file: it has no 'observations' and "
                                f"'actions' datasets (top-level keys: {sorted(keys)}).{hint}")
        try:
            arrays = {k: f[k][()] for k in ("observations", "actions", "rewards", "terminals",
                                           "timeouts") if k in keys}
        except OSError as err:
            raise DemoFileError(f"{path} could not be read (truncated file?): {err}") from err
    n = len(arrays["actions"])
    wrong = {k: len(v) for k, v in arrays.items() if len(v) != n}
    if wrong:
        raise DemoFileError(f"{path}: every D4RL array has one row per step, but actions has "
                            f"{n} and {wrong}")
    if "terminals" not in arrays and "timeouts" not in arrays:
        raise DemoFileError(f"{path} has neither 'terminals' nor 'timeouts': its episode "
                            "boundaries are unknown")
    ends = np.zeros(n, bool)
    for key in ("terminals", "timeouts"):
        if key in arrays:
            ends |= arrays[key].astype(bool).reshape(-1)
    stops = list(np.flatnonzero(ends) + 1)
    if not stops or stops[-1] != n:
        stops.append(n)
    obs = arrays["observations"].astype(np.float32)
    env_id, env_kwargs, key = None, {}, "state"
    if obs.shape[1] == 60:
        tasks = kitchen_tasks_from_goal(obs[0, 30:])
        if tasks is not None:
            env_id, key = KITCHEN, "qpos"
            env_kwargs = {"obs_type": "qpos", "goal_in_obs": True, "tasks": tasks}
    episodes, start = [], 0
    for i, stop in enumerate(stops):
        rewards = arrays["rewards"][start:stop].astype(np.float32).reshape(-1) \
            if "rewards" in arrays else None
        dones = ends[start:stop].astype(np.uint8)
        episode = Episode(arrays["actions"][start:stop].astype(np.float32),
                          {key: obs[start:stop]}, rewards, dones, name=f"demo_{i}",
                          attrs={"d4rl_first_step": int(start),
                                 "ended_by": "flag" if ends[stop - 1] else "file end"})
        episodes.append(_check(episode, f"{path}: episode {i} (steps {start}..{stop - 1})"))
        start = stop
    return episodes, env_id, env_kwargs


# -- Minari ---------------------------------------------------------------------------
def minari_data_dir(source: str | os.PathLike) -> Path:
    """The ``data/`` folder of a Minari dataset given as a folder or an id (looked up under
    ``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``)."""
    path = Path(source).expanduser()
    candidates = [path, path / "data"]
    if not path.is_absolute() and not path.exists():
        root = Path(os.environ.get("MINARI_DATASETS_PATH", "~/.minari/datasets")).expanduser()
        candidates += [root / source / "data"]
    for candidate in candidates:
        if (candidate / "main_data.hdf5").exists():
            return candidate
    raise DemoFileError(f"no Minari dataset at {source}: expected <id>/data/main_data.hdf5 "
                        f"(looked in {[str(c) for c in candidates]})")


def _leaves(group, prefix: str = "") -> dict[str, np.ndarray]:
    if isinstance(group, h5py.Dataset):
        return {prefix or "state": group[()]}
    out = {}
    for name in group:
        out.update(_leaves(group[name], f"{prefix}_{name}" if prefix else name))
    return out


def _flatten(obs, prefix: str = "") -> dict[str, np.ndarray]:
    if not isinstance(obs, dict):
        return {prefix or "state": np.asarray(obs)}
    out = {}
    for name, value in obs.items():
        out.update(_flatten(value, f"{prefix}_{name}" if prefix else name))
    return out


def _minari_episodes_h5py(data_dir: Path):
    try:
        f = h5py.File(data_dir / "main_data.hdf5", "r")
    except OSError as err:
        raise DemoFileError(f"{data_dir / 'main_data.hdf5'} is not a readable HDF5 file "
                            f"(truncated?): {err}") from err
    with f:
        names = sorted((k for k in f if k.startswith("episode_")),
                       key=lambda k: int(k.split("_")[1]))
        if not names:
            raise DemoFileError(f"{data_dir / 'main_data.hdf5'} holds no episode_<i> groups: "
                                f"not a Minari file (keys {sorted(f.keys())})")
        for name in names:
            g = f[name]
            missing = [k for k in ("observations", "actions", "rewards", "terminations",
                                   "truncations") if k not in g]
            if missing:
                raise DemoFileError(f"{data_dir}: {name} has no {missing}")
            try:
                yield name, {"observations": _leaves(g["observations"]),
                             "actions": g["actions"][()], "rewards": g["rewards"][()],
                             "terminations": g["terminations"][()],
                             "truncations": g["truncations"][()],
                             "seed": g.attrs.get("seed")}
            except OSError as err:
                raise DemoFileError(f"{data_dir}: {name} could not be read (truncated "
                                    f"file?): {err}") from err


def _minari_episodes_package(data_dir: Path):
    import minari

    dataset = minari.MinariDataset(data_dir)
    for episode in dataset.iterate_episodes():
        yield f"episode_{episode.id}", {
            "observations": _flatten(episode.observations), "actions": episode.actions,
            "rewards": episode.rewards, "terminations": episode.terminations,
            "truncations": episode.truncations, "seed": None}


def read_minari(source: str | os.PathLike, use_package: bool | None = None
                ) -> tuple[list[Episode], str | None, dict[str, Any]]:
    """(episodes, env id, env kwargs) of a local Minari dataset (folder or id)."""
    data_dir = minari_data_dir(source)
    meta_path = data_dir / "metadata.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    spec = json.loads(meta["env_spec"]) if meta.get("env_spec") else {}
    if use_package is None:
        import importlib.util

        use_package = importlib.util.find_spec("minari") is not None
    reader = _minari_episodes_package if use_package else _minari_episodes_h5py
    env_id, env_kwargs = spec.get("id"), dict(spec.get("kwargs") or {})
    kitchen = env_id == "FrankaKitchen-v1"
    if kitchen:
        env_id, env_kwargs = KITCHEN, {"obs_type": "state", "tasks": list(
            env_kwargs.get("tasks_to_complete") or [])}
        if not env_kwargs["tasks"]:
            env_kwargs.pop("tasks")
    episodes = []
    for i, (name, raw) in enumerate(reader(data_dir)):
        where = f"{data_dir}: {name}"
        actions = np.asarray(raw["actions"], np.float32)
        n = len(actions)
        obs = raw["observations"]
        if kitchen:
            obs = {"state": obs["observation"]}
        lengths = {k: len(v) for k, v in obs.items()}
        if any(m not in (n, n + 1) for m in lengths.values()):
            raise DemoFileError(f"{where}: {n} actions but observations of {lengths} rows "
                                "(Minari stores one more, the final observation)")
        obs = {k: np.asarray(v, np.float32 if np.asarray(v).dtype.kind == "f" else None)
               for k, v in obs.items()}
        next_obs = {k: v[1:] for k, v in obs.items() if len(v) == n + 1}
        episode = Episode(
            actions, {k: v[:n] for k, v in obs.items()},
            np.asarray(raw["rewards"], np.float32).reshape(-1),
            np.asarray(raw["terminations"], bool).reshape(-1).astype(np.uint8),
            name=f"demo_{i}", next_obs=next_obs or None,
            attrs={"minari_episode": name,
                   "truncated": bool(np.asarray(raw["truncations"]).reshape(-1)[-1]),
                   **({"seed": int(raw["seed"])} if raw.get("seed") is not None else {})})
        episodes.append(_check(episode, where))
    return episodes, env_id, env_kwargs


def import_offline(source: str | os.PathLike, out: str | os.PathLike, fmt: str,
                   env_id: str | None = None, env_kwargs: dict[str, Any] | None = None,
                   overwrite: bool = False) -> Path:
    """Convert a D4RL file or Minari dataset to a demo file (atomically). ``env_id`` /
    ``env_kwargs`` replace what the file says."""
    from imle_gym.demos.store import save

    out = Path(out)
    refuse_to_overwrite(out, overwrite)
    reader = {"d4rl": read_d4rl, "minari": read_minari}[fmt]
    episodes, found_id, found_kwargs = reader(source)
    return save(out, episodes, env_id or found_id, env_kwargs or found_kwargs,
                      overwrite=overwrite, attrs={"source": f"{fmt}: {source}"})
