"""Per-environment rollout context that ``predict`` keeps: history, plan, randomness; and
the two rules every rollout of a chunk policy follows (``predict``, the fine-tuning
wrappers, ``SteeredAgent`` and the headroom bench all use them): which part of a chunk
is executed (:func:`executed_part`), and re-planning only the envs whose queue of
planned actions is empty (:func:`next_actions`)."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch


@dataclass
class EnvContext:
    """What one environment's rollout needs between ``predict`` calls."""

    history: deque  # the last T_o observations, each a dict key -> array
    generator: torch.Generator  # latent draws for this env
    queue: deque = field(default_factory=deque)  # planned actions not yet executed
    previous_chunk: torch.Tensor | None = None  # last chunk (env units), for consistency
    n_replans: int = 0


class PolicyContext:
    """The ``state`` that ``predict`` returns: one :class:`EnvContext` per env index.

    Pass it back to ``predict`` to continue the same rollouts; ``reset(i)`` clears env i.
    """

    def __init__(self, n_envs: int, obs_horizon: int, seed: int, deterministic: bool,
                 base_generator: torch.Generator) -> None:
        self.obs_horizon, self.seed, self.deterministic = obs_horizon, seed, deterministic
        self._base = base_generator
        self.envs = [self._fresh(i) for i in range(n_envs)]

    def __len__(self) -> int:
        return len(self.envs)

    def _fresh(self, index: int) -> EnvContext:
        if self.deterministic:
            # Seeded by env index: the same observations give the same actions.
            gen = torch.Generator().manual_seed(self.seed * 1_000_003 + index)
        else:
            gen = torch.Generator().manual_seed(
                int(torch.randint(2**62, (), generator=self._base))
            )
        return EnvContext(history=deque(maxlen=self.obs_horizon), generator=gen)

    def reset(self, index: int) -> None:
        self.envs[index] = self._fresh(index)

    def push(self, index: int, obs: dict[str, np.ndarray]) -> None:
        history = self.envs[index].history
        if not history:  # a new episode: its first observation fills the window
            history.extend([obs] * self.obs_horizon)
        else:
            history.append(obs)

    def window(self, indices: list[int]) -> dict[str, np.ndarray]:
        """Stacked observation windows (len(indices), T_o, ...) per key."""
        keys = self.envs[indices[0]].history[0].keys()
        return {k: np.stack([np.stack([h[k] for h in self.envs[i].history]) for i in indices])
                for k in keys}


def executed_part(chunks: np.ndarray, obs_horizon: int, action_horizon: int,
                  low: np.ndarray | None = None, high: np.ndarray | None = None) -> np.ndarray:
    """The ``T_a`` actions of chunks (..., T_p, A) that are executed: from the step of the
    newest observation (index ``T_o - 1``, as the chunk starts with the window's first
    step) on; clipped to ``[low, high]`` where given."""
    first = obs_horizon - 1
    part = chunks[..., first:first + action_horizon, :]
    return part if low is None else np.clip(part, low, high)


def next_actions(queues: Sequence[deque],
                 plan: Callable[[list[int]], Sequence[np.ndarray]]) -> np.ndarray:
    """One action per env: ``plan(need)`` is called once, batched, for the envs whose
    queue is empty and returns their executed actions, which are queued; then every env's
    next action is taken from its queue."""
    need = [i for i, queue in enumerate(queues) if not queue]
    if need:
        for i, actions in zip(need, plan(need)):
            queues[i].extend(actions)
    return np.stack([queue.popleft() for queue in queues])
