"""Configuration presets: the CPU preset that ``imle demo``, ``imle train`` and the suites
start from, and the hardware check that decides whether it uses bfloat16.

bfloat16 pays only where the CPU computes it natively (AVX512-BF16 or AMX: recent Intel
Xeons and AMD Zen 4+). Elsewhere PyTorch emulates it in software: on an AMD EPYC Zen 2
(AVX2) an IMLE step with bf16 candidates took 9.4 s against well under a second in
float32 (docs/benchmarks.md). The preset therefore turns bf16 on only when
:func:`cpu_has_native_bf16` says so, and on the other CPUs, where the float32 candidate
pass costs about twice as much, draws m = 10 candidates instead of 20 (:data:`FLOAT32_CPU`;
on that EPYC the main job scored 0.555 with m = 10 against 0.321 with m = 20, and the
modes bench covers the same modes). Explicit config keys still win.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import fields

import torch

#: The CPU preset: a small UNet that trains well in minutes on 2 cores; each matched
#: latent reused for 4 visits (about 2.2x the steps in the same time on Push-T:
#: docs/benchmarks.md); image encoders at half width. The ``BF16_KEYS`` (bf16
#: candidates, bf16 image encoder) are on only where the CPU has native bf16.
CPU_PRESET = {"down_dims": (64, 128, 256), "learning_rate": 3e-4, "warmup_steps": 200,
              "candidate_autocast": True, "candidate_reuse": 4, "image_width": 32,
              "image_bf16": True}
BF16_KEYS = ("candidate_autocast", "image_bf16")
#: What the preset changes on a CPU without native bf16: float32 throughout, and half the
#: candidates, so that a fresh RS-IMLE match costs about what it costs in bf16.
FLOAT32_CPU = {"candidate_autocast": False, "image_bf16": False, "n_samples": 10}


@functools.cache
def cpu_has_native_bf16() -> bool:
    """Whether this CPU runs bfloat16 matmuls and convolutions in hardware (AVX512-BF16
    or AMX tiles), as PyTorch's own CPU capability checks report it. False where the
    check is missing from this torch build: emulated bf16 is the costly mistake."""
    checks = [getattr(torch.cpu, name, None)
              for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
    return any(check() for check in checks if check is not None)


def cpu_preset(agent_class, reuse_latents: bool = True,
               native_bf16: bool | None = None) -> dict:
    """:data:`CPU_PRESET` restricted to the keys ``agent_class``'s config has (the
    baselines have no ``candidate_autocast`` or ``candidate_reuse``).

    ``reuse_latents=False``: every IMLE step matches afresh, as Algorithm 1 is written
    (suites that compare methods at equal gradient steps). ``native_bf16``: whether the
    CPU computes bf16 natively (default: :func:`cpu_has_native_bf16`); if not, the
    preset takes :data:`FLOAT32_CPU`."""
    preset = dict(CPU_PRESET)
    if not (cpu_has_native_bf16() if native_bf16 is None else native_bf16):
        preset.update(FLOAT32_CPU)
    if not reuse_latents:
        preset["candidate_reuse"] = 1
    known = {f.name for f in fields(agent_class.config_class)}
    return {k: v for k, v in preset.items() if k in known}


def warn_if_emulated_bf16(config, device: torch.device, has_images: bool) -> None:
    """Warn when a config asks for bf16 training on a CPU that emulates it (a preset or
    a checkpoint from another machine), naming the keys to turn off. ``image_bf16``
    counts only for a policy with images."""
    asked = [k for k in BF16_KEYS if getattr(config, k, False)
             and (has_images or k != "image_bf16")]
    if asked and device.type == "cpu" and not cpu_has_native_bf16():
        keys = ", ".join(f"{k}=False" for k in asked)
        warnings.warn(f"this CPU has no native bfloat16 (AVX512-BF16 or AMX), so PyTorch "
                      f"emulates it and training steps run several times slower: set "
                      f"{keys} (imle train: --config {asked[0]}=False)", stacklevel=3)
