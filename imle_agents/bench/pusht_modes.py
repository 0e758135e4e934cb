"""Which way round the T: the paper's Figure 2 study on Push-T, for all three methods.

    imle bench pusht-modes [--quick] [--steps N] [--checkpoint METHOD=agent.zip ...]

The T sits straight below its goal, (256, 380, pi/4), and the agent starts at several
x positions above it. To push the T up, the agent must go round it, left or right; the
shipped demonstrations do both (the expert's first push side is a coin flip per seed).
From every start we roll out each policy ``--rollouts`` times for ``--horizon`` steps
and classify each rollout by the angle the agent winds round the T's centre of gravity:
more than 20 degrees anticlockwise on screen is "left" of the T as seen from above
(the agent passes the T's left end), clockwise is "right", else "undecided". The same
classification of the expert's own rollouts from the same starts (one per demo seed)
gives the demonstrations' split.

Each method is trained for ``--steps`` gradient steps on the shipped demos with the CPU
preset UNet, or loaded from ``--checkpoint``. Output: a table of the left share per
start and method, ``pusht_modes.png`` (trajectories over the scene, and the split per
start against the demos').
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
from imle_agents.common.presets import cpu_preset
from imle_gym.demos.shipped import shipped_demos
from imle_gym.envs.pusht.physics import T_CENTER_OF_GRAVITY, pose_to_world
from imle_gym.experts.pusht_expert import PushTExpert

SHIPPED = shipped_demos("pusht", must_exist=False)
BLOCK_POSE = np.array([256.0, 380.0, np.pi / 4])
START_Y = 60.0
METHODS = {"IMLE": ("imle", {}),
           "Diffusion (DDPM 100)": ("diffusion", {}),
           "Flow (1 step)": ("flow", {"n_inference_steps": 1})}
SIDES = ("left", "right", "undecided")


def classify(trajectory: np.ndarray, min_degrees: float = 20.0) -> str:
    """left / right / undecided from the winding angle of the agent round the T's CoG.

    In image coordinates (y down) a positive ``atan2`` change is clockwise on screen; an
    agent starting above the T and passing its left end turns anticlockwise.
    """
    centre = pose_to_world(T_CENTER_OF_GRAVITY[None], BLOCK_POSE)[0]
    offsets = trajectory - centre
    angles = np.unwrap(np.arctan2(offsets[:, 1], offsets[:, 0]))
    turn = np.degrees(angles[-1] - angles[0])
    return "right" if turn > min_degrees else "left" if turn < -min_degrees else "undecided"


def expert_rollouts(starts: np.ndarray, n: int, horizon: int) -> list[list[np.ndarray]]:
    env, expert = imle_gym.make("imle/PushT-v0"), PushTExpert()
    out = []
    for x in starts:
        trajectories = []
        for seed in range(n):
            obs, _ = env.reset(options={"reset_to_state": [x, START_Y, *BLOCK_POSE]})
            expert.reset(seed=seed)
            path = [obs[:2]]
            for _ in range(horizon):
                obs, *_ = env.step(expert.act(env.unwrapped.get_state()))
                path.append(obs[:2])
            trajectories.append(np.array(path))
        out.append(trajectories)
    return out


def policy_rollouts(agent, starts: np.ndarray, n: int, horizon: int,
                    seed: int) -> list[list[np.ndarray]]:
    """All starts x rollouts stepped together, one batched ``predict`` per step."""
    xs = np.repeat(starts, n)
    envs = [imle_gym.make("imle/PushT-v0") for _ in xs]
    obs = np.stack([env.reset(options={"reset_to_state": [x, START_Y, *BLOCK_POSE]})[0]
                    for env, x in zip(envs, xs)])
    agent.set_random_seed(seed)
    agent.reset()
    paths = [obs[:, :2]]
    for _ in range(horizon):
        actions, _ = agent.predict(obs)
        obs = np.stack([env.step(a)[0] for env, a in zip(envs, actions)])
        paths.append(obs[:, :2])
    paths = np.stack(paths, axis=1)  # (starts * n, horizon + 1, 2)
    return [list(paths[i * n:(i + 1) * n]) for i in range(len(starts))]


def shares(trajectories: list[list[np.ndarray]]) -> list[dict[str, float]]:
    out = []
    for per_start in trajectories:
        labels = [classify(t) for t in per_start]
        out.append({side: labels.count(side) / len(labels) for side in SIDES})
    return out


def get_agent(method: str, checkpoints: dict[str, str], steps: int, seed: int,
              device: str = "cpu"):
    kind, extra = METHODS[method]
    cls = AGENTS[kind]
    if kind in checkpoints:
        return cls.load(checkpoints[kind], device=device), 0.0
    env = imle_gym.make("imle/PushT-v0")
    preset = cpu_preset(cls, reuse_latents=False)  # equal gradient steps: Algorithm 1
    agent = cls("MlpPolicy", env, seed=seed, device=device, **preset, **extra)
    start = time.perf_counter()
    agent.learn(str(SHIPPED), n_steps=steps, progress_bar=True)
    return agent, (time.perf_counter() - start) / 60


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="CPU preset: minutes")
    add_device_argument(parser)
    parser.add_argument("--steps", type=int, default=None,
                        help="gradient steps per method (quick 1500, full 20000)")
    parser.add_argument("--checkpoint", action="append", default=[],
                        metavar="METHOD=PATH", help="use a trained agent (imle, diffusion, flow)")
    parser.add_argument("--starts", type=int, default=None, help="start positions (7 / 11)")
    parser.add_argument("--rollouts", type=int, default=None, help="per start (10 / 20)")
    parser.add_argument("--horizon", type=int, default=40, help="steps per rollout")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    steps = args.steps or (1500 if args.quick else 20000)
    n_starts = args.starts or (7 if args.quick else 11)
    n_rollouts = args.rollouts or (10 if args.quick else 20)
    checkpoints = dict(c.split("=", 1) for c in args.checkpoint)
    unknown = set(checkpoints) - {k for k, _ in METHODS.values()}
    if unknown:
        parser.error(f"--checkpoint names unknown methods {sorted(unknown)}; use imle, "
                     "diffusion or flow")
    starts = np.linspace(136, 376, n_starts)
    t0 = time.perf_counter()
    runs = {"demos (expert)": expert_rollouts(starts, n_rollouts, args.horizon)}
    data = {"machine": machine(), "steps": steps, "starts_x": starts.tolist(),
            "start_y": START_Y, "block_pose": BLOCK_POSE.tolist(), "rollouts": n_rollouts,
            "horizon": args.horizon, "seed": args.seed, "checkpoints": checkpoints,
            "train_minutes": {}, "results": {}}
    for method in METHODS:
        agent, minutes = get_agent(method, checkpoints, steps, args.seed, args.device)
        data["train_minutes"][method] = minutes
        runs[method] = policy_rollouts(agent, starts, n_rollouts, args.horizon, args.seed)
    header = ["start x"] + [f"{name}: left / right / undecided" for name in runs]
    split = {name: shares(trajs) for name, trajs in runs.items()}
    rows = [[f"{x:.0f}"] + [" / ".join(f"{split[name][i][s]:.0%}" for s in SIDES)
                            for name in runs] for i, x in enumerate(starts)]
    total = {name: {s: float(np.mean([p[s] for p in per])) for s in SIDES}
             for name, per in split.items()}
    rows.append(["all"] + [" / ".join(f"{total[name][s]:.0%}" for s in SIDES) for name in runs])
    data["results"] = {"per_start": split, "overall": total}
    data["wall_minutes"] = (time.perf_counter() - t0) / 60
    table = markdown_table(header, rows)
    table += (f"\n\nBlock at {BLOCK_POSE.round(2).tolist()}, agent starts at y = {START_Y:g}; "
              f"{n_rollouts} rollouts of {args.horizon} steps per start; policies "
              f"{'from checkpoints ' + str(checkpoints) if checkpoints else ''}trained "
              f"{steps} steps on the shipped demos (CPU preset UNet), seed {args.seed}; "
              f"{data['wall_minutes']:.1f} min in all.")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plot(out / "pusht_modes.png", starts, runs, split)
    write_results(out, "pusht_modes", table, data)


def plot(path: Path, starts: np.ndarray, runs: dict, split: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env = imle_gym.make("imle/PushT-v0", render_mode="rgb_array", render_size=512)
    env.reset(options={"reset_to_state": [starts[0], START_Y, *BLOCK_POSE]})
    scene = env.render()
    colours = {"left": "tab:blue", "right": "tab:orange", "undecided": "0.5"}
    fig, axes = plt.subplots(1, len(runs) + 1, figsize=(3.6 * (len(runs) + 1), 3.8))
    for ax, (name, per_start) in zip(axes, runs.items()):
        ax.imshow(scene, extent=(0, 512, 512, 0), alpha=0.6)
        for trajectories in per_start:
            for t in trajectories:
                ax.plot(t[:, 0], t[:, 1], color=colours[classify(t)], lw=0.8, alpha=0.6)
        ax.plot(starts, np.full_like(starts, START_Y), "k.", ms=5)
        ax.set_title(name, fontsize=10)
        ax.set_xlim(0, 512)
        ax.set_ylim(512, 0)
        ax.set_xticks([])
        ax.set_yticks([])
    ax = axes[-1]
    for name, per in split.items():
        style = "k--" if name.startswith("demos") else "-o"
        ax.plot(starts, [p["left"] for p in per], style, label=name, ms=3)
    finish_plot(fig, ax, path, "start x", "share going left", (-0.05, 1.05), 7, 100)


if __name__ == "__main__":
    main()
