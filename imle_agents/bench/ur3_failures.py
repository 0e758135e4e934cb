"""How a UR3 block-push agent's test episodes end: both blocks placed, one, or none, and
for the episodes that place none, whether a block was pushed and left short of its goal.

    imle bench ur3-failures CKPT [CKPT ...] [--episodes 30]

Behaviour cloning fails where the policy drifts into states its demos never visit. On
UR3 the telling case is a push that loses its block: the block stops short of its goal
while the tip goes on into the goal row (``y > GOAL_ROW``) with no block there. Counting
those episodes says whether the demos lack recoveries (what ``imle collect
--action-noise`` adds: docs/datasets.md) rather than, say, the policy choosing no block.

Each episode runs in ``imle/UR3BlockPush-v0`` (state observations) from test seed
100000 + i, with the agent's own sampling (what ``imle eval`` scores).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import imle_gym
from imle_agents.bench.common import (
    load_state_agent,
    markdown_table,
    play_each,
    write_episodes_measured,
)
from imle_gym.envs.ur3.env import GOAL_RADIUS, GOALS

ENV_ID = "imle/UR3BlockPush-v0"
SEED0 = 100_000
PUSHED = 0.05  # metres a block moved: it was pushed
GOAL_ROW = 0.30  # metres: y beyond which the tip is among the goals


def episode_outcome(agent, env, seed: int) -> dict:
    """One episode's goals, how far each block moved, its final distance to the nearest
    goal, and where the tip ended."""
    obs, _ = env.reset(seed=seed)
    agent.reset()
    start, goals, done = obs[2:6].reshape(2, 2).copy(), 0.0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(agent.predict(obs)[0])
        goals, done = goals + reward, terminated or truncated
    blocks = obs[2:6].reshape(2, 2)
    to_goal = np.linalg.norm(blocks[:, None] - GOALS[None], axis=-1).min(axis=1)
    return {"seed": seed, "goals": int(goals), "moved": np.linalg.norm(blocks - start, axis=1),
            "to_goal": to_goal, "tip": obs[:2].copy()}


def load_ur3_agent(checkpoint: str):
    return load_state_agent(checkpoint, ENV_ID, "UR3 state agents")


def classify(outcomes: list[dict]) -> dict:
    """Counts of the outcome classes the table shows."""
    none = [o for o in outcomes if o["goals"] == 0]
    short = [o for o in none
             if np.any((o["moved"] > PUSHED) & (o["to_goal"] > GOAL_RADIUS))]
    return {"episodes": len(outcomes),
            "both": sum(o["goals"] == 2 for o in outcomes),
            "one": sum(o["goals"] == 1 for o in outcomes),
            "none": len(none),
            "none_pushed_short": len(short),
            "none_tip_in_goal_row": sum(o["tip"][1] > GOAL_ROW for o in none),
            "none_untouched": sum(bool(np.all(o["moved"] < 0.01)) for o in none)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", help="UR3 agent checkpoints (agent.zip)")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    agents = [(path, load_ur3_agent(path)) for path in args.checkpoints]  # refuse first
    env = imle_gym.make(ENV_ID)
    try:
        played, interrupted = play_each(
            agents, lambda agent, i: episode_outcome(agent, env, SEED0 + i), args.episodes,
            "ur3-failures")
    finally:
        env.close()
    results = [{"checkpoint": path, **classify(outcomes),
                "per_episode": [{k: np.asarray(v).round(4).tolist() for k, v in o.items()}
                                for o in outcomes]} for path, _, outcomes in played]
    rows = [[r["checkpoint"], f"{r['both']} / {r['one']} / {r['none']}",
             r["none_pushed_short"], r["none_tip_in_goal_row"], r["none_untouched"]]
            for r in results]
    table = markdown_table(["checkpoint", "episodes with 2 / 1 / 0 goals",
                            "0 goals: a block pushed > 5 cm, left short",
                            "0 goals: tip ends in the goal row", "0 goals: no block moved"],
                           rows)
    write_episodes_measured(Path(args.out), "ur3_failures", table, results, args.episodes,
                            interrupted, SEED0)


if __name__ == "__main__":
    main()
