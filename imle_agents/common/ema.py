"""Exponential moving average of weights, used for evaluation."""

from __future__ import annotations

import copy

import torch
from torch import nn


class EMA:
    """Keeps ``averaged`` close to the recent history of ``model``'s weights.

    The decay ramps up as ``min(decay, (1 + step) / (10 + step))`` so the average
    follows quickly while the weights are still far from their final values.
    """

    def __init__(self, model: nn.Module, decay: float = 0.995) -> None:
        self.decay = decay
        self.averaged = copy.deepcopy(model).eval().requires_grad_(False)
        self.step = 0

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.step += 1
        d = min(self.decay, (1 + self.step) / (10 + self.step))
        for avg, new in zip(self.averaged.parameters(), model.parameters()):
            avg.lerp_(new.detach(), 1 - d)
        for avg, new in zip(self.averaged.buffers(), model.buffers()):
            avg.copy_(new)
