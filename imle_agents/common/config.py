"""The configuration shared by every agent, validated on construction."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields
from typing import Any

from imle_gym.errors import InvalidConfig, InvalidInput


@dataclass
class AgentConfig:
    """Everything that shapes an agent; saved in its checkpoint and restored on load."""

    obs_horizon: int = 2  # T_o: observations the policy conditions on
    pred_horizon: int = 16  # T_p: length of a generated action chunk
    action_horizon: int = 8  # T_a: actions executed before re-planning
    backbone: str = "unet"  # "unet" (Diffusion Policy's) or "mlp" for tiny problems
    down_dims: tuple[int, ...] = (256, 512, 1024)  # UNet channels per level
    kernel_size: int = 5  # UNet temporal kernel
    n_groups: int = 8  # GroupNorm groups in the UNet
    mlp_hidden: tuple[int, ...] = (256, 256)  # hidden widths of the "mlp" backbone
    crop_fraction: float = 0.9  # random crop (train) / centre crop (eval) of images
    image_width: int = 64  # ResNet-18-GN first-stage channels (64: the paper's encoder)
    image_bf16: bool = False  # image encoders in bfloat16 autocast while training
    batch_size: int = 64
    learning_rate: float = 1e-4  # AdamW
    weight_decay: float = 1e-6
    warmup_steps: int = 500  # linear warm-up, then cosine decay to 0
    grad_clip: float = 1.0  # max gradient norm
    ema_decay: float = 0.995  # EMA of weights used for inference
    valid_fraction: float = 0.1  # demos held out for the validation loss (if no masks)
    obs_key: str | None = None  # demo key of a Box observation (default: found by shape)
    extra: dict[str, Any] = field(default_factory=dict)  # free-form notes kept in checkpoints

    def __post_init__(self) -> None:
        self.down_dims = tuple(int(d) for d in self.down_dims)
        self.mlp_hidden = tuple(int(d) for d in self.mlp_hidden)
        for name in ("obs_horizon", "pred_horizon", "action_horizon", "batch_size"):
            if getattr(self, name) < 1:
                raise InvalidInput(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.backbone not in ("unet", "mlp"):
            raise InvalidInput(f"backbone must be 'unet' or 'mlp', got {self.backbone!r}")
        last = self.obs_horizon - 1 + self.action_horizon
        if last > self.pred_horizon:
            raise InvalidInput(
                f"obs_horizon - 1 + action_horizon = {last} exceeds pred_horizon = "
                f"{self.pred_horizon}: executed actions must lie inside the chunk"
            )
        if self.backbone == "unet":
            multiple = 2 ** (len(self.down_dims) - 1)
            if self.pred_horizon % multiple:
                raise InvalidInput(
                    f"the UNet with down_dims={self.down_dims} needs pred_horizon divisible "
                    f"by {multiple}, got {self.pred_horizon}; change either, or use "
                    "backbone='mlp'"
                )
        if self.image_width < 8:
            raise InvalidInput(f"image_width must be at least 8, got {self.image_width}")
        if not 0.0 < self.crop_fraction <= 1.0:
            raise InvalidInput(f"crop_fraction must be in (0, 1], got {self.crop_fraction}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise InvalidInput(f"ema_decay must be in [0, 1), got {self.ema_decay}")

    @classmethod
    def from_kwargs(cls, kwargs: dict[str, Any]):
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise InvalidConfig(f"unknown config key(s) {unknown} for {cls.__name__}; "
                                f"valid keys: {sorted(known)}")
        defaults = {f.name: f.default for f in fields(cls)}
        for key, value in kwargs.items():
            _check_kind(key, defaults[key], value)
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class TimeConditionedConfig(AgentConfig):
    """:class:`AgentConfig` for the methods whose generator also sees a time (Flow
    Matching's integration time, Diffusion's denoising step): its embedding width."""

    timestep_embed_dim: int = 128


def _check_kind(key: str, default: Any, value: Any) -> None:
    """Refuse a value of another kind than the key's default (a list key given a string,
    a number given text), naming the form it takes: ``down_dims=[64,128,256]``."""
    if isinstance(default, tuple | list):
        ok, form = isinstance(value, tuple | list), f"a list, like {key}={list(default)}"
    elif isinstance(default, bool):
        ok, form = isinstance(value, bool), f"true or false, like {key}={str(default).lower()}"
    elif isinstance(default, int | float):
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        form = f"a number, like {key}={default}"
    else:
        return
    if not ok:
        raise InvalidConfig(f"config key {key} takes {form}; got {value!r}")
