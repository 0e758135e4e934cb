"""Flow Matching baseline: a linear probability path, velocity target, Euler steps."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from imle_agents.common import distributed
from imle_agents.common.base import BaseAgent
from imle_agents.common.config import TimeConditionedConfig
from imle_agents.common.policy import ChunkSampler
from imle_agents.common.registry import register_agent
from imle_gym.errors import InvalidInput

TIME_SCALE = 100.0  # t in [0, 1] is embedded as t * 100, like a diffusion step index


@dataclass
class FlowMatchingConfig(TimeConditionedConfig):
    """:class:`TimeConditionedConfig` plus the integration settings."""

    n_inference_steps: int = 1  # Euler steps from noise to a chunk (the paper's baseline: 1)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_inference_steps < 1:
            raise InvalidInput("n_inference_steps must be at least 1")


class EulerFlowSampler(ChunkSampler):
    """Integrate the learned velocity from noise ``z`` at t = 0 to a chunk at t = 1."""

    def __init__(self, n_steps: int) -> None:
        super().__init__()
        self.n_steps = n_steps

    def forward(self, generator, cond, z, noise=None):
        k, x = self.n_steps, z
        for i in range(k):
            t = torch.zeros_like(x[:, 0, 0]) + i / k  # (B,), batch size kept symbolic
            x = x + generator(x, cond, t * TIME_SCALE) / k
        return x


@register_agent("flow")
class FlowMatchingAgent(BaseAgent):
    """Flow Matching (x_t = t x1 + (1 - t) x0, target x1 - x0) with IMLEAgent's API."""

    config_class = FlowMatchingConfig
    loss_name = "flow-matching velocity MSE"
    time_conditioned = True

    @staticmethod
    def sampling_overrides(steps: int) -> dict:
        """``load`` overrides that integrate each chunk in ``steps`` Euler steps (any
        number: the velocity field is trained for every t, so no retraining is needed)."""
        return {"n_inference_steps": steps}

    def _build_sampler(self) -> EulerFlowSampler:
        return EulerFlowSampler(self.config.n_inference_steps)

    def _losses(self, policy, cond, actions, indices=None):
        noise = distributed.randn(actions.shape, actions.device)
        t = distributed.rand((len(actions),), actions.device)
        x_t = t.view(-1, 1, 1) * actions + (1 - t.view(-1, 1, 1)) * noise
        velocity = policy.generator(x_t, cond, t * TIME_SCALE)
        return (velocity - (actions - noise)).square().flatten(1).mean(dim=1)
