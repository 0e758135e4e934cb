"""Limits the server applies to every command, whatever the client sends."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces


class UnsafeAction(ValueError):
    """A command refused outright (wrong shape, NaN or infinite values)."""


@dataclass
class SafetyLimits:
    """Clip to the action bounds, then cap the change from the previous command.

    ``max_relative_target`` (action units, per step and per dimension) is LeRobot's
    name for the same guard: a policy that jumps across the workspace moves at most this
    far per step. None turns the cap off. Counters say how often each limit acted.
    """

    action_space: spaces.Box
    max_relative_target: float | None = None
    n_clipped: int = 0
    n_rate_limited: int = 0
    n_refused: int = 0

    def apply(self, action: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
        space = self.action_space
        action = np.asarray(action, dtype=np.float64)
        if action.shape != space.shape:
            self.n_refused += 1
            raise UnsafeAction(f"action has shape {action.shape}; the robot takes {space.shape}")
        if not np.all(np.isfinite(action)):
            self.n_refused += 1
            raise UnsafeAction(f"action has NaN or infinite values: {action.tolist()}")
        clipped = np.clip(action, space.low, space.high)
        if not np.array_equal(clipped, action):
            self.n_clipped += 1
        if self.max_relative_target is not None and previous is not None:
            step = np.clip(clipped - previous, -self.max_relative_target,
                           self.max_relative_target)
            if not np.array_equal(previous + step, clipped):
                self.n_rate_limited += 1
            clipped = previous + step
        return clipped.astype(space.dtype)

    def counters(self) -> dict[str, int]:
        return {"clipped": self.n_clipped, "rate_limited": self.n_rate_limited,
                "refused": self.n_refused}
