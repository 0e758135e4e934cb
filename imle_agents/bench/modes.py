"""Mode coverage from 20 samples: the paper's Figure 1 (top) study, for all three methods.

    imle bench modes [--quick] [--steps 3000] [--seeds 0,1,2] [--methods imle,eps=imle:epsilon=0.1]

A 1-D conditional function with two branches, y = +/-(0.6 + 0.25 sin(3x)), equally
likely for every x, observed at 20 random x only. Each method learns p(y | x) with the
same small MLP generator; we then draw 200 samples at 41 values of x and report:
- modes covered: the share of (x, branch) pairs with at least 5% of the samples within
  0.15 of that branch;
- averaged: the share of samples farther than 0.3 from both branches (between them);
- W1: the 1-Wasserstein distance between generated and true conditional distributions,
  averaged over x.
Plot: the ground truth, the 20 training points and every method's samples.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from gymnasium import spaces

from imle_agents import AGENTS, DiffusionAgent, FlowMatchingAgent, IMLEAgent
from imle_agents.bench.common import (
    add_device_argument,
    machine,
    markdown_table,
    parse_methods,
    write_results,
)
from imle_gym.demos import DemoDataset, Episode

METHODS = {
    "IMLE": (IMLEAgent, {}),
    "Diffusion (DDPM 100)": (DiffusionAgent, {}),
    "Flow (1 step)": (FlowMatchingAgent, {"n_inference_steps": 1}),
    "Flow (10 steps)": (FlowMatchingAgent, {"n_inference_steps": 10}),
}
COMMON = {"backbone": "mlp", "obs_horizon": 1, "pred_horizon": 1, "action_horizon": 1,
          "mlp_hidden": (128, 128), "batch_size": 20, "learning_rate": 1e-3,
          "warmup_steps": 50, "valid_fraction": 0.0, "ema_decay": 0.99}


def branch(x: np.ndarray) -> np.ndarray:
    return 0.6 + 0.25 * np.sin(3 * x)


def training_set(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, n)
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)  # both branches, equally often
    return x, sign * branch(x)


def wasserstein_1d(a: np.ndarray, b: np.ndarray) -> float:
    qs = np.linspace(0.005, 0.995, 100)
    return float(np.mean(np.abs(np.quantile(a, qs) - np.quantile(b, qs))))


def evaluate_samples(xs: np.ndarray, samples: np.ndarray, rng) -> dict:
    covered, averaged, w1 = [], [], []
    for x, ys in zip(xs, samples):
        top, bottom = branch(x), -branch(x)
        covered += [np.mean(np.abs(ys - top) < 0.15) >= 0.05,
                    np.mean(np.abs(ys - bottom) < 0.15) >= 0.05]
        averaged.append(np.mean((np.abs(ys - top) > 0.3) & (np.abs(ys - bottom) > 0.3)))
        truth = np.where(rng.random(2000) < 0.5, top, bottom)
        w1.append(wasserstein_1d(ys, truth))
    return {"modes_covered": float(np.mean(covered)), "averaged": float(np.mean(averaged)),
            "w1": float(np.mean(w1))}


def train_and_sample(cls, config: dict, seed: int, steps: int, device: str,
                     xs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Train one method on the 20-point set of ``seed``; (200 samples at each of ``xs``,
    the training x, the training y)."""
    x_train, y_train = training_set(20, seed)
    episodes = [Episode(np.array([[y]], np.float32), {"x": np.array([[x]], np.float32)},
                        name=f"demo_{i}") for i, (x, y) in enumerate(zip(x_train, y_train))]
    agent = cls("MlpPolicy", observation_space=spaces.Box(-1, 1, (1,), np.float32),
                action_space=spaces.Box(-2, 2, (1,), np.float32), seed=seed,
                device=device, **{**COMMON, **config})
    agent.learn(DemoDataset(episodes), n_steps=steps, progress_bar=True)
    samples = np.stack([agent.sample(np.array([x], np.float32), n=200, seed=i)[:, 0, 0]
                        for i, x in enumerate(xs)])
    return samples, x_train, y_train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    add_device_argument(parser)
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--seeds", default="0", help="comma-separated seeds (each its own "
                        "20-point set and training); the table is their mean")
    parser.add_argument("--methods", default=None, help="instead of the four methods, e.g. "
                        "imle,eps0.1=imle:epsilon=0.1+n_samples=40 (imle_agents/bench/common.py)")
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    steps = args.steps or (1500 if args.quick else 4000)
    seeds = [int(v) for v in args.seeds.split(",")]
    methods = METHODS
    if args.methods:
        methods = {name: (AGENTS[kind], config)
                   for name, (kind, config) in parse_methods(args.methods).items()}
    xs = np.linspace(-1, 1, 41)
    rng = np.random.default_rng(1)
    data = {"machine": machine(), "steps": steps, "n_train": 20, "seeds": seeds,
            "results": {}, "per_seed": {}}
    samples_by_method, first_set = {}, None
    for name, (cls, config) in methods.items():
        per_seed = []
        for seed in seeds:
            samples, x_train, y_train = train_and_sample(cls, config, seed, steps,
                                                         args.device, xs)
            per_seed.append(evaluate_samples(xs, samples, rng))
            if seed == seeds[0]:
                samples_by_method[name], first_set = samples, (x_train, y_train)
        data["per_seed"][name] = per_seed
        data["results"][name] = {k: float(np.mean([r[k] for r in per_seed]))
                                 for k in per_seed[0]}
    rows = [[k, f"{v['modes_covered']:.0%}", f"{v['averaged']:.1%}", f"{v['w1']:.3f}"]
            for k, v in data["results"].items()]
    table = markdown_table(["method", "modes covered", "samples between modes",
                            "W1 to truth"], rows)
    table += (f"\n\n20 training points, {steps} gradient steps each, MLP 128x128 unless "
              "a variant sets mlp_hidden, "
              f"{'seed' if len(seeds) == 1 else 'mean over seeds'} {args.seeds}.")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plot(out / "modes.png", xs, *first_set, samples_by_method)
    write_results(out, "modes", table, data)


def plot(path: Path, xs, x_train, y_train, samples_by_method) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(samples_by_method), figsize=(4 * len(samples_by_method), 3.4),
                             sharey=True, squeeze=False)
    grid = np.linspace(-1, 1, 200)
    for ax, (name, samples) in zip(axes[0], samples_by_method.items()):
        ax.scatter(np.repeat(xs, samples.shape[1]), samples.ravel(), s=1, alpha=0.15,
                   color="tab:blue", label="generated")
        for sign in (1, -1):
            ax.plot(grid, sign * branch(grid), color="k", lw=1, label="truth" if sign > 0 else None)
        ax.scatter(x_train, y_train, color="tab:red", s=14, zorder=3, label="20 samples")
        ax.set_title(name)
        ax.set_xlabel("x (observation)")
        ax.set_ylim(-1.6, 1.6)
    axes[0, 0].set_ylabel("y (action)")
    axes[0, 0].legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
