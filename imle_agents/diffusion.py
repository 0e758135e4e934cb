"""Diffusion Policy baseline: DDPM (or DDIM) over action chunks on the shared backbone.

Epsilon prediction with the squared-cosine noise schedule and clipped samples, as
Diffusion Policy trains it. The schedule is 40 lines of arithmetic, written here rather
than pulling in ``diffusers`` for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from imle_agents.common.base import BaseAgent
from imle_agents.common.config import AgentConfig
from imle_agents.common.context import EnvContext
from imle_gym.errors import InvalidInput


@dataclass
class DiffusionConfig(AgentConfig):
    """:class:`AgentConfig` plus the denoising settings."""

    n_train_steps: int = 100  # DDPM timesteps
    n_inference_steps: int = 100  # denoising steps at inference (DDIM may use fewer)
    sampler: str = "ddpm"  # "ddpm" (stochastic) or "ddim" (deterministic, eta = 0)
    clip_sample: bool = True  # clip the predicted clean chunk to [-1, 1] at each step
    timestep_embed_dim: int = 128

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


class DiffusionAgent(BaseAgent):
    """Diffusion Policy (DDPM, 100 steps by default) with IMLEAgent's API and backbone."""

    config_class = DiffusionConfig
    loss_name = "DDPM noise-prediction MSE"

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.alphas_cumprod = squared_cosine_alphas_cumprod(self.config.n_train_steps).to(
            self.device)

    def _loss(self, cond, actions, model=None):
        model = model if model is not None else self.model
        t = torch.randint(0, self.config.n_train_steps, (len(actions),), device=actions.device)
        noise = torch.randn_like(actions)
        a = self.alphas_cumprod[t].view(-1, 1, 1)
        noisy = a.sqrt() * actions + (1 - a).sqrt() * noise
        return F.mse_loss(model["generator"](noisy, cond, t), noise)

    def _timesteps(self) -> list[int]:
        n, k = self.config.n_train_steps, self.config.n_inference_steps
        return [int(round(i * n / k)) for i in reversed(range(k))]

    def _generate(self, model, cond, z, generators: list[torch.Generator] | None = None):
        """Denoise from x_T = z. DDPM's per-step noise for row i comes from
        ``generators[i]`` (one per env keeps batched rollouts reproducible per env)."""
        cfg, ac = self.config, self.alphas_cumprod
        x = z
        steps = self._timesteps()
        for i, t in enumerate(steps):
            t_batch = torch.full((len(x),), t, device=x.device, dtype=torch.long)
            eps = model["generator"](x, cond, t_batch)
            a_t = ac[t]
            x0 = (x - (1 - a_t).sqrt() * eps) / a_t.sqrt()
            if cfg.clip_sample:
                x0 = x0.clamp(-1, 1)
            prev = steps[i + 1] if i + 1 < len(steps) else -1
            a_prev = ac[prev] if prev >= 0 else torch.ones((), device=x.device)
            if cfg.sampler == "ddim":
                x = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps
                continue
            beta_t = 1 - a_t / a_prev
            mean = (a_prev.sqrt() * beta_t / (1 - a_t)) * x0 + \
                ((1 - beta_t).sqrt() * (1 - a_prev) / (1 - a_t)) * x
            if prev >= 0:
                var = beta_t * (1 - a_prev) / (1 - a_t)
                noise = (torch.randn(x.shape) if generators is None else
                         torch.cat([torch.randn((1, *x.shape[1:]), generator=g)
                                    for g in generators])).to(x.device)
                x = mean + var.clamp(min=1e-20).sqrt() * noise
            else:
                x = mean
        return x

    def _noise_kwargs(self, generator, n):
        return {} if generator is None else {"generators": [generator] * n}

    def _plan(self, cond: torch.Tensor, envs: list[EnvContext]) -> torch.Tensor:
        generators = [env.generator for env in envs]
        z = torch.cat([torch.randn((1, *self.chunk_shape), generator=g) for g in generators])
        return self._generate(self.ema.averaged, cond, z.to(self.device), generators)
