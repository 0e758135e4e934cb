"""Observations re-rendered from a demo file's ``states``: stored in the file, or kept in a
bounded in-memory cache.

A file recorded with state observations can train a pixel policy: every row of
``states`` restores the recording env (``reset(options={"reset_to_state": row})``), whose
observation of ``obs_type`` is then what the camera saw at that step.
:func:`render_into_file` (``imle render-obs``) does it once and writes the images beside
the other observations, uint8, chunked one frame per chunk and gzip-compressed, under
the keys of the env's observation ``Dict`` (Push-T and UR3: ``pixels``, ``agent_pos``;
robomimic: ``agentview_image``, ``robot0_eye_in_hand_image``). Training then reads them
like any other key. Without stored images :meth:`DemoDataset.render_obs` renders in
memory, and keeps the most recent renders up to :data:`CACHE_BYTES`.

The size the images were rendered at goes in ``data.attrs["rendered_obs"]`` (JSON:
obs type -> the env keyword arguments used), so that training builds its env to match.
"""

from __future__ import annotations

import inspect
import json
import os
import shutil
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from tqdm.auto import tqdm

from imle_gym.demos.env_meta import env_from_meta, gym_env_of
from imle_gym.errors import InvalidInput, refuse_to_overwrite

RENDERED_ATTR = "rendered_obs"
CACHE_BYTES = 2 << 30  # in-memory renders kept per process (least recently used go first)


def size_kwarg(env_id: str) -> str:
    """The env keyword that sets an observation image's side (robomimic: ``camera_size``)."""
    from imle_gym.demos import robomimic_layout

    return "camera_size" if robomimic_layout.is_robomimic_task(env_id) else "obs_size"


def check_cameras_option(env_id: str) -> None:
    """Refuse ``cameras`` for an env whose constructor has no such argument."""
    import gymnasium as gym

    import imle_gym  # noqa: F401  (registers the imle/ ids)

    entry = gym.spec(env_id).entry_point
    env_class = gym.envs.registration.load_env_creator(entry) if isinstance(entry, str) else entry
    if "cameras" not in inspect.signature(env_class).parameters:
        raise InvalidInput(f"{env_id} has no choice of cameras (cameras=...); it renders "
                           "its own (robomimic tasks: all of the task's cameras)")


def rendered_kwargs(path: str | os.PathLike | None, obs_type: str) -> dict[str, Any] | None:
    """The env keyword arguments the file's stored ``obs_type`` images were rendered with
    (``{}`` for the env's defaults), or None when :func:`render_into_file` never stored
    them there."""
    if path is None or not Path(path).exists():
        return None
    with h5py.File(path, "r") as f:
        raw = f["data"].attrs.get(RENDERED_ATTR) if "data" in f else None
    done = json.loads(raw) if raw else {}
    return dict(done[obs_type]) if obs_type in done else None


def render_episode(env, states: np.ndarray) -> dict[str, np.ndarray] | np.ndarray:
    """The env's observations at each row of ``states`` (a dict of stacked arrays for a
    ``Dict`` space, else one stacked array). Envs whose reset costs more than a render
    (robosuite's) offer ``observation_at(state)``, used after one reset per episode."""
    observe = getattr(env.unwrapped, "observation_at", None)
    frames = [env.reset(options={"reset_to_state": states[0]})[0]]
    for row in states[1:]:
        frames.append(observe(row) if observe is not None else
                      env.reset(options={"reset_to_state": row})[0])
    if isinstance(frames[0], dict):
        return {k: np.stack([f[k] for f in frames]) for k in frames[0]}
    return np.stack(frames)


def as_obs_dict(rendered, obs_type: str) -> dict[str, np.ndarray]:
    return dict(rendered) if isinstance(rendered, dict) else {obs_type: rendered}


