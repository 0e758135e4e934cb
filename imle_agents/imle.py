"""IMLE Policy: a one-step generator of action chunks trained by conditional RS-IMLE.

The policy is ``chunk = G(z, features(observations))`` with ``z ~ N(0, I)`` shaped like
the chunk. Training pulls, for every demonstrated chunk, the nearest of ``m`` generated
candidates toward it, ignoring candidates already closer than ``epsilon`` (rejection
sampling), so every demonstrated mode keeps a generated sample nearby and none is
averaged away. Inference is a single forward pass (see docs/method.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from imle_agents.common import distributed
from imle_agents.common.base import BaseAgent
from imle_agents.common.config import AgentConfig
from imle_agents.common.context import EnvContext
from imle_agents.common.registry import register_agent
from imle_gym.errors import InvalidInput

Generator = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass
class IMLEConfig(AgentConfig):
    """:class:`AgentConfig` plus the RS-IMLE and temporal-consistency settings."""

    n_samples: int = 20  # m: candidates generated per datapoint while training
    epsilon: float = 0.03  # candidates nearer than this (normalised L2) are rejected
    candidate_autocast: bool = False  # generate training candidates in bfloat16 (CPU: ~1.4x)
    candidate_reuse: int = 1  # visits of a window one selected latent serves (1: Algorithm 1)
    consistency: bool = False  # Algorithm 2: pick the candidate that continues the plan
    n_candidates: int = 32  # candidates per re-plan with consistency
    consistency_steps: int | None = None  # overlapping steps compared (None: all T_p - T_a)
    reset_period: int = 10  # every this many re-plans, pick at random instead
    #: How a reset re-plan picks: "random" (the paper), or "nearest_gaussian" (the
    #: authors' code: the candidate nearest a fresh N(0, I) draw in normalised units).
    reset_choice: str = "random"

    def __post_init__(self) -> None:
        super().__post_init__()
        if min(self.n_samples, self.n_candidates, self.reset_period, self.candidate_reuse) < 1:
            raise InvalidInput("n_samples, n_candidates, reset_period and candidate_reuse "
                               "must be at least 1")
        if self.epsilon < 0:
            raise InvalidInput(f"epsilon must be >= 0, got {self.epsilon}")
        if self.reset_choice not in ("random", "nearest_gaussian"):
            raise InvalidInput(f"reset_choice must be 'random' or 'nearest_gaussian', got "
                               f"{self.reset_choice!r}")


class LatentCache:
    """The latent each training window was last matched to, kept for ``reuse`` visits.

    Generating the ``m`` candidates is most of an RS-IMLE step's cost. With ``reuse`` = R
    a window's selected latent also serves its next R - 1 visits (the original IMLE's
    schedule: nearest samples found once, then trained on for several passes), so on
    average 1/R of a batch draws candidates. A reused latent whose chunk has come within
    ``epsilon`` of its target is rejected, as a fresh candidate would be, and its window
    draws afresh on the next visit. Not saved in checkpoints: a resumed run draws anew.
    """

    def __init__(self, n_windows: int, chunk_shape: tuple[int, ...], reuse: int,
                 device: torch.device | str = "cpu") -> None:
        self.z = torch.zeros((n_windows, *chunk_shape), device=device)
        self.uses_left = torch.zeros(n_windows, dtype=torch.long, device=device)
        self.reuse = reuse

    def __len__(self) -> int:
        return len(self.uses_left)


def select_latents(generator: Generator, cond: torch.Tensor, targets: torch.Tensor,
                   n_samples: int, epsilon: float,
                   candidate_autocast: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Algorithm 1's matching step, without gradient: for each datapoint the latent of
    the nearest of ``n_samples`` candidates at distance >= ``epsilon``, and whether it
    has one (``keep``)."""
    batch, m = targets.shape[0], n_samples
    z = distributed.randn((batch, m, *targets.shape[1:]), targets.device)
    with torch.no_grad(), torch.autocast(targets.device.type, torch.bfloat16,
                                         enabled=candidate_autocast):
        candidates = generator(z.flatten(0, 1), cond.detach().repeat_interleave(m, dim=0))
    flat = candidates.float().reshape(batch, m, -1)
    distances = (flat - targets.reshape(batch, 1, -1)).norm(dim=-1)
    distances = distances.masked_fill(distances < epsilon, float("inf"))
    nearest = distances.argmin(dim=1)
    keep = torch.isfinite(distances.min(dim=1).values)
    return z[torch.arange(batch, device=z.device), nearest], keep


