"""The training loop every agent shares: data setup, optimiser, LR schedule, EMA,
budgets, callbacks, logging and validation, read top to bottom.

The agent hands the trainer what it needs as a :class:`TrainingSpec` (its policy, the
EMA, the config, the objective and its hooks); the trainer keeps its own state (the
optimiser, schedule, step counts, batch order, logs) and touches nothing else of the
agent. ``setup_learn`` fits the normalisers (first run only) and builds the windows and
the budget from demos the agent has matched to its spaces (as SB3's ``_setup_learn``);
``loop`` runs the gradient steps. Under torchrun the same loop runs on every rank,
data-parallel (:mod:`~imle_agents.common.distributed`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from imle_agents.common import distributed
from imle_agents.common.budget import UNMEASURED, StepBudgetClock
from imle_agents.common.callbacks import BaseCallback, EvalCallback, to_callback
from imle_gym import demos as demo_store
from imle_gym.errors import InvalidInput


@dataclass
class TrainingSpec:
    """What an agent hands its trainer: the module to optimise and how to train it."""

    policy: nn.Module  # the ChunkPolicy being trained
    ema: Any  # its EMA (``averaged`` is the inference policy)
    config: Any  # the agent's config
    #: The method's objective: (policy, cond, actions, indices) -> per-datapoint losses.
    losses: Callable[..., torch.Tensor | None]
    #: Told the number of training windows once they are built (per-window state).
    start_training: Callable[[int], None]
    device: torch.device
    seed: int
    name: str = "agent"  # shown on the progress bar
    verbose: int = 0
    tensorboard_log: str | None = None


@dataclass
class Run:
    """One ``learn`` call's data, budget and callbacks."""

    windows: demo_store.SequenceDataset
    valid_windows: demo_store.SequenceDataset | None
    batch: int
    planned: int
    clock: StepBudgetClock | None
    callback: BaseCallback | None


