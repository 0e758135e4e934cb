"""Score against dataset size on Push-T: the paper's Table (max / mean of last 3) and Figure 5.

    imle bench sample-efficiency [--quick] [--sizes 20,100,200] [--seeds 0,1,2] [--steps N]

Every method (IMLE, Diffusion with DDPM-100, one-step Flow Matching) trains on random
subsets of the shipped 200 expert demos with the same CPU-preset UNet and the same
number of gradient steps, and is scored every ``--eval-every`` steps on the same
evaluation seeds (100000 on; score = mean over episodes of the episode's best reward).
Per method and size we report the best evaluation ("max") and the mean of the last three
("last-3"), averaged over training seeds, and the smallest fraction of the data at which
the max score reaches ``--target`` (linear interpolation between measured sizes).

Presets: ``--quick`` (this CPU, under an hour): sizes 20 / 100 / 200, one seed, 1,500
steps, evaluated at 500 / 1,000 / 1,500 on 20 episodes. Full (a GPU, hours): sizes
20, 40, ..., 200 (10%..100%), seeds 0, 1, 2, 20,000 steps evaluated every 2,000 on 50.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import imle_gym
from imle_agents import AGENTS
from imle_agents.bench.common import (
    add_device_argument,
    finish_plot,
    machine,
    markdown_table,
    write_results,
)
from imle_agents.common.callbacks import EvalCallback
from imle_agents.common.presets import cpu_preset
from imle_gym import demos as demo_store
from imle_gym.demos.shipped import shipped_demos

SHIPPED = shipped_demos("pusht", must_exist=False)
METHODS = {"IMLE": "imle", "Diffusion (DDPM 100)": "diffusion", "Flow (1 step)": "flow"}
QUICK = {"sizes": [20, 100, 200], "seeds": [0], "steps": 1500, "eval_every": 500,
         "episodes": 20}
FULL = {"sizes": list(range(20, 201, 20)), "seeds": [0, 1, 2], "steps": 20000,
        "eval_every": 2000, "episodes": 50}


def train_and_score(kind: str, demos, seed: int, steps: int, eval_every: int,
                    episodes: int, device: str = "cpu") -> list[tuple[int, float, float]]:
    env = imle_gym.make(demos.env_id, **demos.env_kwargs)
    agent = AGENTS[kind]("MlpPolicy", env, seed=seed, device=device,
                         **cpu_preset(AGENTS[kind], reuse_latents=False))
    scores = EvalCallback(demos.env_id, eval_every, episodes, env_kwargs=demos.env_kwargs,
                          n_envs=episodes)
    agent.learn(demos, n_steps=steps, callback=scores, progress_bar=True)
    return scores.history


def fraction_reaching(fractions: list[float], scores: list[float], target: float) -> float | None:
    """The first fraction where the score curve crosses ``target`` (None: never)."""
    for i, (f, s) in enumerate(zip(fractions, scores)):
        if s >= target:
            if i == 0:
                return f
            f0, s0 = fractions[i - 1], scores[i - 1]
            return f0 + (target - s0) / (s - s0) * (f - f0)
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="this CPU: under an hour")
    add_device_argument(parser)
    parser.add_argument("--sizes", help="comma-separated numbers of demos")
    parser.add_argument("--seeds", help="comma-separated training seeds")
    parser.add_argument("--steps", type=int, help="gradient steps per run")
    parser.add_argument("--eval-every", type=int, help="gradient steps between evaluations")
    parser.add_argument("--episodes", type=int, help="evaluation episodes")
    parser.add_argument("--methods", default=",".join(METHODS.values()),
                        help="comma-separated: imle, diffusion, flow")
    parser.add_argument("--target", type=float, default=0.5)
    parser.add_argument("--demos", default=str(SHIPPED))
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    cfg = dict(QUICK if args.quick else FULL)
    for key in ("sizes", "seeds"):
        if getattr(args, key):
            cfg[key] = [int(v) for v in getattr(args, key).split(",")]
    for key in ("steps", "eval_every", "episodes"):
        if getattr(args, key) is not None:
            cfg[key] = getattr(args, key)
    kinds = args.methods.split(",")
    methods = {name: kind for name, kind in METHODS.items() if kind in kinds}
    if len(methods) != len(kinds):
        parser.error(f"--methods takes imle, diffusion, flow; got {args.methods!r}")
    demos = demo_store.load(args.demos)
    if max(cfg["sizes"]) > len(demos):
        parser.error(f"{args.demos} holds {len(demos)} demos; --sizes asks for {cfg['sizes']}")
    t0 = time.perf_counter()
    runs: dict[str, dict[int, list]] = {name: {} for name in methods}
    for size in cfg["sizes"]:
        for name, kind in methods.items():
            runs[name][size] = []
            for seed in cfg["seeds"]:
                subset = demos.subset(size, seed=seed)
                print(f"\n{name}: {size} demos, seed {seed}")
                runs[name][size].append(train_and_score(kind, subset, seed, cfg["steps"],
                                                        cfg["eval_every"], cfg["episodes"],
                                                        args.device))
    summary = summarise(runs, cfg["sizes"], len(demos), args.target)
    data = {"machine": machine(), "settings": cfg, "demos": args.demos, "target": args.target,
            "runs": {n: {str(s): h for s, h in per.items()} for n, per in runs.items()},
            "summary": summary, "wall_minutes": (time.perf_counter() - t0) / 60}
    rows = []
    for size in cfg["sizes"]:
        row = [f"{size} ({size / len(demos):.0%})"]
        for name in methods:
            cell = summary[name]["per_size"][str(size)]
            row.append(f"{cell['max']:.3f} / {cell['last3']:.3f}")
        rows.append(row)
    rows.append([f"data for score {args.target:g}"] + [
        "not reached" if summary[n]["fraction_to_target"] is None
        else f"{summary[n]['fraction_to_target']:.0%}" for n in methods])
    table = markdown_table(["demos"] + [f"{n}: max / last-3" for n in methods], rows)
    table += (f"\n\nPush-T state obs, CPU-preset UNet, {cfg['steps']} gradient steps, "
              f"evaluated every {cfg['eval_every']} on {cfg['episodes']} episodes (seeds "
              f"100000+); training seeds {cfg['seeds']}; {data['wall_minutes']:.0f} min in all.")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plot(out / "sample_efficiency.png", summary, cfg["sizes"], len(demos), args.target)
    write_results(out, "sample_efficiency", table, data)


def summarise(runs: dict, sizes: list[int], n_total: int, target: float) -> dict:
    summary = {}
    for name, per_size in runs.items():
        cells = {}
        for size in sizes:
            histories = per_size[size]
            maxes = [max(s for _, s, _ in h) for h in histories]
            last3 = [float(np.mean([s for _, s, _ in h[-3:]])) for h in histories]
            cells[str(size)] = {"max": float(np.mean(maxes)), "last3": float(np.mean(last3)),
                                "max_std": float(np.std(maxes))}
        fractions = [s / n_total for s in sizes]
        curve = [cells[str(s)]["max"] for s in sizes]
        summary[name] = {"per_size": cells,
                         "fraction_to_target": fraction_reaching(fractions, curve, target)}
    return summary


def plot(path: Path, summary: dict, sizes: list[int], n_total: int, target: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fractions = np.array(sizes) / n_total
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for name, s in summary.items():
        cells = [s["per_size"][str(size)] for size in sizes]
        means = np.array([c["max"] for c in cells])
        stds = np.array([c["max_std"] for c in cells])
        ax.plot(fractions, means, "-o", ms=4, label=name)
        ax.fill_between(fractions, means - stds, means + stds, alpha=0.2)
    ax.axhline(target, color="k", lw=0.8, ls="--")
    finish_plot(fig, ax, path, f"fraction of the {n_total} demos", "max evaluation score",
                (0, 1), 8, 120)


if __name__ == "__main__":
    main()
