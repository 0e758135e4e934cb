"""The training view of demos: windows of ``T_o`` observations and ``T_p`` actions.

A window is anchored at its oldest observation ``s``; it holds observations
``s .. s+T_o-1`` and actions ``s .. s+T_p-1`` of one episode. Episode edges are padded by
repeating the first / last frame (``T_o-1`` windows reach before the start and up to
``T_p-1`` actions past the end), as Diffusion Policy's sequence sampler does, so every
recorded step is the current observation of some window.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from imle_gym.demos.dataset import DemoDataset


class SequenceDataset:
    """Fixed-length windows over a :class:`DemoDataset`, gathered in vectorised batches.

    ``len(ds)`` windows; ``ds[i]`` and ``ds.batch(indices)`` return
    ``{"obs": {key: (T_o, ...)}, "actions": (T_p, A)}`` (batched: a leading axis).
    """

    def __init__(
        self,
        demos: DemoDataset,
        obs_keys: Sequence[str],
        obs_horizon: int = 2,
        pred_horizon: int = 16,
    ) -> None:
        if obs_horizon < 1 or pred_horizon < 1:
            raise ValueError("obs_horizon and pred_horizon must be at least 1")
        missing = [k for k in obs_keys if k not in demos.episodes[0].obs]
        if missing:
            raise KeyError(f"demos have no observation key(s) {missing}; they have "
                           f"{demos.obs_keys}")
        self.obs_keys = list(obs_keys)
        self.obs_horizon, self.pred_horizon = obs_horizon, pred_horizon
        self.obs = {k: np.concatenate([e.obs[k] for e in demos.episodes]) for k in obs_keys}
        self.actions = np.concatenate([e.actions for e in demos.episodes]).astype(np.float32)
        obs_idx, act_idx, offset = [], [], 0
        for ep in demos.episodes:
            n = len(ep)
            starts = np.arange(-(obs_horizon - 1), n)
            obs_idx.append(offset + np.clip(starts[:, None] + np.arange(obs_horizon), 0, n - 1))
            act_idx.append(offset + np.clip(starts[:, None] + np.arange(pred_horizon), 0, n - 1))
            offset += n
        self.obs_index = np.concatenate(obs_idx)
        self.action_index = np.concatenate(act_idx)

    def __len__(self) -> int:
        return len(self.obs_index)

    def batch(self, indices: np.ndarray) -> dict:
        indices = np.asarray(indices)
        rows = self.obs_index[indices]
        return {
            "obs": {k: v[rows] for k, v in self.obs.items()},
            "actions": self.actions[self.action_index[indices]],
        }

    def __getitem__(self, index: int) -> dict:
        return self.batch(np.asarray(index))
