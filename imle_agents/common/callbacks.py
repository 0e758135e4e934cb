"""Training callbacks in Stable-Baselines3's spirit: ``on_step`` returning False stops."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


class BaseCallback:
    """Override what you need; ``self.agent`` and ``self.num_steps`` are set for you."""

    def __init__(self) -> None:
        self.agent = None
        self.num_steps = 0
        self.locals: dict[str, Any] = {}

    def init_callback(self, agent) -> None:
        self.agent = agent

    def on_training_start(self, locals_: dict[str, Any]) -> None:
        self.locals = locals_
        self._on_training_start()

    def on_step(self) -> bool:
        self.num_steps = self.agent.num_steps
        return self._on_step() is not False

    def on_training_end(self) -> None:
        self._on_training_end()

    def _on_training_start(self) -> None:
        pass

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        pass


class CallbackList(BaseCallback):
    def __init__(self, callbacks: list[BaseCallback]) -> None:
        super().__init__()
        self.callbacks = callbacks

    def init_callback(self, agent) -> None:
        super().init_callback(agent)
        for cb in self.callbacks:
            cb.init_callback(agent)

    def on_training_start(self, locals_):
        for cb in self.callbacks:
            cb.on_training_start(locals_)

    def on_step(self) -> bool:
        return all([cb.on_step() for cb in self.callbacks])

    def on_training_end(self) -> None:
        for cb in self.callbacks:
            cb.on_training_end()


class FunctionCallback(BaseCallback):
    """Wraps ``fn(agent) -> bool | None``; returning False stops training."""

    def __init__(self, fn: Callable[[Any], bool | None]) -> None:
        super().__init__()
        self.fn = fn

    def _on_step(self) -> bool:
        return self.fn(self.agent) is not False


class TimedEvalCallback(BaseCallback):
    """Call ``evaluate(agent) -> dict`` every ``every_minutes`` of training time (or every
    ``every_steps`` gradient steps) and once more when training ends; each result is kept
    in ``history`` with the step and the training minutes it was taken at.

    Training time leaves the evaluations out: under ``learn(max_minutes=...)`` the
    budget's clock is paused for them, so a run evaluated ten times trains as long as
    one evaluated once. ``done_minutes`` / ``history`` continue an earlier part of the
    same run (a resumed checkpoint); ``after_each(callback)`` runs after every record
    (for example to save the run so far).
    """

    def __init__(self, evaluate: Callable[[Any], dict], every_minutes: float | None = None,
                 every_steps: int | None = None, done_minutes: float = 0.0,
                 history: list[dict] | None = None,
                 after_each: Callable[[TimedEvalCallback], None] | None = None) -> None:
        super().__init__()
        if (every_minutes is None) == (every_steps is None):
            raise ValueError("give one of every_minutes or every_steps")
        self.evaluate, self.after_each = evaluate, after_each
        self.every_minutes, self.every_steps = every_minutes, every_steps
        self.done_seconds = 60.0 * done_minutes
        self.history = list(history or [])
        self._next = len(self.history) + 1  # the next evaluation's number

    def _on_training_start(self) -> None:
        run = self.locals.get("run")
        self.clock = getattr(run, "clock", None)
        self.start = time.perf_counter()
        self.excluded = 0.0

    @property
    def train_minutes(self) -> float:
        """Minutes trained so far, over every part of the run, evaluations left out."""
        now = time.perf_counter()
        return (self.done_seconds + now - self.start - self.excluded) / 60.0

    def _due(self) -> bool:
        if self.every_steps is not None:
            return self.num_steps >= self._next * self.every_steps
        return self.train_minutes >= self._next * self.every_minutes

    def _on_step(self) -> bool:
        if self._due():
            self.record()
        return True

    def _on_training_end(self) -> None:
        self.num_steps = self.agent.num_steps
        if not self.history or self.history[-1]["step"] != self.num_steps:
            self.record()

    def record(self) -> None:
        began = time.perf_counter()
        entry = {"step": self.num_steps, "train_minutes": round(self.train_minutes, 4)}
        entry.update(self.evaluate(self.agent))
        self.history.append(entry)
        self._next = len(self.history) + 1
        if self.after_each is not None:
            self.after_each(self)
        spent = time.perf_counter() - began
        self.excluded += spent
        if self.clock is not None:
            self.clock.exclude(spent)


class EvalCallback(BaseCallback):
    """Every ``eval_freq`` gradient steps, score the agent; keep (and save) the best.

    The best EMA weights stay in ``best_state``; ``restore_best()`` loads them back into
    the agent, and ``best_model_save_path`` also writes that checkpoint when it improves.
    """

    def __init__(self, env_id: str, eval_freq: int, n_episodes: int = 10,
                 env_kwargs: dict | None = None, best_model_save_path: str | None = None,
                 seed: int = 100000, n_envs: int = 10, verbose: int = 0) -> None:
        super().__init__()
        self.env_id, self.env_kwargs, self.n_envs = env_id, env_kwargs, n_envs
        self.eval_freq, self.n_episodes, self.seed = eval_freq, n_episodes, seed
        self.best_model_save_path = best_model_save_path
        self.best_score = -float("inf")
        self.best_state: dict | None = None
        self.best_step: int | None = None
        self.history: list[tuple[int, float, float]] = []  # (step, score, success rate)
        self.verbose = verbose

    def _on_step(self) -> bool:
        if self.eval_freq <= 0 or self.num_steps % self.eval_freq:
            return True
        from imle_agents.evaluation import evaluate

        result = evaluate(self.agent, self.env_id, self.n_episodes, seed=self.seed,
                          n_envs=self.n_envs, env_kwargs=self.env_kwargs, progress_bar=False)
        self.history.append((self.num_steps, result.score, result.success_rate))
        if self.verbose:
            print(f"step {self.num_steps}: score {result.score:.3f} "
                  f"success {result.success_rate:.0%}")
        if result.score > self.best_score:
            self.best_score, self.best_step = result.score, self.num_steps
            self.best_state = {k: v.detach().clone()
                               for k, v in self.agent.ema.averaged.state_dict().items()}
            if self.best_model_save_path:
                self.agent.save(Path(self.best_model_save_path))
        return True

    def restore_best(self) -> None:
        """Load the best-scoring EMA weights seen so far into the agent."""
        if self.best_state is None:
            raise RuntimeError("no evaluation has run yet")
        self.agent.ema.averaged.load_state_dict(self.best_state)


def to_callback(callback) -> BaseCallback | None:
    """None, a BaseCallback, a function, or a list of them -> one BaseCallback."""
    if callback is None or isinstance(callback, BaseCallback):
        return callback
    if isinstance(callback, list | tuple):
        return CallbackList([to_callback(c) for c in callback])
    if callable(callback):
        return FunctionCallback(callback)
    raise TypeError(f"callback must be a BaseCallback, a function or a list, got {callback!r}")
