"""The ``imle`` policy: imle_agents' :class:`~imle_agents.common.policy.ChunkPolicy`
(observation encoder, one-step generator, min-max normalisers as buffers) trained by
imle_agents' RS-IMLE loss, behind LeRobot's :class:`PreTrainedPolicy` API.

LeRobot hands the policy unnormalised batches (the processors pass values through,
``configuration_imle``): vectors as floats, images as floats in [0, 1], channels first,
which become the uint8 HWC frames imle_agents' encoder takes. The normalisers are fitted
from the dataset's min/max statistics when the policy is made for training, and loaded
with the weights afterwards.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch
from gymnasium import spaces
from lerobot.configs.types import FeatureType
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.utils import populate_queues
from lerobot.utils.constants import ACTION
from torch import Tensor

from imle_agents.common.policy import BOX_KEY, ChunkPolicy, OneStepSampler
from imle_agents.imle import rs_imle_losses
from imle_gym.demos.lerobot_format import our_key
from lerobot_policy_imle.configuration_imle import IMLEConfig


def observation_keys(config: IMLEConfig) -> dict[str, str]:
    """LeRobot input feature -> the observation key inside imle_agents' policy: ``obs``
    for a lone vector or image (as ``IMLEAgent`` names a Box observation), otherwise the
    key ``imle import-demos`` gives the feature (``observation.state`` is ``agent_pos``
    beside images, ``observation.images.top`` is ``top`` ...). The same keys on both
    sides let one state dict serve the plugin and ``IMLEAgent`` (``convert.py``); the
    config's ``obs_keys``, where set, say them outright."""
    if config.obs_keys:
        return dict(config.obs_keys)
    used = sorted(name for name, ft in config.input_features.items()
                  if ft.type in (FeatureType.STATE, FeatureType.ENV, FeatureType.VISUAL))
    if len(used) == 1:
        return {used[0]: BOX_KEY}
    return demo_keys(config)


def demo_keys(config: IMLEConfig) -> dict[str, str]:
    """LeRobot input feature -> its key in our demo files (``imle import-demos``)."""
    used = {name: ft for name, ft in config.input_features.items()
            if ft.type in (FeatureType.STATE, FeatureType.ENV, FeatureType.VISUAL)}
    has_images = any(ft.type is FeatureType.VISUAL for ft in used.values())
    return {name: our_key(name, has_images, set(used)) for name in sorted(used)}


def observation_spaces(config: IMLEConfig) -> dict[str, spaces.Box]:
    """The gymnasium spaces imle_agents builds its encoder from (images HWC uint8)."""
    out = {}
    for name, key in observation_keys(config).items():
        ft = config.input_features[name]
        if ft.type is FeatureType.VISUAL:
            c, h, w = ft.shape
            out[key] = spaces.Box(0, 255, (h, w, c), np.uint8)
        else:
            out[key] = spaces.Box(-np.inf, np.inf, tuple(ft.shape), np.float32)
    return out


class IMLEPolicy(PreTrainedPolicy):
    """IMLE Policy in LeRobot: ``lerobot-train --policy.type=imle``; acts through
    ``select_action`` (a queue of ``n_action_steps`` actions per generated chunk)."""

    config_class = IMLEConfig
    name = "imle"

    def __init__(self, config: IMLEConfig, dataset_stats: dict | None = None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.keys = observation_keys(config)
        self.image_features = [n for n in self.keys
                               if config.input_features[n].type is FeatureType.VISUAL]
        action_dim = int(config.action_feature.shape[0])
        self.model = ChunkPolicy(observation_spaces(config), action_dim, config.agent_config(),
                                 OneStepSampler())
        if dataset_stats is not None:
            self.fit_normalizers(dataset_stats)
        self.reset()

    def fit_normalizers(self, stats: dict) -> None:
        """Set the min-max normalisers from LeRobot's dataset statistics."""
        def bounds(feature: str) -> np.ndarray:
            if feature not in stats or not {"min", "max"} <= set(stats[feature]):
                raise ValueError(f"the dataset statistics have no min/max of {feature!r}; "
                                 "recompute them (lerobot's stats) before training")
            return np.stack([np.asarray(stats[feature][k], np.float32).reshape(-1)
                             for k in ("min", "max")])

        self.model.action_normalizer.fit_(bounds(ACTION))
        for name, key in self.keys.items():
            if key in self.model.obs_normalizers:
                self.model.obs_normalizers[key].fit_(bounds(name))

    def get_optim_params(self):
        return self.parameters()

    def reset(self) -> None:
        """Clear the observation history and the queued actions (call at episode start)."""
        self._queues = {name: deque(maxlen=self.config.n_obs_steps) for name in self.keys}
        self._queues[ACTION] = deque(maxlen=self.config.n_action_steps)

    def _windows(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """LeRobot windows (B, T_o, ...) -> imle_agents' observation windows."""
        out = {}
        for name, key in self.keys.items():
            value = batch[name]
            if name in self.image_features:  # (B, T_o, C, H, W) in [0, 1] -> uint8 HWC
                value = (value.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 1, 3, 4, 2)
            out[key] = value
        return out

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """The RS-IMLE loss of a training batch (the paper's Algorithm 1)."""
        cond = self.model.condition(self._windows(batch))
        target = self.model.action_normalizer.normalize(batch[ACTION].float())
        cfg = self.config
        losses = rs_imle_losses(self.model.generator, cond, target, cfg.n_samples, cfg.epsilon)
        if losses is None:  # every candidate within epsilon: nothing to pull this step
            return cond.sum() * 0.0, {"kept_fraction": 0.0}
        return losses.mean(), {"kept_fraction": len(losses) / len(target)}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], *, noise: Tensor | None = None
                             ) -> Tensor:
        """The ``n_action_steps`` actions (B, T_a, A) to execute from observation windows
        (B, T_o, ...); ``noise`` is the latent z (B, T_p, A), drawn from N(0, I) if None."""
        windows = self._windows(batch)
        n = next(iter(windows.values())).shape[0]
        device = next(self.parameters()).device
        z = noise if noise is not None else torch.randn((n, *self.model.chunk_shape),
                                                         device=device)
        chunks = self.model(windows, z.to(device))
        first = self.config.n_obs_steps - 1
        return chunks[:, first:first + self.config.n_action_steps]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], *, noise: Tensor | None = None) -> Tensor:
        """One action (B, A) for the newest observation; a new chunk every T_a calls."""
        self.eval()
        self._queues = populate_queues(self._queues, {k: v for k, v in batch.items()
                                                      if k in self.keys})
        if not self._queues[ACTION]:
            windows = {k: torch.stack(list(self._queues[k]), dim=1) for k in self.keys}
            self._queues[ACTION].extend(self.predict_action_chunk(windows, noise=noise)
                                        .transpose(0, 1))
        return self._queues[ACTION].popleft()

