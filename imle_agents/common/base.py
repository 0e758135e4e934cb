"""The agent machinery every objective shares, behind a Stable-Baselines3-style API.

An agent subclass says only what makes its objective different: the training loss
(:meth:`BaseAgent._loss`) and how a chunk is generated from latents
(:meth:`BaseAgent._generate`). Spaces, data, normalisation, optimisation, EMA,
``predict``'s batching and context, checkpoints and evaluation hooks live here, once.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from torch import nn
from tqdm.auto import tqdm

from imle_agents.common.budget import UNMEASURED, StepBudgetClock
from imle_agents.common.callbacks import EvalCallback, to_callback
from imle_agents.common.checkpoint import load_checkpoint, save_checkpoint
from imle_agents.common.config import AgentConfig
from imle_agents.common.context import EnvContext, PolicyContext
from imle_agents.common.ema import EMA
from imle_agents.common.normalizer import MinMaxNormalizer, images_to_unit
from imle_agents.nets import ConditionalUnet1D, MlpGenerator, ObsEncoder
from imle_gym import demos as demo_store
from imle_gym import spaces_json
from imle_gym.errors import InvalidConfig, InvalidInput, MissingKey

BOX_KEY = "obs"  # internal name of a Box observation


def _is_image(space: spaces.Space) -> bool:
    return isinstance(space, spaces.Box) and space.dtype == np.uint8 and len(space.shape) == 3


def resolve_device(device: str | torch.device) -> torch.device:
    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


class BaseAgent:
    """Common base of :class:`IMLEAgent` and the baselines; not used directly."""

    config_class: type[AgentConfig] = AgentConfig
    #: What the training loss is, for plots and logs.
    loss_name = "training loss"
    #: Policy aliases as in SB3: which kind of observation space each one takes.
    policy_aliases = {"MlpPolicy": "vector", "CnnPolicy": "image", "MultiInputPolicy": "dict"}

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
        :param env: an env to take the spaces (and env id, for evaluation) from.
        :param observation_space: the observation space, when no env is given.
        :param action_space: the action space (a 1-D Box), when no env is given.
        :param seed: seeds weights, training batches and latent draws.
        :param device: ``"auto"`` (CUDA if present), ``"cpu"``, ``"cuda"``...
        :param verbose: 1 prints a line every ``log_interval`` steps.
        :param tensorboard_log: folder for TensorBoard scalars (needs ``tensorboard``).
        :param config: keys of the agent's config dataclass (see ``config_class``).
        """
        self.env_id, self.env_kwargs = None, {}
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
        self.policy = policy
        self._check_policy(policy, observation_space)
        self.observation_space, self.action_space = observation_space, action_space
        self.config = self.config_class.from_kwargs(config)
        self.seed = 0 if seed is None else int(seed)
        self.device = resolve_device(device)
        self.verbose = verbose
        self.tensorboard_log = tensorboard_log
        self.set_random_seed(self.seed)
        is_dict = isinstance(observation_space, spaces.Dict)
        self.obs_spaces = (dict(observation_space.spaces) if is_dict
                           else {BOX_KEY: observation_space})
        self.demo_keys: dict[str, str] = {}  # internal obs key -> key in demo files
        self.normalizers: dict[str, MinMaxNormalizer] = {}
        self.model = self._build_model().to(self.device)
        self.ema = EMA(self.model, self.config.ema_decay)
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=self.config.learning_rate,
                                           weight_decay=self.config.weight_decay)
        self.num_steps = 0
        self.total_steps = 1
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, self._lr_factor)
        self.logs: list[dict[str, float]] = []
        self._context: PolicyContext | None = None

    # -- construction ------------------------------------------------------------------
    def _check_policy(self, policy: str, space: spaces.Space) -> None:
        if policy not in self.policy_aliases:
            raise InvalidInput(f"unknown policy {policy!r}; choose one of "
                               f"{list(self.policy_aliases)}")
        kind = self.policy_aliases[policy]
        if isinstance(space, spaces.Dict):
            actual = "dict"
        elif _is_image(space):
            actual = "image"
        elif isinstance(space, spaces.Box) and len(space.shape) == 1:
            actual = "vector"
        else:
            raise InvalidInput(f"unsupported observation space {space}: use a 1-D Box, an "
                               "(H, W, C) uint8 image Box, or a Dict of those")
        if actual != kind:
            wanted = {v: k for k, v in self.policy_aliases.items()}[actual]
            raise InvalidInput(f"{policy} expects {kind} observations but the space is {space}; "
                               f"use {wanted!r}")
        if isinstance(space, spaces.Dict):
            for key, sub in space.spaces.items():
                if not (_is_image(sub) or (isinstance(sub, spaces.Box) and len(sub.shape) == 1)):
                    raise InvalidInput(f"Dict key {key!r} must be an image or a 1-D Box, got {sub}")

    def _build_model(self) -> nn.ModuleDict:
        cfg = self.config
        vector_dims = {k: int(s.shape[0]) for k, s in self.obs_spaces.items() if not _is_image(s)}
        image_shapes = {k: tuple(s.shape) for k, s in self.obs_spaces.items() if _is_image(s)}
        encoder = ObsEncoder(vector_dims, image_shapes, cfg.obs_horizon, cfg.crop_fraction)
        action_dim = int(self.action_space.shape[0])
        time_dim = getattr(cfg, "timestep_embed_dim", None)  # the baselines condition on time
        if cfg.backbone == "unet":
            generator = ConditionalUnet1D(action_dim, encoder.out_dim, cfg.down_dims,
                                          cfg.kernel_size, cfg.n_groups, time_dim)
        else:
            generator = MlpGenerator(action_dim, encoder.out_dim, cfg.pred_horizon,
                                     cfg.mlp_hidden, time_dim)
        return nn.ModuleDict({"encoder": encoder, "generator": generator})

    def _lr_factor(self, step: int) -> float:
        warmup = min(self.config.warmup_steps, max(1, self.total_steps // 10))
        if step < warmup:
            return (step + 1) / warmup
        progress = min(1.0, (step - warmup) / max(1, self.total_steps - warmup))
        return 0.5 * (1.0 + math.cos(math.pi * progress))

    @property
    def chunk_shape(self) -> tuple[int, int]:
        return (self.config.pred_horizon, int(self.action_space.shape[0]))

    @property
    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.model.parameters())

    # -- what subclasses define --------------------------------------------------------
    def _loss(self, cond: torch.Tensor, actions: torch.Tensor,
              model: nn.ModuleDict | None = None) -> torch.Tensor | None:
        """Training loss for normalised chunks (B, T_p, A) under ``model`` (default: the
        trained weights); None skips the step."""
        raise NotImplementedError

    def _generate(self, model: nn.ModuleDict, cond: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Map latents z (B, T_p, A) and conditions (B, C) to normalised chunks."""
        raise NotImplementedError

    def _plan(self, cond: torch.Tensor, envs: list[EnvContext]) -> torch.Tensor:
        """One chunk per env to execute next; the default draws one latent each."""
        z = torch.stack([torch.randn(self.chunk_shape, generator=e.generator) for e in envs])
        return self._generate(self.ema.averaged, cond, z.to(self.device))

    # -- data --------------------------------------------------------------------------
    def _as_demos(self, demos) -> demo_store.DemoDataset:
        if isinstance(demos, str | os.PathLike):
            return demo_store.load(demos)
        if isinstance(demos, demo_store.DemoDataset):
            return demos
        raise InvalidConfig("demos must be a file path or a DemoDataset, got "
                            f"{type(demos).__name__}")

    def _match_demos(self, demos: demo_store.DemoDataset) -> None:
        """Map observation keys to demo keys and check shapes against the spaces."""
        ep = demos.episodes[0]
        if ep.actions.shape[1:] != self.action_space.shape:
            raise InvalidInput(f"demo actions have shape {ep.actions.shape[1:]} but the agent's "
                               f"action space has {self.action_space.shape}")
        keys = {}
        for key, space in self.obs_spaces.items():
            if key == BOX_KEY:
                if self.config.obs_key:
                    candidates = [self.config.obs_key]
                else:
                    candidates = [k for k, v in ep.obs.items() if v.shape[1:] == space.shape]
                if len(candidates) != 1:
                    raise InvalidInput(
                        f"cannot tell which demo key holds the {space.shape} observation: "
                        f"candidates {candidates} among {demos.obs_keys}; pass obs_key=...")
                keys[key] = candidates[0]
            else:
                keys[key] = key
            demo_key = keys[key]
            if demo_key not in ep.obs:
                raise MissingKey(f"demos have no observation key {demo_key!r}; they have "
                                 f"{demos.obs_keys}")
            if ep.obs[demo_key].shape[1:] != space.shape:
                raise InvalidInput(f"demo observation {demo_key!r} has shape "
                                   f"{ep.obs[demo_key].shape[1:]} but the space has {space.shape}")
        if self.demo_keys and self.demo_keys != keys:
            raise InvalidInput(f"these demos map to keys {keys}, the agent was trained on "
                               f"{self.demo_keys}")
        self.demo_keys = keys

    def _fit_normalizers(self, train: demo_store.DemoDataset) -> None:
        self.normalizers = {"action": MinMaxNormalizer.fit(
            np.concatenate([e.actions for e in train.episodes]))}
        for key, space in self.obs_spaces.items():
            if not _is_image(space):
                data = np.concatenate([e.obs[self.demo_keys[key]] for e in train.episodes])
                self.normalizers[key] = MinMaxNormalizer.fit(data)

    def _obs_tensors(self, obs: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        """Windows (B, T_o, ...) keyed by internal key -> normalised tensors on device."""
        out = {}
        for key, space in self.obs_spaces.items():
            x = torch.as_tensor(obs[key], device=self.device)
            out[key] = images_to_unit(x) if _is_image(space) else \
                self.normalizers[key].normalize(x.float())
        return out

    def _condition(self, model: nn.ModuleDict, obs: dict[str, np.ndarray]) -> torch.Tensor:
        return model["encoder"](self._obs_tensors(obs))

    # -- training ----------------------------------------------------------------------
    def learn(
        self,
        demos,
        n_steps: int | None = None,
        n_epochs: int | None = None,
        callback=None,
        progress_bar: bool = False,
        eval_env: str | None = None,
        eval_freq: int = 0,
        n_eval_episodes: int = 10,
        log_interval: int = 100,
        max_minutes: float | None = None,
    ):
        """Train on demos (a file path or a DemoDataset); returns self.

        Budgets count gradient steps: ``n_steps``, or ``n_epochs`` passes over the
        training windows, or ``max_minutes`` of wall clock. A time budget is spent whole:
        the step count is re-estimated from the speed measured after warm-up as training
        goes, so the LR schedule ends at the real last step (:mod:`~imle_agents.common.budget`).
        With several given, the first to end wins.
        Training continues from ``num_steps`` (after :meth:`load`, from the checkpoint's
        optimiser, schedule and EMA). ``eval_env`` (an env id) with ``eval_freq`` scores
        the agent every ``eval_freq`` steps; ``agent.eval_callback`` then holds the scores
        (``history``) and the best EMA weights (``best_state``, ``restore_best()``).
        """
        demos = self._as_demos(demos)
        self._match_demos(demos)
        train, valid = demos.split(self.config.valid_fraction, seed=self.seed)
        if not self.normalizers:
            self._fit_normalizers(train)
            if self.env_id is None and demos.env_id:
                self.env_id, self.env_kwargs = demos.env_id, demos.env_kwargs
        keys = list(self.demo_keys.values())
        windows = demo_store.SequenceDataset(train, keys, self.config.obs_horizon,
                                             self.config.pred_horizon)
        valid_windows = (demo_store.SequenceDataset(valid, keys, self.config.obs_horizon,
                                                    self.config.pred_horizon) if valid else None)
        batch = min(self.config.batch_size, len(windows))
        budgets = [b for b in (n_steps, None if n_epochs is None else
                               n_epochs * math.ceil(len(windows) / batch)) if b is not None]
        if not budgets and max_minutes is None:
            raise InvalidInput("give a budget: n_steps, n_epochs or max_minutes")
        step_budget = min(budgets) if budgets else None
        clock = None if max_minutes is None else StepBudgetClock(max_minutes, step_budget)
        planned = step_budget if clock is None else clock.planned
        start = self.num_steps
        self.total_steps = start + planned
        callbacks = [c for c in (to_callback(callback),) if c is not None]
        if eval_env is not None and eval_freq > 0:
            self.eval_callback = EvalCallback(eval_env, eval_freq, n_eval_episodes,
                                              env_kwargs=self.env_kwargs)
            callbacks.append(self.eval_callback)
        cb = to_callback(callbacks) if callbacks else None
        if cb is not None:
            cb.init_callback(self)
            cb.on_training_start(locals())
        writer = self._tensorboard_writer()
        bar = tqdm(total=planned if planned < UNMEASURED else None, unit="step",
                   desc=f"train {type(self).__name__}", disable=not progress_bar)
        order, cursor = self._np_rng.permutation(len(windows)), 0
        t0, losses, step = time.perf_counter(), [], 0
        if clock is not None:
            clock.start(t0)
        try:
            while step < planned:
                if cursor + batch > len(order):
                    order, cursor = self._np_rng.permutation(len(windows)), 0
                indices, cursor = order[cursor:cursor + batch], cursor + batch
                loss = self._train_step(windows.batch(indices))
                step += 1
                if loss is not None:
                    losses.append(loss)
                if clock is not None:  # keep the schedule ending where the time runs out
                    planned = clock.update(step, time.perf_counter())
                    if self.total_steps != start + planned:
                        self.total_steps = start + planned
                        bar.total = planned
                        bar.refresh()
                bar.update(1)
                if step % log_interval == 0 or step == planned:
                    record = self._log(losses, valid_windows, t0)
                    losses = []
                    bar.set_postfix(loss=f"{record['loss']:.4f}")
                    if writer is not None:
                        for k, v in record.items():
                            writer.add_scalar(f"train/{k}", v, self.num_steps)
                if cb is not None and not cb.on_step():
                    break
        finally:
            bar.close()
            if writer is not None:
                writer.close()
        if cb is not None:
            cb.on_training_end()
        if losses:
            self._log(losses, valid_windows, t0)
        self._context = None
        return self

    def _batch_obs(self, batch: dict) -> dict[str, np.ndarray]:
        """A SequenceDataset batch's observations, keyed by the agent's obs keys."""
        return {key: batch["obs"][demo_key] for key, demo_key in self.demo_keys.items()}

    def _train_step(self, batch: dict) -> float | None:
        self.model.train()
        cond = self._condition(self.model, self._batch_obs(batch))
        actions = self.normalizers["action"].normalize(
            torch.as_tensor(batch["actions"], device=self.device))
        loss = self._loss(cond, actions)
        self.num_steps += 1
        if loss is None:  # nothing to learn from this batch (RS-IMLE rejected every pair)
            self.scheduler.step()
            return None
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.model.parameters(), self.config.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        self.ema.update(self.model)
        return float(loss.detach())

    @torch.no_grad()
    def validation_loss(self, windows, n_batches: int = 4) -> float:
        """The objective's loss on held-out windows with the EMA weights (fixed draws)."""
        model = self.ema.averaged
        rng = np.random.default_rng(0)
        values = []
        # Fixed draws; the training RNG of the CPU and of every CUDA device is restored after.
        devices = list(range(torch.cuda.device_count())) if torch.cuda.is_available() else []
        with torch.random.fork_rng(devices=devices, device_type="cuda"):
            torch.manual_seed(0)
            for _ in range(n_batches):
                idx = rng.choice(len(windows), min(self.config.batch_size, len(windows)),
                                 replace=False)
                batch = windows.batch(idx)
                cond = self._condition(model, self._batch_obs(batch))
                actions = self.normalizers["action"].normalize(
                    torch.as_tensor(batch["actions"], device=self.device))
                loss = self._loss(cond, actions, model=model)
                if loss is not None:
                    values.append(float(loss))
        return float(np.mean(values)) if values else float("nan")

    def _log(self, losses: list[float], valid_windows, t0: float) -> dict[str, float]:
        mean_loss = float(np.mean(losses)) if losses else float("nan")
        record = {"step": self.num_steps, "loss": mean_loss,
                  "lr": self.scheduler.get_last_lr()[0], "seconds": time.perf_counter() - t0}
        if valid_windows is not None:
            record["valid_loss"] = self.validation_loss(valid_windows)
        self.logs.append(record)
        if self.verbose:
            print("  ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                            for k, v in record.items()))
        return record

    def _tensorboard_writer(self):
        if not self.tensorboard_log:
            return None
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as err:
            raise ImportError("tensorboard_log needs the tensorboard package: "
                              "pip install tensorboard") from err
        return SummaryWriter(self.tensorboard_log)

    # -- inference ---------------------------------------------------------------------
    def _require_trained(self) -> None:
        if not self.normalizers:
            raise RuntimeError(f"this {type(self).__name__} is untrained: call learn() or load()")

    def _as_batch(self, obs) -> tuple[dict[str, np.ndarray], bool]:
        """Observations keyed internally with a batch axis, and whether one was given."""
        if isinstance(self.observation_space, spaces.Dict):
            if not isinstance(obs, dict):
                raise InvalidInput(f"expected a dict observation with keys "
                                   f"{list(self.obs_spaces)}, got {type(obs).__name__}")
            missing = [k for k in self.obs_spaces if k not in obs]
            if missing:
                raise InvalidInput(f"observation lacks key(s) {missing}")
            raw = {k: np.asarray(obs[k]) for k in self.obs_spaces}
        else:
            raw = {BOX_KEY: np.asarray(obs)}
        batched = None
        for key, value in raw.items():
            shape = self.obs_spaces[key].shape
            if value.shape == shape:
                this = False
            elif value.shape[1:] == shape:
                this = True
            else:
                raise InvalidInput(f"observation {key!r} has shape {value.shape}; expected {shape} "
                                   f"or a batch (n, *{shape})")
            if batched is not None and this != batched:
                raise InvalidInput("some observation keys are batched and others are not")
            batched = this
            if np.issubdtype(value.dtype, np.floating) and not np.all(np.isfinite(value)):
                raise InvalidInput(f"observation {key!r} holds NaN or inf")
        if not batched:
            raw = {k: v[None] for k, v in raw.items()}
        return raw, bool(batched)

    def set_random_seed(self, seed: int) -> None:
        """Reseed torch, the latent draws and the batch order (as SB3's method does)."""
        self.seed = int(seed)
        torch.manual_seed(self.seed)
        self._rng = torch.Generator().manual_seed(self.seed)
        self._np_rng = np.random.default_rng(self.seed)
        self._context = None

    def reset(self) -> None:
        """Forget the agent's own rollout context (histories and planned actions)."""
        self._context = None

    @torch.no_grad()
    def predict(self, observation, state: PolicyContext | None = None,
                episode_start: np.ndarray | None = None, deterministic: bool = False):
        """``(action, state)`` by SB3's rules; see the class docs for the context rules."""
        self._require_trained()
        obs, batched = self._as_batch(observation)
        n = len(next(iter(obs.values())))
        ctx = state if state is not None else self._context
        if (ctx is None or len(ctx) != n or ctx.deterministic != deterministic):
            ctx = PolicyContext(n, self.config.obs_horizon, self.seed, deterministic, self._rng)
        if episode_start is not None:
            for i in np.flatnonzero(np.asarray(episode_start, dtype=bool).reshape(-1)):
                ctx.reset(int(i))
        for i in range(n):
            ctx.push(i, {k: v[i] for k, v in obs.items()})
        need = [i for i in range(n) if not ctx.envs[i].queue]
        if need:
            self.ema.averaged.eval()
            cond = self._condition(self.ema.averaged, ctx.window(need))
            chunks = self._plan(cond, [ctx.envs[i] for i in need])
            actions = self._to_actions(chunks)
            first = self.config.obs_horizon - 1
            for j, i in enumerate(need):
                ctx.envs[i].queue.extend(actions[j, first:first + self.config.action_horizon])
                ctx.envs[i].previous_chunk = chunks[j]
                ctx.envs[i].n_replans += 1
        action = np.stack([ctx.envs[i].queue.popleft() for i in range(n)])
        if state is None:
            self._context = ctx
        return (action if batched else action[0]), ctx

    def _to_actions(self, chunks: torch.Tensor) -> np.ndarray:
        actions = self.normalizers["action"].unnormalize(chunks.float()).cpu().numpy()
        low, high = self.action_space.low, self.action_space.high
        return np.clip(actions, low, high).astype(self.action_space.dtype)

    def _window(self, obs) -> dict[str, np.ndarray]:
        """One observation (repeated to T_o) or a window of T_o -> a batch of one window."""
        t_o = self.config.obs_horizon
        items = obs.items() if isinstance(obs, dict) else [(BOX_KEY, obs)]
        out = {}
        for key, value in items:
            if key not in self.obs_spaces:
                continue
            value, shape = np.asarray(value), self.obs_spaces[key].shape
            if value.shape == shape:
                value = np.repeat(value[None], t_o, axis=0)
            elif value.shape != (t_o, *shape):
                raise InvalidInput(f"observation {key!r} has shape {value.shape}; expected {shape} "
                                   f"or a window ({t_o}, *{shape})")
            out[key] = value[None]
        return out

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
        cond = self._condition(self.ema.averaged, self._window(observation))
        chunks = self._generate(self.ema.averaged, cond.expand(len(z), -1), z,
                                **self._noise_kwargs(generator, len(z)))
        return self._to_actions(chunks)

    def _noise_kwargs(self, generator: torch.Generator | None, n: int) -> dict:
        """Extra ``_generate`` arguments for a method that draws noise while generating."""
        return {}

    def sample(self, observation, n: int = 32, seed: int | None = None) -> np.ndarray:
        """``n`` action-chunk proposals (n, T_p, A) for one observation or window."""
        gen = self._rng if seed is None else torch.Generator().manual_seed(seed)
        return self.generate(observation, torch.randn((n, *self.chunk_shape), generator=gen),
                             generator=gen)

    # -- checkpoints -------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write one zip (config, weights, EMA, normaliser, spaces, optimiser state)."""
        self._require_trained()
        import imle_agents

        meta = {
            "agent_class": type(self).__name__, "library_version": imle_agents.__version__,
            "policy": self.policy, "config": self.config.to_dict(), "seed": self.seed,
            "observation_space": spaces_json.space_to_dict(self.observation_space),
            "action_space": spaces_json.space_to_dict(self.action_space),
            "demo_keys": self.demo_keys, "env_id": self.env_id, "env_kwargs": self.env_kwargs,
            "num_steps": self.num_steps, "total_steps": self.total_steps,
        }
        tensors = {f"model.{k}": v for k, v in self.model.state_dict().items()}
        tensors.update({f"ema.{k}": v for k, v in self.ema.averaged.state_dict().items()})
        for key, norm in self.normalizers.items():
            tensors.update(norm.state_dict(f"norm.{key}"))
        optim = {"optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
                 "ema_step": self.ema.step}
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
        config = {**meta["config"], **overrides}
        agent = cls(meta["policy"], observation_space=obs_space, action_space=act_space,
                    seed=meta["seed"], device=device, **config)
        agent.env_id, agent.env_kwargs = meta.get("env_id"), meta.get("env_kwargs") or {}
        agent.demo_keys = meta["demo_keys"]
        agent.model.load_state_dict({k[len("model."):]: v for k, v in tensors.items()
                                     if k.startswith("model.")})
        agent.ema.averaged.load_state_dict({k[len("ema."):]: v for k, v in tensors.items()
                                            if k.startswith("ema.")})
        keys = {k[len("norm."):-len(".low")] for k in tensors
                if k.startswith("norm.") and k.endswith(".low")}
        agent.normalizers = {k: MinMaxNormalizer.from_state_dict(tensors, f"norm.{k}")
                             for k in keys}
        agent.num_steps, agent.total_steps = meta["num_steps"], meta["total_steps"]
        if optim is not None:
            agent.optimizer.load_state_dict(optim["optimizer"])
            agent.scheduler.load_state_dict(optim["scheduler"])
            agent.ema.step = optim["ema_step"]
        return agent
