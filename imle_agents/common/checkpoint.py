"""The checkpoint format: one zip holding config, weights, normaliser and spaces.

::

    meta.json             format version, agent class, library version, config, policy
                          alias, spaces (imle_gym.spaces_json), obs keys, env id, step count
    weights.safetensors   the ChunkPolicy's state ("policy.*": weights and normaliser
                          buffers) and its EMA ("ema.*"; the EMA alone in an
                          inference-only checkpoint)
    optimizer.pt          optimiser and scheduler state, for resuming (torch, tensors only;
                          left out by ``save(..., include_optimizer=False)``)

Format 1 (before the policy was one module) kept raw weights as "model.*" and the
normalisers as "norm.<key>.low/high"; :func:`upgrade_tensors` maps them to format 2.

Written to a temporary file and renamed into place; loading maps every tensor to the
requested device, so a GPU checkpoint loads on a CPU.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from imle_gym.errors import InvalidInput
from imle_gym.files import written_atomically

FORMAT_VERSION = 2


def save_checkpoint(path: str | os.PathLike, meta: dict[str, Any],
                    tensors: dict[str, torch.Tensor], optimizer_state: dict | None) -> Path:
    path = Path(path)
    if path.suffix != ".zip":
        path = path.with_name(path.name + ".zip")
    path.parent.mkdir(parents=True, exist_ok=True)
    contiguous = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    # Trained float weights deflate by 8% at most (a Square agent: to 0.925 and 0.917 of
    # their size), and deflating the default-size agent (61M parameters, 0.9 GB with its
    # optimizer) took 37 s a save against 3.3 s stored (AMD EPYC): the arrays are stored
    # as they are, the JSON is deflated.
    with written_atomically(path) as tmp, \
            zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED) as zf:
        zf.writestr("meta.json", json.dumps({"format_version": FORMAT_VERSION, **meta}, indent=2),
                    compress_type=zipfile.ZIP_DEFLATED)
        zf.writestr("weights.safetensors", st_save(contiguous))
        if optimizer_state is not None:
            buffer = io.BytesIO()
            torch.save(optimizer_state, buffer)
            zf.writestr("optimizer.pt", buffer.getvalue())
    return path


def read_meta(path: str | os.PathLike) -> dict[str, Any]:
    """A checkpoint's ``meta.json`` alone (any agent's zip, SteeredAgent's included)."""
    try:
        with zipfile.ZipFile(path) as zf:
            return json.loads(zf.read("meta.json"))
    except FileNotFoundError:
        raise
    except (zipfile.BadZipFile, KeyError, ValueError) as err:
        raise InvalidInput(f"{path} is not an imle-policy checkpoint: {err}") from err


def load_checkpoint(path: str | os.PathLike, device: str | torch.device = "cpu"):
    """``(meta, tensors, optimizer_state or None)``; clear errors for foreign files."""
    path = Path(path)
    if not path.exists() and path.with_name(path.name + ".zip").exists():
        path = path.with_name(path.name + ".zip")
    if not path.exists():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            if "meta.json" not in names or "weights.safetensors" not in names:
                raise InvalidInput(f"{path} is a zip but not an imle-policy checkpoint "
                                   f"(it holds {sorted(names)[:5]})")
            meta = json.loads(zf.read("meta.json"))
            tensors = st_load(zf.read("weights.safetensors"))
            optimizer_state = None
            if "optimizer.pt" in names:
                optimizer_state = torch.load(io.BytesIO(zf.read("optimizer.pt")),
                                             map_location=device, weights_only=True)
    except zipfile.BadZipFile as err:
        raise InvalidInput(f"{path} is not a checkpoint zip (corrupt or another format)") from err
    version = meta.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise InvalidInput(f"{path} has checkpoint format {version}; this imle-policy reads up "
                           f"to {FORMAT_VERSION}: upgrade imle-policy to load it")
    return meta, {k: v.to(device) for k, v in tensors.items()}, optimizer_state


def upgrade_tensors(tensors: dict[str, torch.Tensor], version: int) -> dict[str, torch.Tensor]:
    """A checkpoint's tensors in the newest format's names."""
    if version >= 2:
        return tensors
    out = {}
    for key, value in tensors.items():
        if key.startswith("model."):
            out["policy." + key[len("model."):]] = value
        elif key.startswith("ema."):
            out[key] = value
        elif key.startswith("norm."):
            name, bound = key[len("norm."):].rsplit(".", 1)
            where = "action_normalizer" if name == "action" else f"obs_normalizers.{name}"
            for prefix in ("policy", "ema"):
                out[f"{prefix}.{where}.{bound}"] = value
    return out
