"""ResNet-18 with GroupNorm in place of BatchNorm, in plain torch (no torchvision).

GroupNorm keeps features independent of batch composition, which matters for a policy
evaluated one observation at a time and for EMA weights; groups = channels // 16, as in
Diffusion Policy's encoder. Trained from scratch: no weights are downloaded.
"""

from __future__ import annotations

import torch
from torch import nn


def _norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(max(1, channels // 16), channels)


class BasicBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.norm1 = _norm(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.norm2 = _norm(c_out)
        self.down = None
        if stride != 1 or c_in != c_out:
            self.down = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), _norm(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = torch.relu(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        return torch.relu(out + (x if self.down is None else self.down(x)))


class ResNet18GN(nn.Module):
    """Image (B, 3, H, W) in [0, 1] -> feature vector (B, 8 * width).

    ``width`` is the first stage's channels (64 in ResNet-18; the four stages have
    width, 2, 4 and 8 times it). Half width costs about a quarter of the FLOPs.
    """

    def __init__(self, in_channels: int = 3, width: int = 64) -> None:
        super().__init__()
        self.out_dim = 8 * width
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, width, 7, 2, 3, bias=False), _norm(width), nn.ReLU(),
            nn.MaxPool2d(3, 2, 1),
        )
        layers, c_in = [], width
        for factor, stride in ((1, 1), (2, 2), (4, 2), (8, 2)):
            c_out = factor * width
            layers += [BasicBlock(c_in, c_out, stride), BasicBlock(c_out, c_out, 1)]
            c_in = c_out
        self.layers = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers(self.stem(x)).mean(dim=(2, 3))
