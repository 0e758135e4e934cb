"""Observation windows -> one conditioning vector per window.

Vector keys are min-max normalised outside (by the agent) and flattened; each image key
gets its own ResNet-18-GN (one encoder per camera), with a random crop while training and
a centre crop at inference, as Diffusion Policy does. Features of the ``T_o`` frames are
concatenated.
"""

from __future__ import annotations

import torch
from torch import nn

from imle_agents.nets.resnet import ResNet18GN


class ObsEncoder(nn.Module):
    def __init__(self, vector_dims: dict[str, int], image_shapes: dict[str, tuple[int, int, int]],
                 obs_horizon: int, crop_fraction: float = 0.9) -> None:
        super().__init__()
        self.vector_keys = sorted(vector_dims)
        self.image_keys = sorted(image_shapes)
        self.image_encoders = nn.ModuleDict({k: ResNet18GN(image_shapes[k][-1])
                                             for k in self.image_keys})
        self.crops = {k: (int(round(image_shapes[k][0] * crop_fraction)),
                          int(round(image_shapes[k][1] * crop_fraction))) for k in self.image_keys}
        per_step = sum(vector_dims.values()) + ResNet18GN.out_dim * len(self.image_keys)
        self.out_dim = per_step * obs_horizon

    def _crop(self, key: str, x: torch.Tensor) -> torch.Tensor:
        h, w = self.crops[key]
        H, W = x.shape[-2:]
        if (h, w) == (H, W):
            return x
        if not self.training:
            top, left = (H - h) // 2, (W - w) // 2
            return x[..., top:top + h, left:left + w]
        n = x.shape[0]  # a different crop for every image of the batch
        dev = x.device
        rows = torch.randint(0, H - h + 1, (n, 1), device=dev) + torch.arange(h, device=dev)
        cols = torch.randint(0, W - w + 1, (n, 1), device=dev) + torch.arange(w, device=dev)
        batch = torch.arange(n, device=x.device)[:, None, None]
        return x.permute(0, 2, 3, 1)[batch, rows[:, :, None], cols[:, None, :]].permute(0, 3, 1, 2)

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """``obs[key]``: (B, T_o, D) normalised vectors or (B, T_o, C, H, W) in [0, 1]."""
        parts = [obs[k].flatten(2) for k in self.vector_keys]
        for key in self.image_keys:
            images = obs[key]
            b, t = images.shape[:2]
            feats = self.image_encoders[key](self._crop(key, images.flatten(0, 1)))
            parts.append(feats.view(b, t, -1))
        return torch.cat(parts, dim=-1).flatten(1)
