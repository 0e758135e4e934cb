"""Per-dimension min-max scaling to [-1, 1], fitted on training data (images are scaled
by the observation encoder, imle_agents/nets/obs_encoder.py).

The statistics are buffers of a module (as LeRobot keeps them), so they live in the
policy's ``state_dict``, move with ``.to(device)`` and are folded into an export.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from imle_gym.errors import InvalidInput


class MinMaxNormalizer(nn.Module):
    """Maps each dimension's training range [min, max] to [-1, 1].

    A dimension that never changes in the training data maps to 0 (and back to its
    constant), so nothing is ever divided by zero. Before :meth:`fit_` the range is NaN.
    """

    def __init__(self, low: np.ndarray | torch.Tensor, high: np.ndarray | torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("low", torch.as_tensor(np.asarray(low, dtype=np.float32)))
        self.register_buffer("high", torch.as_tensor(np.asarray(high, dtype=np.float32)))

    @classmethod
    def unfitted(cls, dim: int) -> MinMaxNormalizer:
        return cls(np.full(dim, np.nan), np.full(dim, np.nan))

    @classmethod
    def fit(cls, data: np.ndarray) -> MinMaxNormalizer:
        low, high = _range(data)
        return cls(low, high)

    def fit_(self, data: np.ndarray) -> MinMaxNormalizer:
        """Set the range from ``data`` (N, D) in place; returns self."""
        low, high = _range(data)
        if low.shape != tuple(self.low.shape):
            raise InvalidInput(f"normaliser of {tuple(self.low.shape)} values fitted on data "
                               f"of {low.shape}")
        self.low.copy_(torch.as_tensor(low, dtype=torch.float32))
        self.high.copy_(torch.as_tensor(high, dtype=torch.float32))
        return self

    @property
    def fitted(self) -> bool:
        return bool(torch.isfinite(self.low).all() and torch.isfinite(self.high).all())

    def _affine(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        span = self.high - self.low
        constant = span < 1e-8
        scale = torch.where(constant, torch.ones_like(span), span / 2)
        return (self.high + self.low) / 2, scale, constant

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        centre, scale, constant = self._affine()
        y = (x - centre) / scale
        return torch.where(constant, torch.zeros_like(y), y)

    def unnormalize(self, y: torch.Tensor) -> torch.Tensor:
        centre, scale, constant = self._affine()
        y = torch.where(constant, torch.zeros_like(y), y)
        return y * scale + centre


def _range(data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    flat = np.asarray(data, dtype=np.float64).reshape(len(data), -1)
    if not np.all(np.isfinite(flat)):
        raise InvalidInput("cannot fit a normaliser on data with NaN or inf")
    return flat.min(axis=0).astype(np.float32), flat.max(axis=0).astype(np.float32)

