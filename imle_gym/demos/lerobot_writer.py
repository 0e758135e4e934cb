"""Writing a LeRobot v3.0 dataset folder from a demo file (:func:`export_lerobot`; the
layout is described in :mod:`imle_gym.demos.lerobot_format`, which reads it).

Every episode goes into one data file and, per camera, one video file (LeRobot's readers
take any number; its writer starts a new file past 100 MB of data or 200 MB of video).
Statistics are LeRobot's: min, max, mean, std, count and the 1/10/50/90/99% quantiles per
dimension, images per channel on [0, 1].
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from imle_gym import CONTROL_HZ
from imle_gym.demos import video
from imle_gym.demos.lerobot_format import (
    DATA_PATH,
    EPISODES_PATH,
    IMLE_INFO,
    INDEX_FEATURES,
    QUANTILES,
    STATES_FEATURE,
    VERSION,
    VIDEO_PATH,
    LeRobotFormatError,
    lerobot_feature,
    require_pyarrow,
)
from imle_gym.demos.store import DemoFileError, read_attrs
from imle_gym.errors import refuse_to_overwrite


def feature_stats(values: np.ndarray, image: bool = False) -> dict[str, list]:
    """LeRobot's statistics of ``(N, ...)`` values: per dimension, or per channel for
    ``(N, H, W, C)`` images scaled to [0, 1] (shaped ``(C, 1, 1)``, as LeRobot keeps them)."""
    if image:
        flat = values.reshape(-1, values.shape[-1]).astype(np.float64) / 255.0
    else:
        flat = values.reshape(len(values), -1).astype(np.float64)
    stats = {"min": flat.min(0), "max": flat.max(0), "mean": flat.mean(0), "std": flat.std(0)}
    stats.update({f"q{int(q * 100):02d}": np.quantile(flat, q, axis=0) for q in QUANTILES})
    out = {k: (v[:, None, None] if image else v).tolist() for k, v in stats.items()}
    out["count"] = [int(len(values))]
    return out


def _pandas_index_metadata(index: str, columns: dict[str, str]) -> bytes:
    """Schema metadata that makes pandas (LeRobot's ``load_tasks``) read ``index`` back
    as the frame's index, as ``DataFrame.to_parquet`` would have written it."""
    entry = {"unicode": "object", "int64": "int64"}
    return json.dumps({
        "index_columns": [index], "column_indexes": [],
        "columns": [{"name": name, "field_name": name, "pandas_type": kind,
                     "numpy_type": entry[kind], "metadata": None}
                    for name, kind in columns.items()],
        "creator": {"library": "pyarrow", "version": require_pyarrow().__version__},
        "pandas_version": "2.2.0"}).encode()


def _vector_column(pa, values: np.ndarray, dtype=np.float32):
    values = np.asarray(values, dtype)
    if values.ndim == 1 or values.shape[1] == 1:
        return pa.array(values.reshape(-1))
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])


