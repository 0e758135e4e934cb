"""``FinetuneConfig``: every setting of one fine-tuning run, in one place (what
``finetune`` takes, what ``imle finetune``'s flags fill, what the methods read)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from imle_gym.errors import InvalidInput


@dataclass
class FinetuneConfig:
    method: str = "latent"  # imle_agents/finetune/methods/: latent, codebook, episode ...
    algo: str | None = None  # SB3 algorithm; None: the method's default
    env_steps: int = 200_000  # budget in primitive env steps
    n_envs: int = 1
    eval_freq: int = 20_000  # env steps between evaluations
    eval_episodes: int = 50
    seed: int = 0
    latent_bound: float = 1.5  # latent methods: |z| bound
    reward: str = "auto"  # auto, progress, events, delta, sum (chunk rewards)
    gamma: float | None = None  # None: the method's discount
    gradient_steps: int | None = None  # SAC/TD3/DQN updates per wrapper step (None: 2)
    warm_start_steps: int | None = None  # wrapper steps of base rollouts first (None: 2,000)
    scale: float = 0.1  # residual methods: bound in half-ranges of the action space
    n_latents: int = 32  # codebook methods: codebook size
    codebook_seed: int = 0
    n_step: int = 1  # n-step returns of the off-policy critic (wrapper steps)
    ddim_steps: int = 10  # Diffusion agents: deterministic DDIM steps per chunk
    eval_deterministic: bool = True  # score the RL policy's mean/greedy action

    @classmethod
    def from_kwargs(cls, kwargs: dict[str, Any]) -> FinetuneConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise InvalidInput(f"unknown fine-tuning setting(s) {unknown}; valid: "
                               f"{sorted(known)}")
        return cls(**kwargs)

    def resolved(self) -> FinetuneConfig:
        """A copy with the method's defaults filled in (algorithm, discount, gradient
        steps, warm start), checked against what the method takes."""
        from imle_agents.finetune import methods

        spec = methods.get(self.method)
        algo = self.algo or spec.algorithms[0]
        if algo not in spec.algorithms:
            raise InvalidInput(f"--method {self.method} needs one of --algo "
                               f"{'/'.join(spec.algorithms)}, got {algo!r} (a codebook "
                               "index is a discrete action; latents and residuals are boxes)")
        defaults = {"gradient_steps": 2, "warm_start_steps": 2_000, **spec.defaults}
        return dataclasses.replace(
            self, algo=algo, gamma=spec.gamma if self.gamma is None else self.gamma,
            gradient_steps=(defaults["gradient_steps"] if self.gradient_steps is None
                            else self.gradient_steps),
            warm_start_steps=(defaults["warm_start_steps"] if self.warm_start_steps is None
                              else self.warm_start_steps))
