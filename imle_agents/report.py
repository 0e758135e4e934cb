"""Reports of a trained agent on disk: metrics JSON, markdown summary, plots, video.

Also the main job behind ``imle demo``: train ``IMLEAgent`` on the shipped Push-T expert
demos for a wall-clock budget, evaluate it on the 50 test seeds, and write the report.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import imageio
import numpy as np

from imle_agents.evaluation import EvalResult, evaluate
from imle_gym.files import write_text_atomically


def write_video(path: Path, clips: list[list[np.ndarray]], fps: int = 10) -> Path:
    """Tile up to four episodes side by side into one mp4 (short ones hold their end)."""
    clips = clips[:4]
    length = max(len(c) for c in clips)
    frames = []
    for t in range(length):
        tiles = [c[min(t, len(c) - 1)] for c in clips]
        frames.append(np.concatenate(tiles, axis=1))
    imageio.mimsave(path, frames, fps=fps, macro_block_size=1)
    return path


def plot_training(path: Path, logs: list[dict], loss_name: str = "training loss") -> Path:
    """Train (and validation) loss against gradient step; ``loss_name`` labels the axis
    (an agent's ``loss_name``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [r["step"] for r in logs]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(steps, [r["loss"] for r in logs], label="train loss")
    if any("valid_loss" in r for r in logs):
        ax.plot(steps, [r.get("valid_loss", np.nan) for r in logs], label="validation loss")
    ax.set_xlabel("gradient step")
    ax.set_ylabel(loss_name)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_pusht_modes(path: Path, agent, seeds=(100000, 100001, 100002, 100003),
                     n_samples: int = 32) -> Path:
    """Sampled action chunks drawn over the Push-T scene at a few test start states."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import imle_gym

    env = imle_gym.make("imle/PushT-v0", render_mode="rgb_array", render_size=512,
                        **{k: v for k, v in agent.env_kwargs.items() if k != "render_mode"})
    fig, axes = plt.subplots(1, len(seeds), figsize=(4 * len(seeds), 4))
    for ax, seed in zip(np.atleast_1d(axes), seeds):
        obs, _ = env.reset(seed=seed)
        chunks = agent.sample(obs, n=n_samples, seed=seed)
        ax.imshow(env.render(), extent=(0, 512, 512, 0))
        colours = plt.cm.viridis(np.linspace(0, 1, len(chunks)))
        for chunk, colour in zip(chunks, colours):
            ax.plot(chunk[:, 0], chunk[:, 1], color=colour, alpha=0.7, lw=1.2)
            ax.plot(chunk[-1, 0], chunk[-1, 1], "o", color=colour, ms=2.5)
        ax.set_title(f"seed {seed}: {n_samples} sampled chunks")
        ax.set_xlim(0, 512)
        ax.set_ylim(512, 0)
        ax.set_xticks([])
        ax.set_yticks([])
    env.close()
    fig.tight_layout()
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path


def write_report(out: Path, agent, results: dict[str, EvalResult], extra: dict) -> dict:
    """metrics.json and summary.md for evaluation results keyed by setting name."""
    import imle_agents

    metrics = {
        "agent": type(agent).__name__, "env": agent.env_id, "num_steps": agent.num_steps,
        "n_parameters": agent.n_parameters, "config": agent.config.to_dict(),
        "evaluations": {k: r.as_dict() for k, r in results.items()},
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "python": platform.python_version()},
        "library_version": imle_agents.__version__, **extra,
    }
    write_text_atomically(out / "metrics.json", json.dumps(metrics, indent=2, default=str))
    rows = "\n".join(f"| {k} | {r.score:.3f} | {r.success_rate:.0%} | {len(r.scores)} |"
                     for k, r in results.items())
    summary = f"""# {type(agent).__name__} on {agent.env_id}

Trained {agent.num_steps} gradient steps ({extra.get('train_minutes', 0):.1f} min) on
{extra.get('demos', '?')}; {agent.n_parameters / 1e6:.2f} M parameters.

| setting | score (mean max reward) | success | episodes |
|---|---|---|---|
{rows}

Files: `metrics.json`, `training_curve.png`, `modes.png` (sampled chunks over the scene),
`rollouts.mp4` (the first evaluation episodes), `agent.zip` (the checkpoint).
"""
    write_text_atomically(out / "summary.md", summary)
    return metrics


def print_table(results: dict[str, EvalResult]) -> None:
    width = max(len(k) for k in results)
    print(f"\n{'setting':<{width}}  score   success  episodes")
    for key, r in results.items():
        line = f"{key:<{width}}  {r.score:.3f}   {r.success_rate:>6.0%}  {len(r.scores):>8}"
        if r.tasks is not None:  # multi-task envs: the field's p1..pK and the orders done
            reached = "  ".join(f"{k} {v:.0%}" for k, v in r.tasks_reached().items())
            line += f"  {reached}  distinct orders {len(r.task_orders())}"
        print(line)


def _save_training(out: Path, agent, minutes_done: float) -> None:
    """``agent.zip`` and ``training.json`` (the minutes trained so far, which
    ``imle demo --resume`` goes on from)."""
    agent.save(out / "agent.zip")
    write_text_atomically(out / "training.json", json.dumps(
        {"train_minutes": minutes_done, "num_steps": agent.num_steps}, indent=2))


def _minutes_trained(record: Path, minutes: float) -> float:
    """The minutes ``record`` (an interrupted run's ``training.json``) says were trained;
    without one, the agent counts as trained for the whole budget (evaluate only)."""
    from imle_gym.errors import InvalidInput

    if not record.exists():
        return minutes
    try:
        return float(json.loads(record.read_text())["train_minutes"])
    except (ValueError, KeyError, TypeError) as err:
        raise InvalidInput(f"--resume: {record} is not a training record ({err}); delete it "
                           "to evaluate agent.zip as it is, or --overwrite to train anew") from None


def main_job(out: str | Path, demos_path: str | Path | None, minutes: float = 11.0,
             episodes: int = 50, seed: int = 0, resume: bool = False,
             overwrite: bool = False) -> dict:
    """Train IMLEAgent on Push-T demos for ``minutes``, evaluate, and report to ``out``.

    ``out/agent.zip`` of an earlier run is refused unless ``overwrite`` (train again) or
    ``resume``: go on from it to ``minutes`` of training in all (what ``training.json``
    says it has), then evaluate and report. Ctrl-C or ``kill`` while training saves the
    agent where it stopped and raises :class:`KeyboardInterrupt` for the caller to say
    how to go on.
    """
    import imle_gym
    from imle_agents import IMLEAgent
    from imle_agents.common.presets import cpu_preset
    from imle_agents.train_cli import terminate_as_interrupt
    from imle_gym import demos as demo_store
    from imle_gym.errors import InvalidInput, refuse_to_overwrite

    out = Path(out)
    checkpoint = out / "agent.zip"
    if resume and not checkpoint.exists():
        raise InvalidInput(f"--resume: {checkpoint} is not there; run without --resume to "
                           "train from the start")
    if not resume:
        refuse_to_overwrite(checkpoint, overwrite, ", or --resume to go on from it")
        (out / "training.json").unlink(missing_ok=True)  # the old run's, being replaced
    out.mkdir(parents=True, exist_ok=True)
    if demos_path is None or not Path(demos_path).exists():
        from imle_gym.experts.collect import collect

        demos_path = out / "pusht_expert_200.hdf5"
        print(f"no shipped demos found: generating 200 with the scripted expert -> {demos_path}")
        if not demos_path.exists():
            demo_store.save(demos_path, collect("imle/PushT-v0", 200, seed=0),
                            env_id="imle/PushT-v0", env_kwargs={"obs_type": "state"})
    demos = demo_store.load(demos_path)
    if resume:
        agent = IMLEAgent.load(checkpoint)
        if agent.env_id != demos.env_id:
            raise InvalidInput(f"--resume: {checkpoint} was trained in {agent.env_id}, the "
                               f"demos are of {demos.env_id}: pass its own --demos, or "
                               "--overwrite to train anew")
        done = _minutes_trained(out / "training.json", minutes)
    else:
        env = imle_gym.make(demos.env_id, **demos.env_kwargs)
        agent, done = IMLEAgent("MlpPolicy", env, seed=seed, **cpu_preset(IMLEAgent)), 0.0
    cfg = agent.config
    precision = "bf16 candidates" if cfg.candidate_autocast else "float32"
    left = minutes - done
    if left > 1e-3:
        print(f"training IMLEAgent ({agent.n_parameters / 1e6:.1f} M parameters, {precision}, "
              f"m = {cfg.n_samples} candidates) for {left:.3g} min"
              + (f" (of {minutes:g}; {done:.3g} done, step {agent.num_steps})" if done else "")
              + f" on {len(demos)} demos ({demos.num_steps} steps)")
        start = time.perf_counter()
        try:
            with terminate_as_interrupt():
                agent.learn(demos, max_minutes=left, progress_bar=True, log_interval=100)
        finally:  # finished or interrupted, what was trained is kept
            done += (time.perf_counter() - start) / 60
            if agent.num_steps:
                _save_training(out, agent, done)
    else:
        print(f"{checkpoint}: trained {done:.3g} of {minutes:g} min already; evaluating")
    results = {"plain": evaluate(agent, n_episodes=episodes, record_episodes=4)}
    agent.config.consistency = True
    results["consistency"] = evaluate(agent, n_episodes=episodes)
    agent.config.consistency = False
    write_video(out / "rollouts.mp4", results["plain"].frames)
    plot_training(out / "training_curve.png", agent.logs, agent.loss_name)
    plot_pusht_modes(out / "modes.png", agent)
    metrics = write_report(out, agent, results, {"train_minutes": done,
                                                 "demos": str(demos_path)})
    print_table(results)
    print(f"\nreport written to {out}/ (summary.md, metrics.json, rollouts.mp4, modes.png, "
          "training_curve.png, agent.zip)")
    return metrics
