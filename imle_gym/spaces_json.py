"""Gymnasium spaces to and from JSON: one codec for checkpoints and the robot protocol."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from gymnasium import spaces


def _array(values: np.ndarray) -> list:
    """Bounds as a list; a single value when every element shares it (image spaces)."""
    flat = values.ravel()
    if flat.size and np.all(flat == flat[0]):
        flat = flat[:1]
    # JSON has no infinity: write it as a string so any JSON reader accepts the file.
    return [v if np.isfinite(v) else ("inf" if v > 0 else "-inf") for v in flat.tolist()]


def space_to_dict(space: spaces.Space) -> dict[str, Any]:
    if isinstance(space, spaces.Box):
        return {"type": "Box", "shape": list(space.shape), "dtype": str(space.dtype),
                "low": _array(space.low), "high": _array(space.high)}
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.Dict):
        return {"type": "Dict", "spaces": {k: space_to_dict(s) for k, s in space.spaces.items()}}
    raise TypeError(f"cannot encode a {type(space).__name__} space (Box, Discrete, Dict only)")


def space_from_dict(data: dict[str, Any]) -> spaces.Space:
    kind = data.get("type")
    if kind == "Box":
        shape = tuple(data["shape"])
        low, high = (np.broadcast_to(np.array([float(v) for v in data[k]]), shape)
                     if len(data[k]) == 1 else np.array([float(v) for v in data[k]]).reshape(shape)
                     for k in ("low", "high"))
        return spaces.Box(low.astype(data["dtype"]), high.astype(data["dtype"]), shape,
                          dtype=np.dtype(data["dtype"]))
    if kind == "Discrete":
        return spaces.Discrete(data["n"], start=data.get("start", 0))
    if kind == "Dict":
        return spaces.Dict({k: space_from_dict(v) for k, v in data["spaces"].items()})
    raise ValueError(f"unknown space type {kind!r} in {data!r}")


def dumps(space: spaces.Space) -> str:
    return json.dumps(space_to_dict(space))


def loads(text: str) -> spaces.Space:
    return space_from_dict(json.loads(text))
