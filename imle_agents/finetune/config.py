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
    net_arch: tuple[int, ...] | None = None  # SAC/TD3 actor and critics (None: 256x256)
    layer_norm: bool = False  # LayerNorm in their hidden layers (DSRL)
    target_entropy: float | None = None  # SAC's (None: SB3's -dim(action))
    learning_rate: float | None = None  # None: the algorithm's SB3 default (3e-4 mostly)

    @classmethod
    def preset(cls, name: str, **overrides) -> FinetuneConfig:
        """The settings of a named preset (:data:`PRESETS`), ``overrides`` on top."""
        if name not in PRESETS:
            raise InvalidInput(f"unknown fine-tuning preset {name!r}; choose one of "
                               f"{sorted(PRESETS)}")
        settings = {**PRESETS[name], **overrides}
        if settings["method"] != PRESETS[name]["method"]:
            raise InvalidInput(f"preset {name} steers the latent (--method "
                               f"{PRESETS[name]['method']}); drop --preset to use --method "
                               f"{settings['method']}")
        return cls.from_kwargs(settings)

    @classmethod
    def from_kwargs(cls, kwargs: dict[str, Any]) -> FinetuneConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise InvalidInput(f"unknown fine-tuning setting(s) {unknown}; valid: "
                               f"{sorted(known)}")
        return cls(**kwargs)

    def __post_init__(self) -> None:
        if self.net_arch is not None:
            self.net_arch = tuple(int(n) for n in self.net_arch)
            if not self.net_arch or min(self.net_arch) < 1:
                raise InvalidInput(f"net_arch must be layer widths of at least 1, got "
                                   f"{self.net_arch}")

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


#: Named settings (``imle finetune --preset NAME``; flags given beside it win). "dsrl":
#: DSRL's SAC in the latent (Wagenmaker et al., 2025, as the issue's anchors list it):
#: latents bounded at 1.5, 3x2048 MLPs with LayerNorm, 20 updates per chunk, target
#: entropy 0, 4 envs, discount 0.99, base-policy rollouts first. "dsrl-na": the same
#: with the latent critic distilled from a critic on executed chunks (DSRL-NA,
#: :mod:`imle_agents.finetune.dsrl`). What they cost and buy on a 2-core CPU is in
#: docs/finetune.md.
PRESETS: dict[str, dict[str, Any]] = {
    "dsrl": {"method": "latent", "algo": "sac", "latent_bound": 1.5,
             "net_arch": (2048, 2048, 2048), "layer_norm": True, "gradient_steps": 20,
             "target_entropy": 0.0, "n_envs": 4, "gamma": 0.99},
}
PRESETS["dsrl-na"] = {**PRESETS["dsrl"], "algo": "sac-na"}