class Trainer:
    """Optimises ``spec.policy`` (AdamW, warm-up then cosine, grad clip, EMA)."""

    def __init__(self, spec: TrainingSpec) -> None:
        self.spec = spec
        cfg = spec.config
        self.optimizer = torch.optim.AdamW(spec.policy.parameters(), lr=cfg.learning_rate,
                                           weight_decay=cfg.weight_decay)
        self.num_steps = 0
        self.total_steps = 1
        self.reseed(spec.seed)
        self.logs: list[dict[str, float]] = []
        self.eval_callback: EvalCallback | None = None
        self.demo_keys: dict[str, str] = {}
        self.group = distributed.current()
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, self._lr_factor)

    def reseed(self, seed: int) -> None:
        """The order of the training windows: drawn from this generator, seeded here (the
        agent's ``set_random_seed`` calls it)."""
        self.spec.seed = seed
        self.rng = np.random.default_rng(seed)

    def _lr_factor(self, step: int) -> float:
        warmup = min(self.spec.config.warmup_steps, max(1, self.total_steps // 10))
        if step < warmup:
            return (step + 1) / warmup
        progress = min(1.0, (step - warmup) / max(1, self.total_steps - warmup))
        return 0.5 * (1.0 + math.cos(math.pi * progress))

    # -- setup -------------------------------------------------------------------------
    def setup_learn(self, demos: demo_store.DemoDataset, demo_keys: dict[str, str], *,
                    owner=None, n_steps: int | None = None, n_epochs: int | None = None,
                    callback=None, eval_env: str | None = None,
                    eval_env_kwargs: dict | None = None, eval_freq: int = 0,
                    n_eval_episodes: int = 10, max_minutes: float | None = None) -> Run:
        """Windows, budget and callbacks of one ``learn`` call. ``demo_keys``: internal
        observation key -> demo key (the agent's match of the demos to its spaces);
        ``owner``: the agent the callbacks are given (SB3's callbacks get the model)."""
        spec, cfg = self.spec, self.spec.config
        self.demo_keys = dict(demo_keys)
        train, valid = demos.split(cfg.valid_fraction, seed=spec.seed)
        if not spec.policy.fitted:
            self.fit_normalizers(train)
        self.join_processes()
        keys = list(self.demo_keys.values())
        windows = demo_store.SequenceDataset(train, keys, cfg.obs_horizon, cfg.pred_horizon)
        valid_windows = (demo_store.SequenceDataset(valid, keys, cfg.obs_horizon,
                                                    cfg.pred_horizon) if valid else None)
        batch = min(cfg.batch_size, len(windows))
        spec.start_training(len(windows))
        budgets = [b for b in (n_steps, None if n_epochs is None else
                               n_epochs * math.ceil(len(windows) / batch)) if b is not None]
        if not budgets and max_minutes is None:
            raise InvalidInput("give a budget: n_steps, n_epochs or max_minutes (imle train: "
                               "--steps, --epochs or --minutes)")
        step_budget = min(budgets) if budgets else None
        clock = None if max_minutes is None else StepBudgetClock(max_minutes, step_budget)
        planned = step_budget if clock is None else clock.planned
        self.total_steps = self.num_steps + planned
        callbacks = [c for c in (to_callback(callback),) if c is not None]
        if not self.group.is_main:  # callbacks and evaluation run on rank 0 alone
            callbacks, eval_env = [], None
        if eval_env is not None and eval_freq > 0:
            self.eval_callback = EvalCallback(eval_env, eval_freq, n_eval_episodes,
                                              env_kwargs=eval_env_kwargs)
            callbacks.append(self.eval_callback)
        cb = to_callback(callbacks) if callbacks else None
        run = Run(windows, valid_windows, batch, planned, clock, cb)
        if cb is not None:
            cb.init_callback(owner)
            cb.on_training_start({"run": run, "agent": owner})
        return run

    def join_processes(self) -> None:
        """Under torchrun: join the group, give every rank rank 0's weights, and give each
        rank its own draws (unless the ranks split one batch by rows, for tests)."""
        spec = self.spec
        self.group = group = distributed.join(spec.device)
        if not group.active:
            return
        distributed.broadcast_module(spec.policy)
        distributed.broadcast_module(spec.ema.averaged)
        if not group.rows_of_one_batch and spec.seed is not None:
            self.rng = np.random.default_rng([spec.seed, group.rank])
            torch.manual_seed(spec.seed * 1_000_003 + group.rank)

    def fit_normalizers(self, train: demo_store.DemoDataset) -> None:
        """Fit the policy's normalisers on the training split; the EMA copy gets them too."""
        policy = self.spec.policy
        policy.action_normalizer.fit_(np.concatenate([e.actions for e in train.episodes]))
        for key, norm in policy.obs_normalizers.items():
            norm.fit_(np.concatenate([e.obs[self.demo_keys[key]] for e in train.episodes]))
        ema = self.spec.ema.averaged  # the same statistics, copied rather than fitted again
        ema.action_normalizer.load_state_dict(policy.action_normalizer.state_dict())
        ema.obs_normalizers.load_state_dict(policy.obs_normalizers.state_dict())

    # -- the loop ----------------------------------------------------------------------
    def loop(self, run: Run, progress_bar: bool, log_interval: int) -> None:
        spec, cb, clock = self.spec, run.callback, run.clock
        start, planned = self.num_steps, run.planned
        writer = self._tensorboard_writer()
        group = self.group
        bar = tqdm(total=planned if planned < UNMEASURED else None, unit="step",
                   desc=f"train {spec.name}",
                   disable=not progress_bar or not group.is_main)
        order, cursor = self.rng.permutation(len(run.windows)), 0
        t0, losses, step = time.perf_counter(), [], 0
        if clock is not None:
            clock.start(t0)
        try:
            while step < planned:
                if cursor + run.batch > len(order):
                    order, cursor = self.rng.permutation(len(run.windows)), 0
                indices, cursor = order[cursor:cursor + run.batch], cursor + run.batch
                if group.rows_of_one_batch:
                    indices = indices[group.rank::group.world]
                loss = self.train_step(run.windows.batch(indices), indices)
                step += 1
                if loss is not None:
                    losses.append(loss)
                new_planned = planned
                if clock is not None:  # keep the schedule ending where the time runs out
                    new_planned = clock.update(step, time.perf_counter())
                bar.update(1)
                if group.is_main and (step % log_interval == 0 or step == new_planned):
                    record = self.log(losses, run.valid_windows, t0)
                    losses = []
                    bar.set_postfix(loss=f"{record['loss']:.4f}")
                    if writer is not None:
                        for k, v in record.items():
                            writer.add_scalar(f"train/{k}", v, self.num_steps)
                stop = cb is not None and not cb.on_step()
                if group.active:  # rank 0's clock and callbacks decide for every rank
                    stop, new_planned = distributed.agree(stop, new_planned, spec.device)
                if new_planned != planned:
                    planned = new_planned
                    self.total_steps = start + planned
                    bar.total = planned
                    bar.refresh()
                if stop:
                    break
        finally:
            bar.close()
            if writer is not None:
                writer.close()
        if cb is not None:
            cb.on_training_end()
        if losses and group.is_main:
            self.log(losses, run.valid_windows, t0)

    def _batch(self, policy, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """A SequenceDataset batch -> (conditions, normalised action chunks)."""
        device = self.spec.device
        obs = {key: torch.as_tensor(batch["obs"][demo_key], device=device)
               for key, demo_key in self.demo_keys.items()}
        actions = torch.as_tensor(batch["actions"], device=device)
        return policy.condition(obs), policy.action_normalizer.normalize(actions)

    def train_step(self, batch: dict, indices: np.ndarray | None = None) -> float | None:
        """One optimiser step; returns the batch's mean loss (the global batch's under
        torchrun), or None when no datapoint counted (RS-IMLE rejected every pair)."""
        spec, policy, group = self.spec, self.spec.policy, self.group
        policy.train()
        cond, actions = self._batch(policy, batch)
        losses = spec.losses(policy, cond, actions, indices)
        self.num_steps += 1
        count = 0 if losses is None else len(losses)
        total = losses.sum() if count else None
        kept, summed = count, (float(total.detach()) if count else 0.0)
        if group.active:
            kept, summed = distributed.global_count_and_sum(kept, summed, spec.device)
        if kept == 0:
            self.scheduler.step()
            return None
        self.optimizer.zero_grad(set_to_none=True)
        if count:
            (total / kept).backward()
        if group.active:
            distributed.all_reduce_gradients(list(policy.parameters()))
        nn.utils.clip_grad_norm_(policy.parameters(), spec.config.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        spec.ema.update(policy)
        return summed / kept

    @torch.no_grad()
    def validation_loss(self, windows, n_batches: int = 4) -> float:
        spec, policy = self.spec, self.spec.ema.averaged
        rng = np.random.default_rng(0)
        values = []
        # Fixed draws; the training RNG of the CPU and of every CUDA device is restored after.
        devices = list(range(torch.cuda.device_count())) if torch.cuda.is_available() else []
        with torch.random.fork_rng(devices=devices, device_type="cuda"):
            torch.manual_seed(0)
            for _ in range(n_batches):
                idx = rng.choice(len(windows), min(spec.config.batch_size, len(windows)),
                                 replace=False)
                cond, actions = self._batch(policy, windows.batch(idx))
                losses = spec.losses(policy, cond, actions)
                if losses is not None and len(losses):
                    values.append(float(losses.mean()))
        return float(np.mean(values)) if values else float("nan")

    def log(self, losses: list[float], valid_windows, t0: float) -> dict[str, float]:
        record = {"step": self.num_steps,
                  "loss": float(np.mean(losses)) if losses else float("nan"),
                  "lr": self.scheduler.get_last_lr()[0], "seconds": time.perf_counter() - t0}
        if valid_windows is not None:
            record["valid_loss"] = self.validation_loss(valid_windows)
        self.logs.append(record)
        if self.spec.verbose:
            print("  ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                            for k, v in record.items()))
        return record

    def _tensorboard_writer(self):
        if not self.spec.tensorboard_log:
            return None
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as err:
            raise ImportError("tensorboard_log needs the tensorboard package: "
                              "pip install tensorboard") from err
        return SummaryWriter(self.spec.tensorboard_log)

    # -- checkpoints -------------------------------------------------------------------
    def optimizer_state(self) -> dict:
        return {"optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(), "ema_step": self.spec.ema.step}

    def restore(self, num_steps: int, total_steps: int, state: dict | None) -> None:
        self.num_steps, self.total_steps = num_steps, total_steps
        if state is not None:
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            self.spec.ema.step = state["ema_step"]
