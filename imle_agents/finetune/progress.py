"""The SB3 callback of a fine-tuning run: env-step progress bar, evaluation every
``eval_freq`` env steps, the best and last checkpoints, and the curve.

Every evaluation scores the policy twice: on validation seeds (200000 on), which choose
``best.zip``, and on the test seeds (100000 on), which report it. The chosen
checkpoint's test figure is then an honest estimate; picking the best of many test
evaluations would report the luckiest of them."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from tqdm.auto import tqdm

from imle_agents.finetune.latent import POINT_KEYS, metric_of

TEST_SEED, VALID_SEED = 100000, 200000


def chosen(log: dict) -> dict | None:
    """The evaluation ``best.zip`` holds: the best on the validation seeds (runs from
    before validation was recorded: the best test figure)."""
    metric, points = metric_of(log), log["points"]
    if not points:
        return None
    key = f"valid_{metric}" if all(f"valid_{metric}" in p for p in points) else metric
    return max(points, key=lambda p: p[key])


class EvalEveryEnvSteps(BaseCallback):
    """Counts env steps (``info["env_steps"]`` per chunk, else 1) and evaluates."""

    def __init__(self, agent, method: str, out: Path, log: dict, eval_freq: int,
                 eval_episodes: int, start_steps: int, target_steps: int, wrapper_kwargs: dict,
                 progress_bar: bool, deterministic: bool = True) -> None:
        super().__init__()
        self.agent, self.method, self.out, self.log = agent, method, out, log
        self.eval_freq, self.eval_episodes = eval_freq, eval_episodes
        self.env_steps, self.target = start_steps, target_steps
        self.next_eval = (start_steps // eval_freq + 1) * eval_freq if eval_freq else None
        self.wrapper_kwargs, self.deterministic = wrapper_kwargs, deterministic
        self.bar = tqdm(total=target_steps, initial=start_steps, unit="env step",
                        desc=f"finetune ({method})", disable=not progress_bar)

    def steered(self):
        from imle_agents.finetune.steered import CODEBOOK_METHODS, SteeredAgent

        kw = self.wrapper_kwargs
        codebook = None
        if self.method in CODEBOOK_METHODS:
            from imle_agents.finetune.latent import latent_codebook

            size = int(np.prod(self.agent.ema.averaged.chunk_shape))
            codebook = latent_codebook(kw["n_latents"], size, kw["codebook_seed"])
        return SteeredAgent(self.agent, self.model, self.method, kw["latent_bound"],
                            kw["scale"], codebook=codebook)

    def _on_step(self) -> bool:
        steps = sum(int(i.get("env_steps", 1)) for i in self.locals["infos"])
        self.env_steps += steps
        self.bar.update(steps)
        if self.next_eval is not None and self.env_steps >= self.next_eval:
            self.next_eval += self.eval_freq
            self.evaluate()
        return self.env_steps < self.target

    def evaluate(self) -> None:
        from imle_agents.evaluation import evaluate

        steered = self.steered()
        points, metric = self.log["points"], metric_of(self.log)
        best = max((p.get(f"valid_{metric}", -np.inf) for p in points), default=-np.inf)
        point = {"env_steps": self.env_steps}
        for prefix, seed in (("", TEST_SEED), ("valid_", VALID_SEED)):
            result = evaluate(steered, n_episodes=self.eval_episodes, seed=seed,
                              deterministic=self.deterministic, progress_bar=False)
            point.update({prefix + key: value for key, value in result.as_dict().items()
                          if key in POINT_KEYS})
        points.append(point)
        self.bar.set_postfix({metric: f"{point[metric]:.3f}",
                              "bc": f"{self.log[f'bc_{metric}']:.3f}",
                              "success": f"{point['success_rate']:.0%}"})
        if point[f"valid_{metric}"] > best:  # chosen on validation, reported on test
            steered.save(self.out / "best.zip")
        save_training_state(self.model, self.out)  # before the curve: resume reads both
        self.write()

    def finish(self) -> None:
        if not self.log["points"] or self.log["points"][-1]["env_steps"] != self.env_steps:
            self.evaluate()
        self.steered().save(self.out / "last.zip")
        self.bar.close()

    def write(self) -> None:
        tmp = self.out / "curve.json.tmp"  # renamed into place: a cut run keeps a whole file
        tmp.write_text(json.dumps(self.log, indent=2))
        os.replace(tmp, self.out / "curve.json")
        plot_curve(self.out / "curve.png", self.log, self.method)


def save_training_state(model, out: Path) -> None:
    """The SB3 model (and its replay buffer) in ``out``, where ``--resume`` reads them;
    written at every evaluation, so a run that is cut goes on from its last one."""
    tmp = out / "last_model.tmp.zip"
    model.save(tmp)
    if hasattr(model, "replay_buffer"):
        model.save_replay_buffer(out / "replay_buffer.tmp.pkl")
        os.replace(out / "replay_buffer.tmp.pkl", out / "replay_buffer.pkl")
    os.replace(tmp, out / "last_model.zip")


def plot_curve(path: Path, log: dict, method: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metric = metric_of(log)
    steps = [p["env_steps"] for p in log["points"]]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(steps, [p[metric] for p in log["points"]], "o-", label=f"{method} steering")
    ax.axhline(log[f"bc_{metric}"], color="grey", ls="--", label="behaviour cloning (start)")
    ax.set_xlabel("env steps (primitive steps of the env)")
    ax.set_ylabel(f"{metric.replace('_', ' ')} on the test seeds")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
