"""One demonstration episode, as held in memory."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Episode:
    """A recorded episode: per-step arrays of equal length ``N`` and free-form attributes.

    ``obs`` maps an observation key (``"state"``, ``"pixels"``, ``"agent_pos"``, or
    robomimic's ``"robot0_eef_pos"`` ...) to an array ``(N, ...)``; ``obs[k][t]`` is what
    the policy saw when it chose ``actions[t]``. ``states[t]`` is the simulator state at
    that moment (what ``reset(options={"reset_to_state": ...})`` accepts).
    ``next_obs[k][t]``, where recorded, is what followed ``actions[t]`` (robomimic's
    ``next_obs``): ``obs`` shifted by one step, with the episode's final observation last.
    """

    actions: np.ndarray
    obs: dict[str, np.ndarray]
    rewards: np.ndarray | None = None
    dones: np.ndarray | None = None
    states: np.ndarray | None = None
    attrs: dict[str, Any] = field(default_factory=dict)
    name: str = ""
    next_obs: dict[str, np.ndarray] | None = None
    executed_actions: np.ndarray | None = None

    def __len__(self) -> int:
        return int(len(self.actions))

    @classmethod
    def from_steps(cls, obs: list[dict[str, np.ndarray]], actions: list, rewards: list,
                   dones: list, states: list | None = None,
                   attrs: dict[str, Any] | None = None,
                   final_obs: dict[str, np.ndarray] | None = None,
                   executed_actions: list | None = None) -> Episode:
        """Stack per-step records (one obs dict per step) into an episode; with
        ``final_obs`` (what the last action led to) it also holds ``next_obs``."""
        next_obs = None if final_obs is None else {
            k: np.stack([o[k] for o in obs[1:]] + [final_obs[k]]) for k in obs[0]}
        return cls(
            actions=np.stack([np.asarray(a, np.float32) for a in actions]),
            obs={k: np.stack([o[k] for o in obs]) for k in obs[0]},
            rewards=np.array(rewards, dtype=np.float32),
            dones=np.array(dones, dtype=np.uint8),
            states=None if states is None else np.stack(states),
            attrs=dict(attrs or {}), next_obs=next_obs,
            executed_actions=None if executed_actions is None else np.stack(
                [np.asarray(a, np.float32) for a in executed_actions]))

    @property
    def played_actions(self) -> np.ndarray:
        """What the env received at each step: ``executed_actions`` where they were
        recorded, else the labels in ``actions``."""
        return self.actions if self.executed_actions is None else self.executed_actions

    @property
    def success(self) -> bool | None:
        """Whether the episode reached the task's success, where it was recorded."""
        if "success" in self.attrs:
            return bool(self.attrs["success"])
        if self.dones is not None and len(self.dones):
            return bool(self.dones[-1])
        return None

    def check(self, where: str = "episode") -> None:
        """Raise ``ValueError`` naming the first inconsistency (lengths, NaN, shapes)."""
        n = len(self)
        if self.actions.ndim != 2:
            raise ValueError(f"{where}: actions must be (N, action_dim), got {self.actions.shape}")
        arrays = {"rewards": self.rewards, "dones": self.dones, "states": self.states,
                  "executed_actions": self.executed_actions}
        arrays.update({f"obs/{k}": v for k, v in self.obs.items()})
        arrays.update({f"next_obs/{k}": v for k, v in (self.next_obs or {}).items()})
        for key, arr in arrays.items():
            if arr is not None and len(arr) != n:
                raise ValueError(f"{where}: {key} has {len(arr)} steps but actions has {n}")
        if self.executed_actions is not None and self.executed_actions.shape != self.actions.shape:
            raise ValueError(f"{where}: executed_actions is {self.executed_actions.shape} but "
                             f"actions is {self.actions.shape}")
        arrays["actions"] = self.actions
        for key, arr in arrays.items():
            if arr is not None and np.issubdtype(arr.dtype, np.floating):
                bad = ~np.isfinite(arr)
                if bad.any():
                    step = int(np.argwhere(bad)[0][0])
                    raise ValueError(f"{where}: {key} holds NaN or inf (first at step {step})")
