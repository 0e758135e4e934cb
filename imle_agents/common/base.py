"""The agent every objective shares, behind a Stable-Baselines3-style API.

As SB3 keeps ``BaseAlgorithm`` apart from ``BasePolicy``, the agent here is the facade
(``learn``, ``predict``, ``sample``, ``save``, ``load``, ``export``, callbacks) and the
policy is one torch module, :class:`~imle_agents.common.policy.ChunkPolicy`, which holds
the networks, the method's sampler and the normalisers. A subclass says only what makes
its objective different, always explicitly:

- ``_losses(policy, cond, actions, indices)``: the training loss of each datapoint for
  normalised chunks, a vector (None when no datapoint counts); the trainer averages it
  over the batch, or over the global batch when training runs on several processes
  (``indices``: the batch's training windows, None for validation batches);
- ``_start_training(n_windows)`` (optional): called as ``learn`` builds its windows;
- ``_build_sampler()``: the module that turns a condition and a latent into a chunk
  (the policy's ``decode``; ``_generate`` calls it);
- ``time_conditioned``: whether its generator takes a time input.

The training loop is :mod:`~imle_agents.common.trainer`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from imle_agents.common import observations as inputs
from imle_agents.common.checkpoint import load_checkpoint, save_checkpoint, upgrade_tensors
from imle_agents.common.config import AgentConfig
from imle_agents.common.context import EnvContext, PolicyContext, executed_part, next_actions
from imle_agents.common.ema import EMA
from imle_agents.common.policy import ChunkPolicy, ChunkSampler, OneStepSampler
from imle_agents.common.presets import warn_if_emulated_bf16
from imle_agents.common.trainer import Trainer, TrainingSpec
from imle_agents.version import __version__
from imle_gym import demos as demo_store
from imle_gym import spaces_json
from imle_gym.errors import InvalidConfig, InvalidInput


def resolve_device(device: str | torch.device) -> torch.device:
    """"auto": CUDA when present, else the CPU; under torchrun a CUDA device is the
    rank's own GPU (``LOCAL_RANK``)."""
    from imle_agents.common.distributed import device_for_rank

    if str(device) == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    return device_for_rank(torch.device(device))


