"""What temporal consistency changes in a rollout: an IMLE checkpoint scored on the same
test seeds with and without it, and how far the action jumps where one chunk hands over
to the next.

    imle bench consistency results/bench/paper/kitchen_full_imle_seed0.zip --episodes 20

Without consistency every re-plan draws a fresh latent, so a multi-modal policy may
switch modes between chunks (the arm turns from the kettle to the microwave mid-reach);
with it (Algorithm 2) the candidate that best continues the previous plan is executed.
The suite measures both, per setting: the task figures (success, p1..pK where the env
reports tasks), the mean step-to-step change of the action inside a chunk, and the
change at a hand-over between chunks. A hand-over jump well above the in-chunk change is
the mode switching consistency was designed against; where the two are level, there is
nothing for it to smooth.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import imle_gym
from imle_agents.bench.common import markdown_table, write_measured
from imle_agents.common.checkpoint import read_meta
from imle_agents.common.registry import checkpoint_agent_class
from imle_gym.errors import InvalidInput


def rollouts(agent, episodes: int, seed: int = 100000) -> dict:
    """One env, episodes in seed order: task figures and action changes."""
    env = imle_gym.make(agent.env_id, **agent.env_kwargs)
    t_a = agent.config.action_horizon
    inside, handover, successes, done_tasks = [], [], [], []
    try:
        for e in range(episodes):
            obs, _ = env.reset(seed=seed + e)
            agent.reset()
            actions, success, tasks = [], False, []
            for _ in range(env.spec.max_episode_steps or 1000):
                action, _ = agent.predict(obs)
                actions.append(np.asarray(action, np.float64))
                obs, _, terminated, truncated, info = env.step(action)
                success |= bool(info.get("is_success", False))
                tasks = list(info.get("tasks_completed", tasks))
                if terminated or truncated:
                    break
            change = np.linalg.norm(np.diff(np.stack(actions), axis=0), axis=1)
            boundary = np.arange(1, len(change) + 1) % t_a == 0  # step t_a starts a chunk
            inside += change[~boundary].tolist()
            handover += change[boundary].tolist()
            successes.append(success)
            done_tasks.append(len(tasks))
    finally:
        env.close()
    figures = {"success": float(np.mean(successes)),
               "in_chunk_change": float(np.mean(inside)),
               "handover_change": float(np.mean(handover)) if handover else float("nan")}
    if any(done_tasks):
        done = np.array(done_tasks)
        figures.update({f"p{k}": float(np.mean(done >= k)) for k in range(1, done.max() + 1)})
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", help="IMLE checkpoints (agent.zip)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    if args.episodes < 1:
        raise SystemExit(f"--episodes must be at least 1, got {args.episodes}")
    rows, results = [], []
    for path in args.checkpoints:
        meta = read_meta(path)
        if meta.get("agent_class") != "IMLEAgent":
            raise SystemExit(f"{path} holds a {meta.get('agent_class')}: temporal "
                             "consistency is IMLE's inference (pass an IMLE checkpoint)")
        for consistency in (False, True):
            try:
                agent = checkpoint_agent_class(meta).load(path, device="cpu",
                                                          consistency=consistency)
            except InvalidInput as err:
                raise SystemExit(f"{path}: {err}") from None
            print(f"{Path(path).name}: consistency {'on' if consistency else 'off'}, "
                  f"{args.episodes} episodes", flush=True)
            figures = rollouts(agent, args.episodes)
            results.append({"checkpoint": path, "consistency": consistency, **figures})
            tasks = " ".join(f"{k} {v:.0%}" for k, v in figures.items() if k[0] == "p")
            rows.append([Path(path).name, "on" if consistency else "off",
                         f"{figures['success']:.0%}", tasks or "-",
                         f"{figures['in_chunk_change']:.4f}",
                         f"{figures['handover_change']:.4f}"])
    table = markdown_table(["checkpoint", "consistency", "success", "tasks",
                            "action change in a chunk", "at a hand-over"], rows)
    write_measured(Path(args.out), "consistency", table,
                   f"{args.episodes} test episodes (seeds 100000+) each; mean Euclidean "
                   "change of the action between consecutive steps", results)


if __name__ == "__main__":
    main()
