"""LeRobot datasets (format v3.0) in and out of our demo files.

LeRobot's v3.0 folder, as its ``lerobot.datasets`` code writes it::

    meta/info.json            codebase_version "v3.0", fps, features {name: dtype, shape,
                              names, info}, totals, data_path / video_path templates
    meta/stats.json           per feature: min, max, mean, std, count, q01 ... q99
    meta/tasks.parquet        task strings (index) -> task_index
    meta/episodes/chunk-000/file-000.parquet
                              one row per episode: episode_index, tasks, length,
                              data/{chunk,file}_index, dataset_{from,to}_index,
                              videos/<key>/{chunk_index,file_index,from_timestamp,to_timestamp},
                              stats/<feature>/<stat>
    data/chunk-000/file-000.parquet
                              one row per frame, many episodes per file: action,
                              observation.state ..., timestamp, frame_index, episode_index,
                              index, task_index (+ next.reward, next.done where recorded)
    videos/<key>/chunk-000/file-000.mp4
                              the frames of many episodes, one after another (AV1 by default)

Feature names map to our observation keys (and back), in LeRobot's own conventions:
``observation.state`` is ``state``, or ``agent_pos`` beside images or beside an
``observation.environment_state`` (LeRobot's Push-T layouts, our ``pixels_agent_pos`` and
``environment_state_agent_pos``); ``observation.image`` is ``pixels``;
``observation.images.<cam>`` is ``<cam>``; any other ``observation.<x>`` is ``<x>``.
``action`` is the actions, ``next.reward`` / ``next.done`` the rewards and dones,
``imle.states`` our simulator states; info.json's ``imle`` block keeps our env, its
kwargs, the key names and the train/valid masks, so that our own export comes back whole.
Reading uses pyarrow (extra ``lerobot-format``) and :mod:`imle_gym.demos.video`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from imle_gym.demos import video
from imle_gym.demos.episode import Episode
from imle_gym.demos.store import DemoFileError
from imle_gym.errors import refuse_to_overwrite

VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
#: The index columns every LeRobot frame has.
INDEX_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)


class LeRobotFormatError(DemoFileError):
    """A folder that is not a LeRobot v3.0 dataset, or whose parts disagree."""


def require_pyarrow():
    try:
        import pyarrow
        import pyarrow.parquet  # noqa: F401
    except ImportError as err:
        raise ImportError("LeRobot datasets need pyarrow: pip install "
                          "'imle-policy[lerobot-format]'") from err
    return pyarrow


# -- names ----------------------------------------------------------------------------
#: The feature holding our simulator states (``Episode.states``, for replay). Not an
#: ``observation.*``, so LeRobot's policies never take it as an input.
STATES_FEATURE = "imle.states"
#: info.json's block of what LeRobot has no field for: our env, keys and masks.
IMLE_INFO = "imle"


def our_key(feature: str, has_images: bool, features=()) -> str | None:
    """Our observation key for a LeRobot feature name (None: not an observation).

    ``observation.state`` is the robot's own state: ``agent_pos`` beside images or an
    ``observation.environment_state`` (LeRobot's Push-T layouts), else ``state``."""
    if feature == "observation.state":
        beside = has_images or "observation.environment_state" in features
        return "agent_pos" if beside else "state"
    if feature == "observation.image":
        return "pixels"
    if feature.startswith("observation.images."):
        return feature[len("observation.images."):]
    if feature.startswith("observation."):
        return feature[len("observation."):]
    return None


def lerobot_feature(key: str, is_image: bool, keys=()) -> str:
    """The LeRobot feature name for one of our observation keys (inverse of our_key):
    ``agent_pos`` is ``observation.state``, and so is ``state`` unless ``agent_pos`` is
    exported too (then ``state`` is ``observation.environment_state``)."""
    if is_image:
        return "observation.image" if key == "pixels" else f"observation.images.{key}"
    if key == "agent_pos" or (key == "state" and "agent_pos" not in keys):
        return "observation.state"
    if key == "state":
        return "observation.environment_state"
    return f"observation.{key}"


# -- reading --------------------------------------------------------------------------
def read_info(root: Path) -> dict[str, Any]:
    path = root / "meta" / "info.json"
    if not path.exists():
        raise LeRobotFormatError(
            f"{root} is not a LeRobot dataset folder: it has no meta/info.json"
            + (" (it looks like LeRobot v1, with a .safetensors/arrow layout)"
               if (root / "train").exists() else ""))
    try:
        info = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise LeRobotFormatError(f"{path} is not valid JSON: {err}") from err
    version = str(info.get("codebase_version", "unknown"))
    if not version.startswith("v3."):
        raise LeRobotFormatError(
            f"{root} is a LeRobot {version} dataset; this reader takes {VERSION} "
            "(convert it with lerobot's own script, lerobot 0.7: python -m "
            "lerobot.scripts.convert_dataset_v21_to_v30 --repo-id=local/NAME "
            f"--root={root} --push-to-hub=false)")
    for key in ("fps", "features"):
        if key not in info:
            raise LeRobotFormatError(f"{path} has no {key!r}")
    return info


def _read_table(path: Path):
    pa = require_pyarrow()
    if not path.exists():
        raise LeRobotFormatError(f"missing file: {path}")
    try:
        return pa.parquet.read_table(path)
    except (pa.ArrowInvalid, OSError) as err:
        raise LeRobotFormatError(f"{path} is not a readable parquet file: {err}") from err


def _column(table, name: str, where: str) -> np.ndarray:
    if name not in table.column_names:
        raise LeRobotFormatError(f"{where} has no column {name!r} (it has {table.column_names})")
    col = table.column(name).combine_chunks()
    if hasattr(col.type, "list_size") or str(col.type).startswith(("list", "large_list")):
        flat = col.flatten().to_numpy(zero_copy_only=False)
        return flat.reshape(len(col), -1)
    return col.to_numpy(zero_copy_only=False)


def read_episodes_meta(root: Path) -> list[dict[str, Any]]:
    folder = root / "meta" / "episodes"
    files = sorted(folder.glob("chunk-*/file-*.parquet"))
    if not files:
        raise LeRobotFormatError(f"{root} has no meta/episodes/chunk-*/file-*.parquet")
    rows = []
    for path in files:
        rows += _read_table(path).to_pylist()
    return sorted(rows, key=lambda r: r["episode_index"])


def read_lerobot(root: str | os.PathLike) -> tuple[list[Episode], dict[str, Any]]:
    """Every episode of the LeRobot v3.0 dataset at ``root``, and its ``info.json``."""
    root = Path(root)
    info = read_info(root)
    features, fps = info["features"], float(info["fps"])
    if "action" not in features:
        raise LeRobotFormatError(f"{root}: meta/info.json lists no 'action' feature")
    images = [k for k, f in features.items() if f.get("dtype") in ("video", "image")]
    obs_features = {k: our_key(k, bool(images), features) for k in features
                    if our_key(k, bool(images), features)}
    obs_features.update((info.get(IMLE_INFO) or {}).get("obs_keys") or {})
    if not obs_features:
        raise LeRobotFormatError(f"{root}: no observation.* feature in meta/info.json")
    data_template = info.get("data_path", DATA_PATH)
    video_template = info.get("video_path", VIDEO_PATH)
    tables: dict[tuple, Any] = {}
    frames: dict[tuple, np.ndarray] = {}
    episodes = []
    for meta in read_episodes_meta(root):
        index, length = int(meta["episode_index"]), int(meta["length"])
        where = f"{root}: episode {index}"
        data_key = (int(meta["data/chunk_index"]), int(meta["data/file_index"]))
        if data_key not in tables:
            tables[data_key] = _read_table(root / data_template.format(
                chunk_index=data_key[0], file_index=data_key[1]))
        table = tables[data_key]
        rows = np.flatnonzero(_column(table, "episode_index", where) == index)
        if len(rows) != length:
            raise LeRobotFormatError(f"{where}: meta/episodes says {length} frames, the data "
                                     f"file holds {len(rows)}")
        rows = rows[np.argsort(_column(table, "frame_index", where)[rows], kind="stable")]
        obs = {}
        for feature, key in obs_features.items():
            dtype = features[feature]["dtype"]
            if dtype == "video":
                obs[key] = _episode_frames(root, video_template, feature, meta, fps, length,
                                           frames, where)
            elif dtype == "image":
                obs[key] = _parquet_images(table, feature, rows, where)
            else:
                obs[key] = _column(table, feature, where)[rows].astype(np.float32)
                obs[key] = obs[key].reshape(length, *features[feature]["shape"])
        actions = _column(table, "action", where)[rows].astype(np.float32).reshape(length, -1)
        rewards = (_column(table, "next.reward", where)[rows].astype(np.float32).reshape(-1)
                   if "next.reward" in table.column_names else None)
        dones = (_column(table, "next.done", where)[rows].astype(np.uint8).reshape(-1)
                 if "next.done" in table.column_names else None)
        states = (_column(table, STATES_FEATURE, where)[rows].astype(np.float64)
                  if STATES_FEATURE in table.column_names else None)
        attrs: dict[str, Any] = {"lerobot_episode_index": index}
        tasks = meta.get("tasks") or []
        if tasks:
            attrs["task"] = str(tasks[0])
        if "next.success" in table.column_names:
            attrs["success"] = bool(_column(table, "next.success", where)[rows].any())
        episode = Episode(actions, obs, rewards, dones, states=states, attrs=attrs,
                          name=f"demo_{index}")
        try:
            episode.check(where=where)
        except ValueError as err:
            raise LeRobotFormatError(str(err)) from err
        episodes.append(episode)
    return episodes, info


def _episode_frames(root: Path, template: str, feature: str, meta: dict, fps: float,
                    length: int, cache: dict, where: str) -> np.ndarray:
    try:
        chunk = int(meta[f"videos/{feature}/chunk_index"])
        file = int(meta[f"videos/{feature}/file_index"])
        start = float(meta[f"videos/{feature}/from_timestamp"])
    except KeyError as err:
        raise LeRobotFormatError(f"{where}: meta/episodes has no {err.args[0]!r}") from err
    key = (feature, chunk, file)
    if key not in cache:
        path = root / template.format(video_key=feature, chunk_index=chunk, file_index=file)
        if not path.exists():
            raise LeRobotFormatError(f"{where}: the video of {feature!r} is missing: {path}")
        try:
            cache[key] = video.read_frames(path)
        except video.VideoError as err:
            raise LeRobotFormatError(f"{where}: {err}") from err
    all_frames = cache[key]
    first = int(round(start * fps))
    if first + length > len(all_frames):
        raise LeRobotFormatError(
            f"{where}: {feature!r} needs frames {first}..{first + length - 1} of its video, "
            f"which has {len(all_frames)}")
    return all_frames[first:first + length]


def _parquet_images(table, feature: str, rows: np.ndarray, where: str) -> np.ndarray:
    import io

    import imageio.v3 as iio

    cells = table.column(feature).to_pylist()
    try:
        return np.stack([iio.imread(io.BytesIO(cells[i]["bytes"])) for i in rows])
    except (TypeError, KeyError, OSError, ValueError) as err:
        raise LeRobotFormatError(f"{where}: {feature!r} holds no readable image bytes: "
                                 f"{err}") from err


def import_lerobot(root: str | os.PathLike, out: str | os.PathLike, env_id: str | None = None,
                   env_kwargs: dict[str, Any] | None = None, overwrite: bool = False) -> Path:
    """Convert the LeRobot dataset at ``root`` to a demo file at ``out`` (atomically).

    ``env_id`` / ``env_kwargs`` name the env the demos belong to (for evaluation). Left
    out, they come from the dataset: the env our export wrote (info.json's ``imle``
    block), else ``robot_type`` where it names one of our envs. Without ``obs_type`` in
    ``env_kwargs``, the env's observation type whose keys and shapes match the data is
    chosen (LeRobot's keypoint Push-T is ``environment_state_agent_pos``). The fps, robot
    type, states and train/valid masks are kept."""
    from imle_gym.demos.store import save

    out = Path(out)
    refuse_to_overwrite(out, overwrite)
    episodes, info = read_lerobot(root)
    ours = info.get(IMLE_INFO) or {}
    if env_id is None:
        env_id = ours.get("env_id") or _our_env(info.get("robot_type"))
        if env_kwargs is None and env_id == ours.get("env_id"):
            env_kwargs = ours.get("env_kwargs")
    env_kwargs = dict(env_kwargs or {})
    if env_id and "obs_type" not in env_kwargs:
        obs_type = matching_obs_type(env_id, episodes[0].obs)
        if obs_type:
            env_kwargs["obs_type"] = obs_type
    attrs = {"fps": float(info["fps"]), "source": f"LeRobot {info['codebase_version']}: {root}"}
    if info.get("robot_type"):
        attrs["robot_type"] = str(info["robot_type"])
    names = {e.attrs["lerobot_episode_index"]: f"demo_{i}"  # the names save() gives
             for i, e in enumerate(episodes)}
    masks = {key: [names[i] for i in indices if i in names]
             for key, indices in (ours.get("masks") or {}).items()}
    return save(out, episodes, env_id, env_kwargs, overwrite=overwrite, attrs=attrs,
                masks=masks or None)


def _our_env(robot_type: str | None) -> str | None:
    from imle_gym import ENVS

    return robot_type if robot_type in ENVS else None


def matching_obs_type(env_id: str, obs: dict[str, np.ndarray]) -> str | None:
    """The ``obs_type`` of ``env_id`` whose observation keys and shapes are those of
    ``obs`` (None: no env module lists its types, or none matches, or the env's extra is
    missing here)."""
    import importlib

    import gymnasium as gym

    try:
        module = importlib.import_module(gym.spec(env_id).entry_point.split(":")[0])
    except (ImportError, gym.error.Error):
        return None
    shapes = {k: v.shape[1:] for k, v in obs.items()}
    for obs_type in getattr(module, "OBS_TYPES", ()):
        try:
            env = gym.make(env_id, obs_type=obs_type)
        except Exception:  # noqa: BLE001 - a type this env cannot build here
            continue
        space = env.observation_space
        env.close()
        theirs = ({k: s.shape for k, s in space.spaces.items()} if hasattr(space, "spaces")
                  else {"state": space.shape})
        if theirs == shapes:
            return obs_type
    return None
