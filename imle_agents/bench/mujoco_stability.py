"""Random-action stability of imle/UR3BlockPush-v0: MuJoCo warnings and NaN over many episodes.

    python benchmarks/mujoco_stability.py [--episodes 1000] [--steps 350]

MuJoCo resets a diverged simulation silently and only counts a warning, so a test that
watches observations alone can pass on a broken model. This runs random-action episodes
(uniform over the action box, a new target every step: far harsher than any policy) and
reads ``data.warning`` after each, reporting every warning kind that fired.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import mujoco
import numpy as np
from tqdm import tqdm

import imle_gym
from imle_agents.bench.common import machine, markdown_table, write_results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="imle/UR3BlockPush-v0")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=350)
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    env = imle_gym.make(args.env)
    names = [f"warning {i}" for i in range(len(env.unwrapped.data.warning))]
    for name in dir(mujoco.mjtWarning):
        if name.startswith("mjWARN_"):
            names[int(getattr(mujoco.mjtWarning, name))] = name
    totals = np.zeros(len(names), dtype=int)
    bad_episodes, non_finite, steps = 0, 0, 0
    start = time.perf_counter()
    for episode in tqdm(range(args.episodes), desc="random episodes"):
        env.reset(seed=episode)
        env.action_space.seed(episode)
        for _ in range(args.steps):
            obs, _, terminated, _, _ = env.step(env.action_space.sample())
            steps += 1
            non_finite += int(not np.all(np.isfinite(obs)))
            if terminated:
                break
        counts = np.array([w.number for w in env.unwrapped.data.warning])
        totals += counts
        bad_episodes += int(counts.sum() > 0)
    wall = time.perf_counter() - start
    rows = [[n, int(c)] for n, c in zip(names, totals) if c] or [["(none)", 0]]
    table = markdown_table(["MuJoCo warning", "count"], rows)
    table += (f"\n\n{args.env}: {args.episodes} random-action episodes, {steps:,} steps "
              f"({steps / wall:,.0f} steps/s); episodes with a warning: {bad_episodes}; "
              f"non-finite observations: {non_finite}.")
    write_results(Path(args.out), "mujoco_stability", table,
                  {"machine": machine(), "env": args.env, "episodes": args.episodes,
                   "steps": steps, "warnings": dict(zip(names, totals.tolist())),
                   "bad_episodes": bad_episodes, "non_finite": non_finite})


if __name__ == "__main__":
    main()