def write_dataset(root: Path, ds, keys: list[str], fps: float, task: str,
                  codec: str = "libsvtav1") -> None:
    pa = require_pyarrow()
    episodes = ds.episodes
    first = episodes[0]
    missing = [k for k in keys if k not in first.obs]
    if missing:
        raise LeRobotFormatError(f"{ds.path} has no observation key(s) {missing}; it has "
                                 f"{sorted(first.obs)}")
    images = [k for k in keys if first.obs[k].ndim == 4]
    vectors = [k for k in keys if k not in images]
    names = {k: lerobot_feature(k, k in images, keys) for k in keys}
    if len(set(names.values())) != len(names):
        raise LeRobotFormatError(f"observation keys {keys} map to the same LeRobot feature "
                                 f"({names}); pass fewer obs_keys")
    features: dict[str, Any] = {"action": {"dtype": "float32",
                                           "shape": [int(first.actions.shape[1])],
                                           "names": None}}
    for k in vectors:
        features[names[k]] = {"dtype": "float32",
                              "shape": list(first.obs[k].shape[1:]) or [1], "names": None}
    has_rewards = all(e.rewards is not None for e in episodes)
    has_dones = all(e.dones is not None for e in episodes)
    if has_rewards:
        features["next.reward"] = {"dtype": "float32", "shape": [1], "names": None}
    if has_dones:
        features["next.done"] = {"dtype": "bool", "shape": [1], "names": None}
    has_states = all(e.states is not None for e in episodes)
    if has_states:
        features[STATES_FEATURE] = {"dtype": "float64",  # exact, for replay
                                    "shape": [int(first.states.shape[1])], "names": None}

    lengths = np.array([len(e) for e in episodes])
    position = {e.name: i for i, e in enumerate(episodes)}  # demo name -> episode_index
    starts = np.r_[0, np.cumsum(lengths)[:-1]]
    frame_index = np.concatenate([np.arange(n) for n in lengths])
    columns = {"action": _vector_column(pa, np.concatenate([e.actions for e in episodes]))}
    for k in vectors:
        columns[names[k]] = _vector_column(pa, np.concatenate([e.obs[k] for e in episodes]))
    if has_rewards:
        columns["next.reward"] = pa.array(np.concatenate([e.rewards for e in episodes])
                                          .astype(np.float32))
    if has_dones:
        columns["next.done"] = pa.array(np.concatenate([e.dones for e in episodes]).astype(bool))
    if has_states:
        columns[STATES_FEATURE] = _vector_column(
            pa, np.concatenate([e.states for e in episodes]), np.float64)
    index_values = {
        "timestamp": (frame_index / fps).astype(np.float32), "frame_index": frame_index,
        "episode_index": np.repeat(np.arange(len(episodes)), lengths),
        "index": np.arange(int(lengths.sum())), "task_index": np.zeros(lengths.sum(), np.int64)}
    columns.update({k: pa.array(v) for k, v in index_values.items()})
    data_file = root / DATA_PATH.format(chunk_index=0, file_index=0)
    data_file.parent.mkdir(parents=True)
    pa.parquet.write_table(pa.table(columns), data_file)

    rows = [{"episode_index": i, "tasks": [task], "length": int(n),
             "data/chunk_index": 0, "data/file_index": 0,
             "dataset_from_index": int(s), "dataset_to_index": int(s + n),
             "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}
            for i, (n, s) in enumerate(zip(lengths, starts))]
    for k in images:
        feature = names[k]
        path = root / VIDEO_PATH.format(video_key=feature, chunk_index=0, file_index=0)
        path.parent.mkdir(parents=True)
        info = video.write_frames(path, np.concatenate([e.obs[k] for e in episodes]), fps,
                                  codec=codec)
        features[feature] = {"dtype": "video", "shape": list(first.obs[k].shape[1:]),
                             "names": ["height", "width", "channels"], "info": info}
        for row, n, s in zip(rows, lengths, starts):
            row.update({f"videos/{feature}/chunk_index": 0, f"videos/{feature}/file_index": 0,
                        f"videos/{feature}/from_timestamp": float(s / fps),
                        f"videos/{feature}/to_timestamp": float((s + n) / fps)})
    features.update(INDEX_FEATURES)

    def values_of(feature: str, episode_list) -> np.ndarray:
        key = next((k for k, n in names.items() if n == feature), None)
        if key is not None:
            return np.concatenate([e.obs[key] for e in episode_list])
        if feature == "action":
            return np.concatenate([e.actions for e in episode_list])
        if feature == "next.reward":
            return np.concatenate([e.rewards for e in episode_list])
        if feature == "next.done":
            return np.concatenate([e.dones for e in episode_list])
        if feature == STATES_FEATURE:
            return np.concatenate([e.states for e in episode_list])
        raise KeyError(feature)

    stat_features = [f for f in features if f not in INDEX_FEATURES]
    for row, episode in zip(rows, episodes):
        for feature in stat_features:
            stats = feature_stats(values_of(feature, [episode]),
                                  features[feature]["dtype"] == "video")
            row.update({f"stats/{feature}/{k}": v for k, v in stats.items()})
    (root / EPISODES_PATH).parent.mkdir(parents=True)
    pa.parquet.write_table(pa.Table.from_pylist(rows), root / EPISODES_PATH)

    stats = {f: feature_stats(values_of(f, episodes), features[f]["dtype"] == "video")
             for f in stat_features}
    stats.update({k: feature_stats(np.asarray(v)) for k, v in index_values.items()})
    (root / "meta" / "stats.json").write_text(json.dumps(stats, indent=2))
    tasks = pa.table({"task": [task], "task_index": [0]})
    tasks = tasks.replace_schema_metadata(
        {b"pandas": _pandas_index_metadata("task", {"task": "unicode", "task_index": "int64"})})
    pa.parquet.write_table(tasks, root / "meta" / "tasks.parquet")
    info = {
        "codebase_version": VERSION, "robot_type": ds.env_id or None,
        "total_episodes": len(episodes), "total_frames": int(lengths.sum()), "total_tasks": 1,
        "chunks_size": 1000, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
        "fps": int(round(fps)) if float(fps).is_integer() else fps,
        "splits": {"train": f"0:{len(episodes)}"}, "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if images else None, "features": features,
        IMLE_INFO: {"env_id": ds.env_id, "env_kwargs": ds.env_kwargs,
                    "obs_keys": {name: key for key, name in names.items()},
                    "masks": {key: [position[n] for n in members if n in position]
                              for key, members in ds.masks.items()}}}
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))


