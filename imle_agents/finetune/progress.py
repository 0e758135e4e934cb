"""The SB3 callback of a fine-tuning run: env-step progress bar, evaluation every
``eval_freq`` env steps, the best and last checkpoints, and the curve.

Every evaluation scores the policy twice: on validation seeds (200000 on), which choose
``best.zip``, and on the test seeds (100000 on), which report it. The chosen
checkpoint's test figure is then an honest estimate; picking the best of many test
evaluations would report the luckiest of them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from tqdm.auto import tqdm

from imle_agents.finetune.latent import POINT_KEYS, metric_of
from imle_gym.files import write_text_atomically, written_atomically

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

    def __init__(self, agent, config, out: Path, log: dict, start_steps: int,
                 progress_bar: bool) -> None:
        super().__init__()
        self.agent, self.config, self.out, self.log = agent, config, out, log
        self.method = config.method
        self.eval_freq, self.eval_episodes = config.eval_freq, config.eval_episodes
        self.env_steps, self.target = start_steps, config.env_steps
        self.next_eval = ((start_steps // self.eval_freq + 1) * self.eval_freq
                          if self.eval_freq else None)
        self.deterministic = config.eval_deterministic
        self.bar = tqdm(total=self.target, initial=start_steps, unit="env step",
                        desc=f"finetune ({self.method})", disable=not progress_bar)

    def steered(self):
        from imle_agents.finetune import methods
        from imle_agents.finetune.steered import SteeredAgent

        c = self.config
        codebook = None
        if methods.get(c.method).uses_codebook:
            from imle_agents.finetune.latent import latent_codebook

            size = int(np.prod(self.agent.ema.averaged.chunk_shape))
            codebook = latent_codebook(c.n_latents, size, c.codebook_seed)
        return SteeredAgent(self.agent, self.model, c.method, c.latent_bound, c.scale,
                            c.ddim_steps, codebook=codebook)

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
        write_text_atomically(self.out / "curve.json", json.dumps(self.log, indent=2))
        plot_curve(self.out / "curve.png", self.log, self.method)


def save_training_state(model, out: Path) -> None:
    """The SB3 model (and its replay buffer) in ``out``, where ``--resume`` reads them;
    written at every evaluation, so a run that is cut goes on from its last one."""
    with written_atomically(out / "last_model.zip") as model_tmp:
        model.save(model_tmp)
        if hasattr(model, "replay_buffer"):
            with written_atomically(out / "replay_buffer.pkl") as buffer_tmp:
                model.save_replay_buffer(buffer_tmp)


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
