"""How many gradient steps fit in a wall-clock budget, re-estimated while training runs.

``learn(max_minutes=...)`` must spend the whole budget and end its LR schedule at the
step where the time runs out. The first steps of a run are slow (allocator and kernel
warm-up, first autocast casts), so a step count sized from them stops minutes early;
this clock instead measures the rate after ``warmup_steps`` and refreshes the estimate
every ``refresh_every`` steps. Whatever the estimate, no step starts after the deadline.
"""

from __future__ import annotations

import math

#: Planned steps before anything is measured: large, so the LR warm-up is the config's.
UNMEASURED = 10**9


class StepBudgetClock:
    """The planned step count of a run limited to ``minutes`` (and at most ``step_cap``).

    Call :meth:`start` when the first step begins and :meth:`update` after every step;
    :attr:`planned` is the step count to train, which :meth:`update` returns.
    """

    def __init__(self, minutes: float, step_cap: int | None = None, warmup_steps: int = 20,
                 refresh_every: int = 10) -> None:
        if not minutes > 0:
            raise ValueError(f"max_minutes must be positive, got {minutes}")
        self.seconds = float(minutes) * 60.0
        self.step_cap = step_cap if step_cap is not None else UNMEASURED
        self.warmup_steps, self.refresh_every = warmup_steps, refresh_every
        self.planned = self.step_cap
        self._t0 = self._t_warm = None
        self._step_warm = 0

    def start(self, now: float) -> None:
        self._t0 = now

    @property
    def deadline(self) -> float:
        return self._t0 + self.seconds

    def exclude(self, seconds: float) -> None:
        """Leave ``seconds`` (spent on something else, such as an evaluation during
        training) out of the budget and out of the measured step rate."""
        self._t0 += seconds
        if self._t_warm is not None:
            self._t_warm += seconds

    def update(self, step: int, now: float) -> int:
        """The planned step count after ``step`` steps, at time ``now`` (perf_counter)."""
        left = self.deadline - now
        if left <= 0:
            self.planned = step  # out of time: this was the last step
        elif step == self.warmup_steps:  # first estimate, from the slow first steps
            self._t_warm, self._step_warm = now, step
            self._plan(step, left, (now - self._t0) / step)
        elif step > self.warmup_steps and (step - self._step_warm) % self.refresh_every == 0:
            self._plan(step, left, (now - self._t_warm) / (step - self._step_warm))
        return self.planned

    def _plan(self, step: int, left: float, seconds_per_step: float) -> None:
        more = math.floor(left / max(seconds_per_step, 1e-9))
        self.planned = min(self.step_cap, step + max(1, more))