# -- a demo file as a LeRobot dataset -------------------------------------------------
def export_lerobot(demo_file: str | os.PathLike, out: str | os.PathLike,
                   fps: float | None = None, obs_keys: list[str] | None = None,
                   task: str | None = None, codec: str = "libsvtav1",
                   overwrite: bool = False) -> Path:
    """Write the demo file as a LeRobot v3.0 dataset folder ``out`` (built beside it and
    renamed into place when complete). Images become one mp4 per camera."""
    from imle_gym.demos.dataset import load

    out = Path(out)
    refuse_to_overwrite(out, overwrite)
    ds = load(demo_file)
    fps = fps or _fps_of(ds)
    keys = obs_keys or _default_export_keys(ds.episodes[0].obs)
    partial = out.with_name(out.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    try:
        write_dataset(partial, ds, keys, fps, task or ds.env_id or "demo", codec)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    if out.exists():
        shutil.rmtree(out)
    partial.rename(out)
    return out


def _default_export_keys(obs: dict[str, np.ndarray]) -> list[str]:
    """As LeRobot's datasets: images and the robot's own ``agent_pos`` where there are
    images (a simulator's full ``state`` beside them would hand a pixel policy the
    answer; name it in ``obs_keys`` to export it too), else ``state`` (or ``agent_pos``),
    else every vector."""
    images = [k for k, v in obs.items() if v.ndim == 4]
    vectors = [k for k, v in obs.items() if v.ndim == 2]
    order = ("agent_pos", "state") if images else ("state", "agent_pos")
    chosen = [k for k in order if k in vectors][:1] or sorted(vectors)
    return sorted(images) + chosen


def _fps_of(ds) -> float:
    attrs = read_attrs(ds.path)
    if "fps" in attrs:
        return float(attrs["fps"])
    if ds.env_id in CONTROL_HZ:  # our envs' rates are known without building the env
        return CONTROL_HZ[ds.env_id]
    try:
        env = ds.make_env()
    except Exception as err:  # the env may not install here; the user can say the rate
        raise DemoFileError(f"{ds.path}: its control rate is unknown ({err}); pass fps= "
                            "(--fps)") from err
    try:
        return float(env.metadata["render_fps"])
    finally:
        env.close()
