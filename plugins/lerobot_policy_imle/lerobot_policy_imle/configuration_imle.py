"""The ``imle`` policy type's settings, as LeRobot's config dataclass.

The fields are imle_agents' :class:`~imle_agents.imle.IMLEConfig` under LeRobot's names
where LeRobot has one (``n_obs_steps`` is our ``obs_horizon``, ``horizon`` our
``pred_horizon``, ``n_action_steps`` our ``action_horizon``); :meth:`agent_config` gives
ours, so the network is built by imle_agents exactly as ``IMLEAgent`` builds it.

Normalisation lives in the policy (imle_agents' min-max normalisers, kept as buffers in
``model.safetensors``), so the LeRobot processors are set to pass values through.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.configs.types import FeatureType
from lerobot.optim import AdamWConfig, CosineAnnealingWithWarmupSchedulerConfig


@PreTrainedConfig.register_subclass("imle")
@dataclass
class IMLEConfig(PreTrainedConfig):
    """IMLE Policy (conditional RS-IMLE, one generator pass per chunk); see docs/method.md.

    Inputs: ``observation.state``, ``observation.environment_state`` and any other
    ``observation.*`` vector, and images (``observation.image``,
    ``observation.images.<camera>``). Output: ``action``.
    """

    n_obs_steps: int = 2  # T_o: observations the policy conditions on
    horizon: int = 16  # T_p: length of a generated action chunk
    n_action_steps: int = 8  # T_a: actions executed before re-planning
    backbone: str = "unet"  # "unet" (Diffusion Policy's) or "mlp"
    down_dims: tuple[int, ...] = (256, 512, 1024)
    kernel_size: int = 5
    n_groups: int = 8
    mlp_hidden: tuple[int, ...] = (256, 256)
    crop_fraction: float = 0.9  # random crop (train) / centre crop (eval) of images
    image_width: int = 64  # ResNet-18-GN first-stage channels
    n_samples: int = 20  # m: candidates per datapoint while training
    epsilon: float = 0.03  # candidates nearer than this (normalised L2) are rejected
    # LeRobot input feature -> the observation key inside imle_agents' policy; None: by
    # LeRobot's conventions (modeling_imle.observation_keys). Set by the converter.
    obs_keys: dict[str, str] | None = None
    normalization_mapping: dict[str, NormalizationMode] = field(default_factory=lambda: {
        "VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.IDENTITY,
        "ENV": NormalizationMode.IDENTITY, "ACTION": NormalizationMode.IDENTITY})
    optimizer_lr: float = 1e-4
    optimizer_weight_decay: float = 1e-6
    optimizer_grad_clip_norm: float = 1.0
    scheduler_warmup_steps: int = 500

    def __post_init__(self) -> None:
        super().__post_init__()
        self.down_dims = tuple(int(d) for d in self.down_dims)
        self.mlp_hidden = tuple(int(d) for d in self.mlp_hidden)
        self.agent_config()  # imle_agents checks the horizons, the UNet's divisibility...

    def agent_config(self):
        """The same settings as imle_agents' :class:`~imle_agents.imle.IMLEConfig`."""
        from imle_agents.imle import IMLEConfig as AgentIMLEConfig

        return AgentIMLEConfig(
            obs_horizon=self.n_obs_steps, pred_horizon=self.horizon,
            action_horizon=self.n_action_steps, backbone=self.backbone,
            down_dims=self.down_dims, kernel_size=self.kernel_size, n_groups=self.n_groups,
            mlp_hidden=self.mlp_hidden, crop_fraction=self.crop_fraction,
            image_width=self.image_width, n_samples=self.n_samples, epsilon=self.epsilon,
            learning_rate=self.optimizer_lr, weight_decay=self.optimizer_weight_decay,
            warmup_steps=self.scheduler_warmup_steps, grad_clip=self.optimizer_grad_clip_norm)

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay,
                           grad_clip_norm=self.optimizer_grad_clip_norm)

    def get_scheduler_preset(self) -> CosineAnnealingWithWarmupSchedulerConfig:
        return CosineAnnealingWithWarmupSchedulerConfig(
            num_warmup_steps=self.scheduler_warmup_steps)

    def validate_features(self) -> None:
        if not self.action_feature:
            raise ValueError("the imle policy needs an 'action' output feature")
        if not any(ft.type in (FeatureType.STATE, FeatureType.ENV, FeatureType.VISUAL)
                   for ft in self.input_features.values()):
            raise ValueError("the imle policy needs an observation.* input feature")

    @property
    def observation_delta_indices(self) -> list[int]:
        return list(range(1 - self.n_obs_steps, 1))

    @property
    def action_delta_indices(self) -> list[int]:
        # The chunk starts at the window's first observation (Diffusion Policy's layout).
        return list(range(1 - self.n_obs_steps, 1 - self.n_obs_steps + self.horizon))

    @property
    def reward_delta_indices(self) -> None:
        return None