def rs_imle_loss(generator: Generator, cond: torch.Tensor, targets: torch.Tensor,
                 n_samples: int = 20, epsilon: float = 0.03,
                 candidate_autocast: bool = False, cache: LatentCache | None = None,
                 indices=None) -> torch.Tensor | None:
    """Conditional RS-IMLE loss (the paper's Algorithm 1): the mean of
    :func:`rs_imle_losses`, None when no datapoint has a candidate beyond epsilon."""
    losses = rs_imle_losses(generator, cond, targets, n_samples, epsilon, candidate_autocast,
                            cache, indices)
    return None if losses is None else losses.mean()


def rs_imle_losses(generator: Generator, cond: torch.Tensor, targets: torch.Tensor,
                   n_samples: int = 20, epsilon: float = 0.03,
                   candidate_autocast: bool = False, cache: LatentCache | None = None,
                   indices=None) -> torch.Tensor | None:
    """Per-datapoint RS-IMLE losses (the paper's Algorithm 1), computed efficiently.

    For each datapoint i: generate ``n_samples`` candidates from its own condition,
    measure ``d_ij = ||A_i - G(z_j, o_i)||_2`` on the flattened chunks, reject
    ``d_ij < epsilon``, and take the nearest remaining candidate. The loss is the mean of
    those nearest distances over datapoints that have one (this returns them, one per
    kept datapoint); None when none has.

    Only the selected candidate carries gradient, so candidates are generated without
    gradient and the generator is re-run on the selected latents alone: the same loss
    and gradient as backpropagating through all candidates (see
    :func:`rs_imle_loss_reference`) for a fraction of the time and memory. With a
    :class:`LatentCache` and the batch's window ``indices``, windows whose cached latent
    has visits left reuse it instead of drawing candidates.
    """
    if cache is None:
        chosen, keep = select_latents(generator, cond, targets, n_samples, epsilon,
                                      candidate_autocast)
        if not keep.any():
            return None
        prediction = generator(chosen[keep], cond[keep])
        return (prediction - targets[keep]).flatten(1).norm(dim=-1)
    rows = torch.as_tensor(indices, device=cache.uses_left.device)
    fresh = cache.uses_left[rows] == 0
    chosen = cache.z[rows].clone()
    keep = torch.ones(len(rows), dtype=torch.bool, device=targets.device)
    if fresh.any():
        chosen[fresh], keep[fresh] = select_latents(generator, cond[fresh], targets[fresh],
                                                    n_samples, epsilon, candidate_autocast)
    cache.z[rows[fresh]] = chosen[fresh]
    cache.uses_left[rows] = torch.where(fresh, (cache.reuse - 1) * keep, cache.uses_left[rows] - 1)
    if not keep.any():
        return None
    prediction = generator(chosen[keep], cond[keep])
    distances = (prediction - targets[keep]).flatten(1).norm(dim=-1)
    rejected = ~fresh[keep] & (distances.detach() < epsilon)  # a reused latent came too close
    cache.uses_left[rows[keep][rejected]] = 0
    if rejected.all():
        return None
    return distances[~rejected]


def rs_imle_loss_reference(generator: Generator, cond: torch.Tensor, targets: torch.Tensor,
                           z: torch.Tensor, epsilon: float = 0.03) -> torch.Tensor | None:
    """The authors' formulation: backpropagate through all candidates for latents ``z``
    (B, m, T, A). Kept to test :func:`rs_imle_loss` against, and for the benchmark."""
    batch, m = z.shape[:2]
    candidates = generator(z.flatten(0, 1), cond.repeat_interleave(m, dim=0))
    distances = (candidates.reshape(batch, m, -1) - targets.reshape(batch, 1, -1)).norm(dim=-1)
    rejected = distances.detach() < epsilon
    masked = distances.masked_fill(rejected, float("inf"))
    nearest = masked.min(dim=1).values
    keep = torch.isfinite(nearest)
    return nearest[keep].mean() if keep.any() else None


