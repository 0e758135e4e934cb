"""Diffusion Policy baseline: DDPM (or DDIM) over action chunks on the shared backbone.

Epsilon prediction with the squared-cosine noise schedule and clipped samples, as
Diffusion Policy trains it. The schedule is 40 lines of arithmetic, written here rather
than pulling in ``diffusers`` for it.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch

from imle_agents.common import distributed
from imle_agents.common.base import BaseAgent
from imle_agents.common.config import TimeConditionedConfig
from imle_agents.common.policy import ChunkSampler
from imle_agents.common.registry import register_agent
from imle_gym.errors import InvalidInput


@dataclass
class DiffusionConfig(TimeConditionedConfig):
    """:class:`TimeConditionedConfig` plus the denoising settings."""

    n_train_steps: int = 100  # DDPM timesteps
    n_inference_steps: int = 100  # denoising steps at inference (DDIM may use fewer)
    sampler: str = "ddpm"  # "ddpm" (stochastic) or "ddim" (deterministic, eta = 0)
    clip_sample: bool = True  # clip the predicted clean chunk to [-1, 1] at each step

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.sampler not in ("ddpm", "ddim"):
            raise InvalidInput(f"sampler must be 'ddpm' or 'ddim', got {self.sampler!r}")
        if self.sampler == "ddpm" and self.n_inference_steps != self.n_train_steps:
            raise InvalidInput("DDPM denoises every training step: set n_inference_steps = "
                               f"n_train_steps ({self.n_train_steps}) or use sampler='ddim'")
        if not 1 <= self.n_inference_steps <= self.n_train_steps:
            raise InvalidInput("n_inference_steps must be in 1..n_train_steps")


def squared_cosine_alphas_cumprod(n_steps: int, s: float = 0.008) -> torch.Tensor:
    """ᾱ_t of the squared-cosine schedule (Nichol & Dhariwal), betas capped at 0.999."""
    t = torch.arange(n_steps + 1, dtype=torch.float64) / n_steps
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    betas = (1 - f[1:] / f[:-1]).clamp(max=0.999)
    return torch.cumprod(1 - betas, dim=0).float()


class DDPMSampler(ChunkSampler):
    """Denoise from ``x_T = z`` through the inference timesteps (DDPM or DDIM).

    DDPM's per-step noise is the input ``noise`` (B, K, T_p, A) with K = steps - 1,
    drawn by the caller (one generator per env keeps batched rollouts reproducible per
    env); without it the global RNG draws it.
    """

    def __init__(self, config: DiffusionConfig) -> None:
        super().__init__()
        self.register_buffer("alphas_cumprod",
                             squared_cosine_alphas_cumprod(config.n_train_steps),
                             persistent=False)  # derived from the config
        n, k = config.n_train_steps, config.n_inference_steps
        self.timesteps = [int(round(i * n / k)) for i in reversed(range(k))]
        self.ddim, self.clip = config.sampler == "ddim", config.clip_sample
        self.noise_steps = 0 if self.ddim else len(self.timesteps) - 1
        self.config = config

    def deterministic(self, steps: int = 10) -> DDPMSampler:
        """DDIM (eta = 0) with ``steps`` steps on the same schedule: a chunk that is a
        function of ``x_T = z`` alone."""
        if self.ddim:
            return self
        config = copy.copy(self.config)
        config.sampler, config.n_inference_steps = "ddim", steps
        return DDPMSampler(config)

    def forward(self, generator, cond, z, noise=None):
        ac, steps = self.alphas_cumprod, self.timesteps
        x = z
        for i, t in enumerate(steps):
            t_batch = torch.zeros_like(x[:, 0, 0], dtype=torch.long) + t  # symbolic batch
            eps = generator(x, cond, t_batch)
            a_t = ac[t]
            x0 = (x - (1 - a_t).sqrt() * eps) / a_t.sqrt()
            if self.clip:
                x0 = x0.clamp(-1, 1)
            prev = steps[i + 1] if i + 1 < len(steps) else -1
            a_prev = ac[prev] if prev >= 0 else torch.ones((), device=x.device)
            if self.ddim:
                x = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps
                continue
            beta_t = 1 - a_t / a_prev
            mean = (a_prev.sqrt() * beta_t / (1 - a_t)) * x0 + \
                ((1 - beta_t).sqrt() * (1 - a_prev) / (1 - a_t)) * x
            if prev >= 0:
                var = beta_t * (1 - a_prev) / (1 - a_t)
                step_noise = torch.randn_like(x) if noise is None else noise[:, i]
                x = mean + var.clamp(min=1e-20).sqrt() * step_noise
            else:
                x = mean
        return x


@register_agent("diffusion")
class DiffusionAgent(BaseAgent):
    """Diffusion Policy (DDPM, 100 steps by default) with IMLEAgent's API and backbone."""

    config_class = DiffusionConfig
    loss_name = "DDPM noise-prediction MSE"
    time_conditioned = True

    @staticmethod
    def sampling_overrides(steps: int) -> dict:
        """``load`` overrides that denoise each chunk with DDIM in ``steps`` steps of the
        training schedule (1..n_train_steps), the usual way to sample a DDPM-trained
        policy faster without retraining."""
        return {"sampler": "ddim", "n_inference_steps": steps}

    def _build_sampler(self) -> DDPMSampler:
        return DDPMSampler(self.config)

    def _losses(self, policy, cond, actions, indices=None):
        t = distributed.randint(self.config.n_train_steps, (len(actions),), actions.device)
        noise = distributed.randn(actions.shape, actions.device)
        a = policy.sampler.alphas_cumprod[t].view(-1, 1, 1)
        noisy = a.sqrt() * actions + (1 - a).sqrt() * noise
        return (policy.generator(noisy, cond, t) - noise).square().flatten(1).mean(dim=1)
