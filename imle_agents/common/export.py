"""Export a trained policy for deployment: ONNX (onnxruntime) or TorchScript.

The exported graph is the EMA :class:`~imle_agents.common.policy.ChunkPolicy` with its
normalisers folded in. Inputs, in this order:

- one observation window per observation key, in the policy's key order (vector keys,
  then image keys, each sorted): ``(B, T_o, D)`` float32 vectors in env units, or
  ``(B, T_o, H, W, C)`` uint8 images;
- ``z``: latents ``(B, T_p, A)`` float32 from N(0, I) (``(B, k, T_p, A)`` for the
  candidate pass);
- ``noise`` (DDPM only): ``(B, steps - 1, T_p, A)`` float32 from N(0, I).

The output ``chunk`` is ``(B, T_p, A)`` in env units (``(B, k, T_p, A)`` candidates);
execute steps ``T_o - 1 .. T_o - 2 + T_a`` and clip them to the action space.
``input_names``/``output_names`` carry these names; the batch axis is dynamic.

Temporal consistency exports the candidate pass (``candidates=True``); the selection is
a few numpy lines on its output (docs/agents.md shows them). DDIM and Flow need no noise.
"""

from __future__ import annotations

import copy
import os
import warnings
from pathlib import Path

import torch
from torch import nn

from imle_gym.errors import InvalidInput
from imle_gym.files import written_atomically

FORMATS = ("onnx", "torchscript")


class ExportedPolicy(nn.Module):
    """Positional tensors in, chunks out: the form tracers and onnxruntime take."""

    def __init__(self, policy: nn.Module, candidates: bool) -> None:
        super().__init__()
        self.policy = policy
        self.keys = list(policy.vector_keys) + list(policy.image_keys)
        self.with_candidates = candidates
        self.with_noise = policy.sampler.noise_steps > 0

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        obs = dict(zip(self.keys, inputs[:len(self.keys)]))
        z = inputs[len(self.keys)]
        if self.with_candidates:
            return self.policy.candidates(obs, z)
        noise = inputs[len(self.keys) + 1] if self.with_noise else None
        return self.policy(obs, z, noise)


def example_inputs(agent, candidates: bool = False, batch: int = 2,
                   k: int = 4) -> dict[str, torch.Tensor]:
    """Named example inputs of the exported graph (random, right shapes and dtypes)."""
    policy, cfg = agent.ema.averaged, agent.config
    gen = torch.Generator().manual_seed(0)
    out = {}
    for key in list(policy.vector_keys) + list(policy.image_keys):
        space = agent.obs_spaces[key]
        shape = (batch, cfg.obs_horizon, *space.shape)
        if key in policy.image_keys:
            out[key] = torch.randint(0, 256, shape, generator=gen, dtype=torch.uint8)
        else:
            norm = policy.obs_normalizers[key]
            low, high = norm.low.cpu(), norm.high.cpu()
            out[key] = low + (high - low) * torch.rand(shape, generator=gen)
    out["z"] = torch.randn((batch, k, *agent.chunk_shape) if candidates
                           else (batch, *agent.chunk_shape), generator=gen)
    if policy.sampler.noise_steps and not candidates:
        out["noise"] = torch.randn((batch, policy.sampler.noise_steps, *agent.chunk_shape),
                                   generator=gen)
    return out


def export_policy(agent, path: str | os.PathLike, format: str = "onnx",
                  candidates: bool = False) -> Path:
    """Write ``agent``'s EMA policy to ``path`` (written under a temporary name first)."""
    if format not in FORMATS:
        raise InvalidInput(f"unknown export format {format!r}; choose one of {FORMATS}")
    if candidates and agent.policy.sampler.noise_steps:
        raise InvalidInput("the candidate pass is for one-step policies (IMLE, Flow)")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    policy = _cpu_copy(agent.ema.averaged)
    module = ExportedPolicy(policy, candidates).eval()
    inputs = example_inputs(agent, candidates)
    names = list(inputs)
    # The tracer warns about the shape checks it freezes (a batch-size broadcast, the UNet's
    # horizon check); they hold for every input of the documented shapes.
    with torch.no_grad(), warnings.catch_warnings(), written_atomically(path) as tmp:
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        if format == "torchscript":
            traced = torch.jit.trace(module, tuple(inputs.values()), check_trace=False)
            traced.save(str(tmp))
        else:
            _onnx(module, inputs, names, tmp, candidates)
    return path


def _onnx(module: nn.Module, inputs: dict[str, torch.Tensor], names: list[str],
          path: Path, candidates: bool) -> None:
    try:
        import onnx  # noqa: F401  - the exporter needs it
    except ImportError as err:
        raise ImportError("ONNX export needs onnx: pip install 'imle-policy[export]'") from err
    dynamic = {n: {0: "batch"} for n in [*names, "chunk"]}
    if candidates:  # and any number of candidates per window
        dynamic["z"] = dynamic["chunk"] = {0: "batch", 1: "candidates"}
    # The TorchScript-based exporter: the dynamo one needs onnxscript, one more package.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(module, tuple(inputs.values()), str(path), input_names=names,
                          output_names=["chunk"], dynamic_axes=dynamic, opset_version=17,
                          dynamo=False)


def _cpu_copy(policy: nn.Module) -> nn.Module:
    return copy.deepcopy(policy).cpu().eval()