@register_agent("imle")
class IMLEAgent(BaseAgent):
    """Behaviour cloning with IMLE Policy, a Stable-Baselines3-style agent.

    >>> agent = IMLEAgent("MlpPolicy", env, seed=0, down_dims=(64, 128, 256))
    >>> agent.learn("datasets/pusht/pusht_expert_200.hdf5", n_steps=20_000, progress_bar=True)
    >>> action, state = agent.predict(obs)            # SB3's batching rules
    >>> chunks = agent.sample(obs, n=32)              # (32, T_p, action_dim) proposals
    >>> agent.save("pusht.zip"); agent = IMLEAgent.load("pusht.zip", env=env)

    ``predict`` keeps, per env index, the last ``obs_horizon`` observations, the queue of
    planned actions and a random generator; this context is returned as ``state``. Pass
    it back to continue those rollouts, or leave it None to use the agent's own (call
    :meth:`reset` between episodes, or pass ``episode_start``). ``deterministic=True``
    seeds each env's latents by its index: the same observations give the same actions,
    still a sampled mode, never an average. With ``consistency=True`` each re-plan draws
    ``n_candidates`` chunks in one pass and keeps the one that best continues the
    previous plan (Algorithm 2), choosing at random every ``reset_period`` re-plans.
    """

    config_class = IMLEConfig
    loss_name = "RS-IMLE loss (normalised L2)"
    _latent_cache: LatentCache | None = None  # set per learn() when candidate_reuse > 1

    def _start_training(self, n_windows: int) -> None:
        reuse = self.config.candidate_reuse
        self._latent_cache = (LatentCache(n_windows, self.chunk_shape, reuse, self.device)
                              if reuse > 1 else None)

    def _losses(self, policy, cond, actions, indices=None):
        cfg = self.config
        cache = self._latent_cache if indices is not None else None
        return rs_imle_losses(policy.generator, cond, actions, cfg.n_samples, cfg.epsilon,
                            cfg.candidate_autocast and policy.training, cache, indices)

    def _plan(self, obs: dict[str, torch.Tensor], envs: list[EnvContext]) -> torch.Tensor:
        cfg = self.config
        if not cfg.consistency:
            return super()._plan(obs, envs)
        k, shape = cfg.n_candidates, self.chunk_shape
        z = torch.cat([torch.randn((k, *shape), generator=e.generator) for e in envs])
        policy = self.ema.averaged
        candidates = policy.candidates(obs, z.view(len(envs), k, *shape).to(self.device))
        norm = policy.action_normalizer.normalize  # compare in normalised units
        reset = [e.previous_chunk is None or e.n_replans % cfg.reset_period == 0 for e in envs]
        previous = [None if r else norm(e.previous_chunk) for r, e in zip(reset, envs)]
        picks = consistent_choice(norm(candidates), previous, cfg.action_horizon,
                                  self.consistency_overlap)
        if cfg.reset_choice == "nearest_gaussian":
            for j, env in enumerate(envs):
                if reset[j]:
                    draw = torch.randn(shape, generator=env.generator).to(self.device)
                    gaps = (norm(candidates[j]) - draw).flatten(1).norm(dim=1)
                    picks[j] = int(gaps.argmin())
        return candidates[torch.arange(len(envs)), picks]

    @property
    def consistency_overlap(self) -> int:
        """How many steps of the previous chunk a candidate is compared on."""
        cfg = self.config
        overlap = cfg.pred_horizon - cfg.action_horizon
        return overlap if cfg.consistency_steps is None else min(overlap, cfg.consistency_steps)


def consistent_choice(candidates: torch.Tensor, previous: list[torch.Tensor | None],
                      action_horizon: int, overlap: int) -> torch.Tensor:
    """Algorithm 2's pick per env: the candidate (of (B, k, T_p, A), normalised) nearest to
    the previous chunk over the times both cover; the first (a random choice, since the
    candidates are i.i.d.) where ``previous`` is None (no plan yet, or a reset re-plan)."""
    picks = []
    for j, prev in enumerate(previous):
        if prev is None or overlap <= 0:
            picks.append(0)
            continue
        # The previous chunk's steps T_a.. and a candidate's steps 0.. are the same times.
        tail = prev[action_horizon:action_horizon + overlap]
        gaps = (candidates[j, :, :overlap] - tail).flatten(1).norm(dim=1)
        picks.append(int(gaps.argmin()))
    return torch.tensor(picks)
