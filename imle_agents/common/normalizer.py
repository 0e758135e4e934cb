"""Per-dimension min-max scaling to [-1, 1], fitted on training data; images to [0, 1]."""

from __future__ import annotations

import numpy as np
import torch


class MinMaxNormalizer:
    """Maps each dimension's training range [min, max] to [-1, 1].

    A dimension that never changes in the training data maps to 0 (and back to its
    constant), so nothing is ever divided by zero.
    """

    def __init__(self, low: np.ndarray, high: np.ndarray) -> None:
        self.low = torch.as_tensor(np.asarray(low, dtype=np.float32))
        self.high = torch.as_tensor(np.asarray(high, dtype=np.float32))
        span = self.high - self.low
        self.constant = span < 1e-8
        self.scale = torch.where(self.constant, torch.ones_like(span), span / 2)
        self.centre = (self.high + self.low) / 2

    @classmethod
    def fit(cls, data: np.ndarray) -> MinMaxNormalizer:
        flat = np.asarray(data, dtype=np.float64).reshape(len(data), -1)
        if not np.all(np.isfinite(flat)):
            raise ValueError("cannot fit a normaliser on data with NaN or inf")
        return cls(flat.min(axis=0), flat.max(axis=0))

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        y = (x - self.centre.to(x.device)) / self.scale.to(x.device)
        return torch.where(self.constant.to(x.device), torch.zeros_like(y), y)

    def unnormalize(self, y: torch.Tensor) -> torch.Tensor:
        y = torch.where(self.constant.to(y.device), torch.zeros_like(y), y)
        return y * self.scale.to(y.device) + self.centre.to(y.device)

    def state_dict(self, prefix: str) -> dict[str, torch.Tensor]:
        return {f"{prefix}.low": self.low, f"{prefix}.high": self.high}

    @classmethod
    def from_state_dict(cls, tensors: dict[str, torch.Tensor], prefix: str) -> MinMaxNormalizer:
        return cls(tensors[f"{prefix}.low"].numpy(), tensors[f"{prefix}.high"].numpy())


def images_to_unit(x: torch.Tensor) -> torch.Tensor:
    """uint8 HWC images (..., H, W, C) to float CHW in [0, 1]."""
    return x.movedim(-1, -3).float() / 255.0