class RenderCache:
    """Least-recently-used renders, bounded by their total bytes."""

    def __init__(self, max_bytes: int = CACHE_BYTES) -> None:
        self.max_bytes = max_bytes
        self._items: OrderedDict[tuple, dict[str, np.ndarray]] = OrderedDict()
        self.bytes = 0

    def get(self, key: tuple) -> dict[str, np.ndarray] | None:
        value = self._items.get(key)
        if value is not None:
            self._items.move_to_end(key)
        return value

    def put(self, key: tuple, value: dict[str, np.ndarray]) -> None:
        size = sum(v.nbytes for v in value.values())
        if size > self.max_bytes:
            return
        if key in self._items:
            self.bytes -= sum(v.nbytes for v in self._items.pop(key).values())
        self._items[key] = value
        self.bytes += size
        while self.bytes > self.max_bytes:
            _, old = self._items.popitem(last=False)
            self.bytes -= sum(v.nbytes for v in old.values())

    def __len__(self) -> int:
        return len(self._items)


CACHE = RenderCache()  # the process's renders, shared by every DemoDataset


def render_into_file(path: str | os.PathLike, obs_type: str = "pixels_agent_pos",
                     size: int | None = None, out: str | os.PathLike | None = None,
                     overwrite: bool = False, progress: bool = True,
                     cameras: Sequence[str] | None = None) -> Path:
    """Render ``obs_type`` observations from ``states`` into a demo file.

    Keys the file lacks are added; image keys it already has are refused unless
    ``overwrite``; other keys it has (``agent_pos``, robomimic's low-dim keys) were
    recorded and are left as they are. The work happens on a copy (``<target>.partial``)
    that replaces ``out`` (default: the file itself) only when every demo is done.

    :param size: image side (default the env's own: 96 for Push-T and UR3, 84 robomimic).
    :param cameras: for envs with a ``cameras`` argument (UR3: ``["top", "angled"]``), the
        cameras to render; the first is ``pixels``, the others ``pixels_<name>``.
    :returns: the path written.
    """
    from imle_gym.demos import store

    src = Path(path)
    target = Path(out) if out is not None else src
    if target != src:
        refuse_to_overwrite(target, overwrite)
    meta = store.read_meta(src)
    env_id, _ = gym_env_of(meta)
    if not env_id:
        raise InvalidInput(f"{src} names no env in data.attrs['env_args'], so its states "
                           "cannot be rendered")
    kwargs = {"obs_type": obs_type} | ({size_kwarg(env_id): int(size)} if size else {})
    if cameras:
        check_cameras_option(env_id)
        kwargs["cameras"] = list(cameras)
    env = env_from_meta(meta, **kwargs)
    partial = target.with_name(target.name + ".partial")
    target.parent.mkdir(parents=True, exist_ok=True)  # -o results/pixels/x.hdf5 from scratch
    try:
        shutil.copyfile(src, partial)
        with h5py.File(partial, "r+") as f:
            data = f["data"]
            names = sorted((k for k in data if isinstance(data[k], h5py.Group)),
                           key=store.demo_sort_key)
            for name in tqdm(names, desc=f"render {obs_type}", unit="demo",
                             disable=not progress):
                _render_demo(data[name], name, env, obs_type, overwrite, src)
            done = json.loads(data.attrs.get(RENDERED_ATTR, "{}"))
            done[obs_type] = {k: v for k, v in kwargs.items() if k != "obs_type"}
            data.attrs[RENDERED_ATTR] = json.dumps(done)
        os.replace(partial, target)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    finally:
        env.close()
    return target


def _render_demo(group: h5py.Group, name: str, env, obs_type: str, overwrite: bool,
                 src: Path) -> None:
    if "states" not in group:
        raise InvalidInput(f"{src}: data/{name} has no 'states', so it cannot be re-rendered")
    rendered = as_obs_dict(render_episode(env, group["states"][()]), obs_type)
    obs = group.require_group("obs")
    for key, value in rendered.items():
        image = value.ndim == 4
        if key in obs:
            if not image:
                continue  # recorded low-dim values stay as recorded
            if not overwrite:
                raise FileExistsError(f"{src}: data/{name}/obs/{key} exists; pass "
                                      "overwrite=True (--overwrite) to render it again")
            del obs[key]
        options = {"chunks": (1, *value.shape[1:]), "compression": "gzip",
                   "compression_opts": 4} if image else {}
        obs.create_dataset(key, data=value, **options)
