"""The policy as one torch module: observation encoder, chunk generator, the method's
sampler, and the normalisers as buffers.

``ChunkPolicy.forward(obs_window, z, noise=None) -> chunk`` takes observation windows in
env units (vectors as floats, images as uint8 HWC) and returns action chunks in env
units, normalisation folded in. It is the one inference path: ``predict``, ``sample``,
export and RL fine-tuning all go through it. What differs per method is the sampler, a
small module that turns a condition and a latent into a normalised chunk: one generator
pass for IMLE, Euler steps for Flow Matching, the denoising chain for Diffusion (whose
per-step noise is an explicit input, so that each env's generator can supply it).
Stable-Baselines3 keeps its policy (an ``nn.Module``) apart from the algorithm in the
same way; the agent (:class:`~imle_agents.common.base.BaseAgent`) owns training.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from imle_agents.common.config import AgentConfig
from imle_agents.common.normalizer import MinMaxNormalizer
from imle_agents.nets import ConditionalUnet1D, MlpGenerator, ObsEncoder

BOX_KEY = "obs"  # the internal key of a Box observation


def is_image(space: spaces.Space) -> bool:
    return isinstance(space, spaces.Box) and space.dtype == np.uint8 and len(space.shape) == 3


class ChunkSampler(nn.Module):
    """Turns conditions (B, C) and latents (B, T_p, A) into normalised chunks.

    ``noise_steps`` is how many extra (T_p, A) Gaussian draws per chunk the sampler uses
    (``noise`` of shape (B, noise_steps, T_p, A)); 0 for deterministic samplers.
    """

    noise_steps = 0

    def forward(self, generator: nn.Module, cond: torch.Tensor, z: torch.Tensor,
                noise: torch.Tensor | None = None) -> torch.Tensor:
        raise NotImplementedError

    def deterministic(self, steps: int = 10) -> ChunkSampler:
        """A sampler whose chunk is a function of ``z`` alone (for steering the latent):
        this one where it draws no noise; a stochastic sampler returns its deterministic
        form (DDPM: DDIM with ``steps`` steps)."""
        if self.noise_steps:
            raise NotImplementedError(f"{type(self).__name__} draws noise and has no "
                                      "deterministic form")
        return self


class OneStepSampler(ChunkSampler):
    """``chunk = G(z, cond)``: IMLE's single forward pass."""

    def forward(self, generator, cond, z, noise=None):
        return generator(z, cond)


class ChunkPolicy(nn.Module):
    """Encoder, generator, sampler and normalisers of one agent; see the module docs.

    :param obs_spaces: observation spaces by internal key (``"obs"`` for a Box space).
    :param action_dim: size of one action.
    :param config: the agent's config (network sizes, horizons, crop).
    :param sampler: the method's :class:`ChunkSampler`.
    :param time_conditioned: whether the generator takes a time input (Diffusion, Flow).
    """

    def __init__(self, obs_spaces: dict[str, spaces.Space], action_dim: int,
                 config: AgentConfig, sampler: ChunkSampler,
                 time_conditioned: bool = False) -> None:
        super().__init__()
        cfg = config
        self.image_keys = tuple(sorted(k for k, s in obs_spaces.items() if is_image(s)))
        self.vector_keys = tuple(sorted(k for k in obs_spaces if k not in self.image_keys))
        vector_dims = {k: int(obs_spaces[k].shape[0]) for k in self.vector_keys}
        image_shapes = {k: tuple(obs_spaces[k].shape) for k in self.image_keys}
        self.encoder = ObsEncoder(vector_dims, image_shapes, cfg.obs_horizon, cfg.crop_fraction,
                                  cfg.image_width, cfg.image_bf16)
        time_dim = cfg.timestep_embed_dim if time_conditioned else None
        if cfg.backbone == "unet":
            self.generator = ConditionalUnet1D(action_dim, self.encoder.out_dim, cfg.down_dims,
                                               cfg.kernel_size, cfg.n_groups, time_dim)
        else:
            self.generator = MlpGenerator(action_dim, self.encoder.out_dim, cfg.pred_horizon,
                                          cfg.mlp_hidden, time_dim)
        self.sampler = sampler
        self.action_normalizer = MinMaxNormalizer.unfitted(action_dim)
        self.obs_normalizers = nn.ModuleDict({k: MinMaxNormalizer.unfitted(vector_dims[k])
                                              for k in self.vector_keys})
        self.chunk_shape = (cfg.pred_horizon, action_dim)

    @property
    def fitted(self) -> bool:
        """Whether the normalisers hold training statistics (after ``learn`` or ``load``)."""
        return self.action_normalizer.fitted and all(n.fitted for n in
                                                     self.obs_normalizers.values())

    def fit_to_spaces(self, obs_spaces: dict[str, spaces.Space], action_space: spaces.Box):
        """Normalisers spanning the spaces' bounds instead of data (benchmarks and tests,
        where the weights and the statistics do not matter); returns self."""
        self.action_normalizer.fit_(np.stack([action_space.low, action_space.high]))
        for key, norm in self.obs_normalizers.items():
            norm.fit_(np.stack([obs_spaces[key].low, obs_spaces[key].high]))
        return self

    def normalize_obs(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Windows (B, T_o, ...) in env units -> the encoder's inputs (vectors scaled to
        [-1, 1]; images stay uint8 HWC: the encoder crops and scales them)."""
        out = {k: self.obs_normalizers[k].normalize(obs[k].float()) for k in self.vector_keys}
        out.update({k: obs[k] for k in self.image_keys})
        return out

    def condition(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Windows (B, T_o, ...) in env units -> conditions (B, C)."""
        return self.encoder(self.normalize_obs(obs))

    def decode(self, cond: torch.Tensor, z: torch.Tensor,
               noise: torch.Tensor | None = None) -> torch.Tensor:
        """Conditions and latents -> normalised chunks (B, T_p, A)."""
        return self.sampler(self.generator, cond, z, noise)

    def forward(self, obs: dict[str, torch.Tensor], z: torch.Tensor,
                noise: torch.Tensor | None = None) -> torch.Tensor:
        """Observation windows (B or 1, T_o, ...) in env units and latents (B, T_p, A) ->
        chunks (B, T_p, A) in env units; one window is shared by all B latents."""
        cond = self.condition(obs)
        if cond.shape[0] != z.shape[0]:
            cond = cond.expand(z.shape[0], -1)
        return self.action_normalizer.unnormalize(self.decode(cond, z, noise))

    def candidates(self, obs: dict[str, torch.Tensor], z: torch.Tensor) -> torch.Tensor:
        """``k`` chunks per window in one batched pass: latents (B, k, T_p, A) -> chunks
        (B, k, T_p, A) in env units, each window encoded once (consistent selection)."""
        cond = self.condition(obs)  # (B, C) -> (B * k, C), window i's rows together
        cond = cond.unsqueeze(1).expand(-1, z.shape[1], -1).reshape(-1, cond.shape[-1])
        chunks = self.decode(cond, z.flatten(0, 1))
        return self.action_normalizer.unnormalize(chunks).view(z.shape)