class BaseAgent:
    """Common base of :class:`IMLEAgent` and the baselines; not used directly."""

    config_class: type[AgentConfig] = AgentConfig
    #: What the training loss is, for plots and logs.
    loss_name = "training loss"
    #: Whether the generator takes a time input (the diffusion and flow baselines).
    time_conditioned = False
    policy_aliases = inputs.POLICY_ALIASES

    def __init__(
        self,
        policy: str = "MlpPolicy",
        env: gym.Env | None = None,
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
        seed: int | None = None,
        device: str | torch.device = "auto",
        verbose: int = 0,
        tensorboard_log: str | None = None,
        **config: Any,
    ) -> None:
        """
        :param policy: ``"MlpPolicy"`` (vector obs), ``"CnnPolicy"`` (one image) or
            ``"MultiInputPolicy"`` (Dict of images and vectors).
        :param env: an env, or its id, to take the spaces (and env id, for evaluation) from.
        :param observation_space: the observation space, when no env is given.
        :param action_space: the action space (a 1-D Box), when no env is given.
        :param seed: seeds weights, training batches and latent draws.
        :param device: ``"auto"`` (CUDA if present), ``"cpu"``, ``"cuda"``...
        :param verbose: 1 prints a line every ``log_interval`` steps.
        :param tensorboard_log: folder for TensorBoard scalars (needs ``tensorboard``).
        :param config: keys of the agent's config dataclass (see ``config_class``).
        """
        self.env_id, self.env_kwargs = None, {}
        if isinstance(env, str):  # an env id, as Stable-Baselines3 takes one
            import imle_gym  # registers the imle/ ids

            env = imle_gym.make(env)
            env.close()  # only its spaces and spec are read
        if env is not None:
            observation_space = observation_space or env.observation_space
            action_space = action_space or env.action_space
            spec = getattr(env, "spec", None) or getattr(env.unwrapped, "spec", None)
            if spec is not None:
                self.env_id, self.env_kwargs = spec.id, dict(spec.kwargs or {})
        if observation_space is None or action_space is None:
            raise InvalidInput("give an env, or both observation_space and action_space")
        if not (isinstance(action_space, spaces.Box) and len(action_space.shape) == 1):
            raise InvalidInput(f"actions must be a 1-D Box space, got {action_space}")
        inputs.check_policy(policy, observation_space)
        self.policy_alias = policy
        self.observation_space, self.action_space = observation_space, action_space
        self.config = self.config_class.from_kwargs(config)
        self.device = resolve_device(device)
        self.verbose, self.tensorboard_log = verbose, tensorboard_log
        self.set_random_seed(0 if seed is None else int(seed))
        self.obs_spaces = inputs.internal_spaces(observation_space)
        self.demo_keys: dict[str, str] = {}  # internal obs key -> key in demo files
        #: The policy module being trained; inference uses its EMA, ``ema.averaged``.
        self.policy = ChunkPolicy(self.obs_spaces, int(action_space.shape[0]), self.config,
                                  self._build_sampler(), self.time_conditioned).to(self.device)
        self.ema = EMA(self.policy, self.config.ema_decay)
        self.trainer = Trainer(TrainingSpec(
            policy=self.policy, ema=self.ema, config=self.config, losses=self._losses,
            start_training=self._start_training, device=self.device, seed=self.seed,
            name=type(self).__name__, verbose=verbose, tensorboard_log=tensorboard_log))
        self._context: PolicyContext | None = None

    # -- what subclasses define --------------------------------------------------------
    def _losses(self, policy: ChunkPolicy, cond: torch.Tensor, actions: torch.Tensor,
                indices: np.ndarray | None = None) -> torch.Tensor | None:
        """Training loss of each counted datapoint (a vector) of ``policy`` for
        conditions (B, C) and normalised chunks (B, T_p, A) of the training windows
        ``indices`` (None: validation); None when no datapoint counts (the step is
        skipped). The trainer takes the mean (over every rank's datapoints under
        torchrun). Random draws go through :mod:`~imle_agents.common.distributed`'s
        ``randn`` / ``rand`` / ``randint`` so that a deterministic multi-process test
        can split one batch's draws by rows."""
        raise NotImplementedError

    def _start_training(self, n_windows: int) -> None:
        """Called by ``learn`` once its ``n_windows`` training windows are built (state
        kept per window, such as IMLE's reused latents, is sized here)."""

    def _build_sampler(self) -> ChunkSampler:
        """The module that turns conditions and latents into normalised chunks."""
        return OneStepSampler()

    def _generate(self, policy: ChunkPolicy, cond: torch.Tensor, z: torch.Tensor,
                  noise: torch.Tensor | None = None) -> torch.Tensor:
        """Normalised chunks (B, T_p, A) from conditions, latents and the sampler's noise."""
        return policy.decode(cond, z, noise)

    def _plan(self, obs: dict[str, torch.Tensor], envs: list[EnvContext]) -> torch.Tensor:
        """One chunk per env (env units) to execute next: a latent (and the sampler's
        noise) drawn from each env's own generator, one pass of the EMA policy."""
        z = torch.stack([torch.randn(self.chunk_shape, generator=e.generator) for e in envs])
        noise = self._noise([e.generator for e in envs])
        return self.ema.averaged(obs, z.to(self.device), noise)

    def _noise(self, generators: list[torch.Generator] | torch.Generator | None,
               n: int = 1) -> torch.Tensor | None:
        """The sampler's per-chunk noise (B, K, T_p, A): from one generator per row, or
        from one shared generator (``n`` rows, drawn step by step), or None if it has none."""
        k = self.policy.sampler.noise_steps
        if k == 0:
            return None
        if isinstance(generators, list):
            noise = torch.stack([torch.randn((k, *self.chunk_shape), generator=g)
                                 for g in generators])
        else:
            noise = torch.randn((k, n, *self.chunk_shape), generator=generators).transpose(0, 1)
        return noise.to(self.device)

    # -- properties --------------------------------------------------------------------
    @property
    def chunk_shape(self) -> tuple[int, int]:
        return self.policy.chunk_shape

    @property
    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.policy.parameters())

    @property
    def logs(self) -> list[dict[str, float]]:
        """One record per ``log_interval`` steps: step, loss, lr, seconds (valid_loss)."""
        return self.trainer.logs

    @property
    def eval_callback(self):
        """The ``EvalCallback`` of the last ``learn(eval_env=..., eval_freq=...)``."""
        return self.trainer.eval_callback

    @property
    def num_steps(self) -> int:
        return self.trainer.num_steps

    @property
    def total_steps(self) -> int:
        return self.trainer.total_steps

    @property
    def optimizer(self) -> torch.optim.Optimizer:
        return self.trainer.optimizer

    @property
    def scheduler(self):
        return self.trainer.scheduler

    # -- training ----------------------------------------------------------------------
    def learn(self, demos, n_steps: int | None = None, n_epochs: int | None = None,
              callback=None, progress_bar: bool = False, eval_env: str | None = None,
              eval_freq: int = 0, n_eval_episodes: int = 10, log_interval: int = 100,
              max_minutes: float | None = None):
        """Train on demos (a file path or a DemoDataset); returns self.

        Budgets count gradient steps: ``n_steps``, or ``n_epochs`` passes over the
        training windows, or ``max_minutes`` of wall clock. A time budget is spent whole:
        the step count is re-estimated from the speed measured after warm-up as training
        goes, so the LR schedule ends at the real last step (:mod:`~imle_agents.common.budget`).
        With several given, the first to end wins. Training continues from ``num_steps``
        (after :meth:`load`, from the checkpoint's optimiser, schedule and EMA).
        ``eval_env`` (an env id) with ``eval_freq`` scores the agent every ``eval_freq``
        steps; ``agent.eval_callback`` then holds the scores (``history``) and the best
        EMA weights (``best_state``, ``restore_best()``).
        """
        warn_if_emulated_bf16(self.config, self.device, bool(self.policy.image_keys))
        demos = self._matched(demos)
        run = self.trainer.setup_learn(demos, self.demo_keys, owner=self, n_steps=n_steps,
                                       n_epochs=n_epochs, callback=callback,
                                       eval_env=eval_env, eval_env_kwargs=self.env_kwargs,
                                       eval_freq=eval_freq, n_eval_episodes=n_eval_episodes,
                                       max_minutes=max_minutes)
        self.trainer.loop(run, progress_bar, log_interval)
        self._context = None
        return self

    def _matched(self, demos) -> demo_store.DemoDataset:
        """The demos (a path or a DemoDataset) matched to this agent's spaces: which demo
        key feeds each observation (kept in ``demo_keys``), and the env they name as the
        agent's, where it has none yet."""
        if isinstance(demos, str | os.PathLike):
            demos = demo_store.load(demos)
        elif not isinstance(demos, demo_store.DemoDataset):
            raise InvalidConfig("demos must be a file path or a DemoDataset, got "
                                f"{type(demos).__name__}")
        inputs.refuse_other_robomimic_task(self.env_id, demos.env_id)
        self.demo_keys = inputs.match_demo_keys(self.obs_spaces, self.action_space, demos,
                                                self.config.obs_key, self.demo_keys)
        if not self.policy.fitted and self.env_id is None and demos.env_id:
            self.env_id, self.env_kwargs = demos.env_id, demos.env_kwargs
        return demos

    def validation_loss(self, windows, n_batches: int = 4) -> float:
        """The objective's loss on held-out windows with the EMA weights (fixed draws)."""
        return self.trainer.validation_loss(windows, n_batches)

    # -- inference ---------------------------------------------------------------------
    def _require_trained(self) -> None:
        if not self.policy.fitted:
            raise RuntimeError(f"this {type(self).__name__} is untrained: call learn() or load()")

    def _tensors(self, obs: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        """Numpy windows (B, T_o, ...) keyed internally -> tensors on the agent's device."""
        return {k: torch.as_tensor(v, device=self.device) for k, v in obs.items()}

    def set_random_seed(self, seed: int) -> None:
        """Reseed torch, the latent draws and the batch order (as SB3's method does)."""
        self.seed = int(seed)
        torch.manual_seed(self.seed)
        self._rng = torch.Generator().manual_seed(self.seed)
        if hasattr(self, "trainer"):  # the trainer's batch order (seeded as it is built)
            self.trainer.reseed(self.seed)
        self._context = None

    def reset(self) -> None:
        """Forget the agent's own rollout context (histories and planned actions)."""
        self._context = None

    def new_context(self, n_envs: int = 1, deterministic: bool = False) -> PolicyContext:
        """A fresh rollout context for ``n_envs`` envs, to pass to :meth:`predict` as
        ``state`` (code that drives the agent beside its own context, e.g. fine-tuning)."""
        return PolicyContext(n_envs, self.config.obs_horizon, self.seed, deterministic,
                             self._rng)

    @torch.no_grad()
    def predict(self, observation, state: PolicyContext | None = None,
                episode_start: np.ndarray | None = None, deterministic: bool = False):
        """``(action, state)`` by SB3's rules; see the class docs for the context rules."""
        self._require_trained()
        obs, batched = inputs.as_batch(self.obs_spaces,
                                       isinstance(self.observation_space, spaces.Dict),
                                       observation)
        n = len(next(iter(obs.values())))
        ctx = state if state is not None else self._context
        if ctx is None or len(ctx) != n or ctx.deterministic != deterministic:
            ctx = PolicyContext(n, self.config.obs_horizon, self.seed, deterministic, self._rng)
        if episode_start is not None:
            for i in np.flatnonzero(np.asarray(episode_start, dtype=bool).reshape(-1)):
                ctx.reset(int(i))
        for i in range(n):
            ctx.push(i, {k: v[i] for k, v in obs.items()})

        def plan(need: list[int]) -> np.ndarray:
            self.ema.averaged.eval()
            chunks = self._plan(self._tensors(ctx.window(need)), [ctx.envs[i] for i in need])
            for j, i in enumerate(need):
                ctx.envs[i].previous_chunk = chunks[j]
                ctx.envs[i].n_replans += 1
            cfg = self.config
            return executed_part(self._to_actions(chunks), cfg.obs_horizon, cfg.action_horizon)

        action = next_actions([env.queue for env in ctx.envs], plan)
        if state is None:
            self._context = ctx
        return (action if batched else action[0]), ctx

    def _to_actions(self, chunks: torch.Tensor) -> np.ndarray:
        """Chunks in env units -> numpy actions, clipped to the action space."""
        low, high = self.action_space.low, self.action_space.high
        return np.clip(chunks.float().cpu().numpy(), low, high).astype(self.action_space.dtype)

    @torch.no_grad()
    def generate(self, observation, z, generator: torch.Generator | None = None) -> np.ndarray:
        """Chunks (n, T_p, A) in action units for given latents z (n, T_p, A).

        ``generator`` feeds any randomness the method draws beyond z (DDPM's per-step
        noise), so that :meth:`sample` with a seed repeats."""
        self._require_trained()
        z = torch.as_tensor(np.asarray(z, dtype=np.float32), device=self.device)
        if z.ndim != 3 or tuple(z.shape[1:]) != self.chunk_shape:
            raise InvalidInput(f"z must have shape (n, {self.chunk_shape[0]}, "
                               f"{self.chunk_shape[1]}), got {tuple(z.shape)}")
        self.ema.averaged.eval()
        window = self._tensors(inputs.as_window(self.obs_spaces, self.config.obs_horizon,
                                                observation))
        return self._to_actions(self.ema.averaged(window, z, self._noise(generator, len(z))))

    def sample(self, observation, n: int = 32, seed: int | None = None) -> np.ndarray:
        """``n`` action-chunk proposals (n, T_p, A) for one observation or window."""
        gen = self._rng if seed is None else torch.Generator().manual_seed(seed)
        return self.generate(observation, torch.randn((n, *self.chunk_shape), generator=gen),
                             generator=gen)

    def export(self, path: str | os.PathLike, format: str = "onnx",
               candidates: bool = False) -> Path:
        """Write the EMA policy for deployment (see :mod:`~imle_agents.common.export`)."""
        from imle_agents.common.export import export_policy

        self._require_trained()
        return export_policy(self, path, format, candidates)

    # -- checkpoints -------------------------------------------------------------------
    def save(self, path: str | os.PathLike, include_optimizer: bool = True) -> Path:
        """Write one zip: config, spaces, the policy and its EMA (weights and normaliser
        buffers), and the optimiser state for resuming. ``include_optimizer=False``
        writes an inference-only checkpoint (the EMA policy alone) that loads and
        predicts identically but cannot resume training where it stopped. Under
        torchrun only rank 0 writes (every rank holds the same weights)."""
        from imle_agents.common.distributed import is_main_process

        self._require_trained()
        if not is_main_process():
            return Path(path)
        meta = {
            "agent_class": type(self).__name__, "agent_module": type(self).__module__,
            "library_version": __version__,
            "policy": self.policy_alias, "config": self.config.to_dict(), "seed": self.seed,
            "observation_space": spaces_json.space_to_dict(self.observation_space),
            "action_space": spaces_json.space_to_dict(self.action_space),
            "demo_keys": self.demo_keys, "env_id": self.env_id, "env_kwargs": self.env_kwargs,
            "num_steps": self.num_steps, "total_steps": self.total_steps,
            "inference_only": not include_optimizer,
        }
        tensors = {f"ema.{k}": v for k, v in self.ema.averaged.state_dict().items()}
        optim = None
        if include_optimizer:
            tensors.update({f"policy.{k}": v for k, v in self.policy.state_dict().items()})
            optim = self.trainer.optimizer_state()
        return save_checkpoint(path, meta, tensors, optim)

    @classmethod
    def load(cls, path: str | os.PathLike, env: gym.Env | None = None,
             device: str | torch.device = "auto", **overrides: Any):
        """Rebuild an agent from :meth:`save`'s zip; ``env`` is checked against its spaces."""
        device = resolve_device(device)
        meta, tensors, optim = load_checkpoint(path, device)
        if meta.get("agent_class") != cls.__name__:
            raise InvalidInput(f"{path} holds a {meta.get('agent_class')} checkpoint; load it "
                               f"with {meta.get('agent_class')}.load, not {cls.__name__}.load")
        obs_space = spaces_json.space_from_dict(meta["observation_space"])
        act_space = spaces_json.space_from_dict(meta["action_space"])
        if env is not None and (env.observation_space != obs_space or
                                env.action_space != act_space):
            raise InvalidInput(f"env spaces {env.observation_space}, {env.action_space} differ "
                               f"from the checkpoint's {obs_space}, {act_space}")
        agent = cls(meta["policy"], observation_space=obs_space, action_space=act_space,
                    seed=meta["seed"], device=device, **{**meta["config"], **overrides})
        agent.env_id, agent.env_kwargs = meta.get("env_id"), meta.get("env_kwargs") or {}
        agent.demo_keys = meta["demo_keys"]
        tensors = upgrade_tensors(tensors, meta["format_version"])
        ema = {k[len("ema."):]: v for k, v in tensors.items() if k.startswith("ema.")}
        raw = {k[len("policy."):]: v for k, v in tensors.items() if k.startswith("policy.")}
        agent.ema.averaged.load_state_dict(ema)
        agent.policy.load_state_dict(raw or ema)  # inference-only: the EMA stands in
        agent.trainer.restore(meta["num_steps"], meta["total_steps"], optim)
        return agent
