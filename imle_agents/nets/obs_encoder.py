"""Observation windows -> one conditioning vector per window.

Vector keys are min-max normalised outside (by the agent) and flattened; each image key
gets its own ResNet-18-GN (one encoder per camera), with a random crop while training and
a centre crop at inference, as Diffusion Policy does. Features of the ``T_o`` frames are
concatenated.

Images arrive as uint8 HWC: they are cropped while still uint8 (a quarter of the bytes
of float), and the HWC -> CHW view that follows is already PyTorch's ``channels_last``
layout, which oneDNN's convolutions run fastest in on CPU. ``bf16=True`` runs the image
encoders under bfloat16 autocast while training (about 2x on CPUs with AVX-512 BF16 or
AMX); inference stays float32, so predictions and exports do not depend on it.
"""

from __future__ import annotations

import torch
from torch import nn

from imle_agents.nets.resnet import ResNet18GN


class ObsEncoder(nn.Module):
    def __init__(self, vector_dims: dict[str, int], image_shapes: dict[str, tuple[int, int, int]],
                 obs_horizon: int, crop_fraction: float = 0.9, image_width: int = 64,
                 bf16: bool = False) -> None:
        super().__init__()
        self.vector_keys = sorted(vector_dims)
        self.image_keys = sorted(image_shapes)
        self.image_encoders = nn.ModuleDict({k: ResNet18GN(image_shapes[k][-1], image_width)
                                             for k in self.image_keys})
        self.crops = {k: (int(round(image_shapes[k][0] * crop_fraction)),
                          int(round(image_shapes[k][1] * crop_fraction))) for k in self.image_keys}
        self.bf16 = bf16
        per_step = sum(vector_dims.values()) + sum(e.out_dim for e in self.image_encoders.values())
        self.out_dim = per_step * obs_horizon

    def _crop(self, key: str, x: torch.Tensor) -> torch.Tensor:
        """Crop images (N, H, W, C): random per image while training, centred otherwise."""
        h, w = self.crops[key]
        H, W = x.shape[1:3]
        if (h, w) == (H, W):
            return x
        if not self.training:
            top, left = (H - h) // 2, (W - w) // 2
            return x[:, top:top + h, left:left + w]
        n, dev = x.shape[0], x.device  # a different crop for every image of the batch
        rows = torch.randint(0, H - h + 1, (n, 1), device=dev) + torch.arange(h, device=dev)
        cols = torch.randint(0, W - w + 1, (n, 1), device=dev) + torch.arange(w, device=dev)
        batch = torch.arange(n, device=dev)[:, None, None]
        return x[batch, rows[:, :, None], cols[:, None, :]]

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """``obs[key]``: (B, T_o, D) normalised vectors or (B, T_o, H, W, C) uint8 images."""
        parts = [obs[k].flatten(2) for k in self.vector_keys]
        for key in self.image_keys:
            images = obs[key]
            b, t = images.shape[:2]
            crops = self._crop(key, images.flatten(0, 1))
            unit = crops.permute(0, 3, 1, 2).float() / 255.0  # channels_last CHW in [0, 1]
            with torch.autocast(unit.device.type, torch.bfloat16,
                                enabled=self.bf16 and self.training):
                feats = self.image_encoders[key](unit)
            parts.append(feats.float().view(b, t, -1))
        return torch.cat(parts, dim=-1).flatten(1)
