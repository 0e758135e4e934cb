"""Diffusion Policy's conditional 1-D UNet over action chunks, timestep embedding optional.

The input "sample" is a chunk ``(B, T, A)`` (for IMLE: the latent ``z``); the condition
(observation features, plus a timestep embedding for the diffusion and flow baselines)
modulates every residual block by FiLM (per-channel scale and bias).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


class SinusoidalEmbedding(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000) * torch.arange(half, device=t.device) / (half - 1))
        args = t.float()[:, None] * freqs[None]
        return torch.cat([args.sin(), args.cos()], dim=-1)


class ConvBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int) -> None:
        super().__init__(
            nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2),
            nn.GroupNorm(groups, c_out),
            nn.Mish(),
        )


class FiLMResBlock(nn.Module):
    """Two conv blocks; the condition scales and shifts the first one's output."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.conv1 = ConvBlock(c_in, c_out, kernel, groups)
        self.conv2 = ConvBlock(c_out, c_out, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        h = self.conv1(x) * scale + bias
        return self.conv2(h) + self.skip(x)


class ConditionalUnet1D(nn.Module):
    """``forward(sample (B,T,A), cond (B,C), timestep (B,) | None) -> (B,T,A)``.

    ``T`` must be divisible by ``2 ** (len(down_dims) - 1)``.
    """

    def __init__(
        self,
        action_dim: int,
        cond_dim: int,
        down_dims: Sequence[int] = (256, 512, 1024),
        kernel_size: int = 5,
        n_groups: int = 8,
        timestep_embed_dim: int | None = None,
    ) -> None:
        super().__init__()
        self.timestep_encoder = None
        total_cond = cond_dim
        if timestep_embed_dim:
            d = timestep_embed_dim
            self.timestep_encoder = nn.Sequential(
                SinusoidalEmbedding(d), nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d)
            )
            total_cond += d
        dims = [action_dim, *down_dims]
        pairs = list(zip(dims[:-1], dims[1:]))
        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.down.append(nn.ModuleList([
                FiLMResBlock(c_in, c_out, total_cond, kernel_size, n_groups),
                FiLMResBlock(c_out, c_out, total_cond, kernel_size, n_groups),
                nn.Conv1d(c_out, c_out, 3, 2, 1) if not last else nn.Identity(),
            ]))
        mid = down_dims[-1]
        self.mid = nn.ModuleList([
            FiLMResBlock(mid, mid, total_cond, kernel_size, n_groups) for _ in range(2)
        ])
        self.up = nn.ModuleList()
        for c_in, c_out in reversed(pairs[1:]):  # every level up doubles the length again
            self.up.append(nn.ModuleList([
                FiLMResBlock(2 * c_out, c_in, total_cond, kernel_size, n_groups),
                FiLMResBlock(c_in, c_in, total_cond, kernel_size, n_groups),
                nn.ConvTranspose1d(c_in, c_in, 4, 2, 1),
            ]))
        start = down_dims[0]
        self.final = nn.Sequential(
            ConvBlock(start, start, kernel_size, n_groups), nn.Conv1d(start, action_dim, 1)
        )
        self.horizon_multiple = 2 ** (len(down_dims) - 1)

    def forward(self, sample: torch.Tensor, cond: torch.Tensor,
                timestep: torch.Tensor | None = None) -> torch.Tensor:
        if sample.shape[1] % self.horizon_multiple:
            raise ValueError(f"UNet horizon {sample.shape[1]} must be a multiple of "
                             f"{self.horizon_multiple} (2 ** (len(down_dims) - 1))")
        if self.timestep_encoder is not None:
            if timestep is None:
                raise ValueError("this UNet was built with a timestep embedding: pass timestep")
            cond = torch.cat([self.timestep_encoder(timestep), cond], dim=-1)
        x = sample.transpose(1, 2)
        skips = []
        for block1, block2, downsample in self.down:
            x = block2(block1(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for block in self.mid:
            x = block(x, cond)
        for block1, block2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(block2(block1(x, cond), cond))
        return self.final(x).transpose(1, 2)


class MlpGenerator(nn.Module):
    """A small MLP with the UNet's interface, for tiny problems (horizons of 1 work)."""

    def __init__(self, action_dim: int, cond_dim: int, horizon: int,
                 hidden: Sequence[int] = (256, 256), timestep_embed_dim: int | None = None):
        super().__init__()
        self.timestep_encoder = (SinusoidalEmbedding(timestep_embed_dim)
                                 if timestep_embed_dim else None)
        width = horizon * action_dim + cond_dim + (timestep_embed_dim or 0)
        layers: list[nn.Module] = []
        for h in hidden:
            layers += [nn.Linear(width, h), nn.Mish()]
            width = h
        layers.append(nn.Linear(width, horizon * action_dim))
        self.net = nn.Sequential(*layers)
        self.horizon, self.action_dim = horizon, action_dim

    def forward(self, sample: torch.Tensor, cond: torch.Tensor,
                timestep: torch.Tensor | None = None) -> torch.Tensor:
        parts = [sample.flatten(1), cond]
        if self.timestep_encoder is not None:
            if timestep is None:
                raise ValueError("this MLP was built with a timestep embedding: pass timestep")
            parts.append(self.timestep_encoder(timestep))
        out = self.net(torch.cat(parts, dim=-1))
        return out.view(-1, self.horizon, self.action_dim)
