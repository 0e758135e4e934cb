"""Where a Kitchen episode's 280 steps go, for the scripted expert and for agents: the
step at which each task counts, the steps between tasks, the longest stretch without
one, and how often the arm's action sits at the action bound.

    imle bench kitchen-pace [CKPT ...] [--expert] [--episodes 10]

A Kitchen policy that does three of the four tasks and runs out of time fails for one of
two reasons: it moves more slowly than its demos (then a faster expert would give it
slack), or it loses whole stretches of the episode hesitating between tasks (then the
demos' pace is not the lever). The expert's own actions answer the first: an arm
action at the bound (|a| = 1, the joint's top speed) cannot be made faster. Comparing
the gaps between tasks of an agent with the expert's answers the second.

Each episode runs in ``imle/Kitchen-v0`` (state observations, the four default tasks)
from test seed 100000 + i; agents act with their own sampling (what ``imle eval``
scores), the expert reads the simulator as it does when it records demos.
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
from imle_gym.envs.kitchen.env import ARM_JOINTS

ENV_ID = "imle/Kitchen-v0"
SEED0 = 100_000
AT_BOUND = 0.99  # |a| of an arm joint counted as at the action bound


class ExpertActor:
    """The scripted expert behind the calls an agent's episode makes."""

    name = "scripted expert"

    def __init__(self) -> None:
        from imle_gym.experts import make_expert

        self.expert = make_expert(ENV_ID)

    def start(self, env, seed: int) -> None:
        self.expert.reset(seed=seed)
        self.sim = env.unwrapped
        self.phases: list[str] = []

    def act(self, obs) -> np.ndarray:
        action = np.asarray(self.expert.act(self.sim.expert_state()), np.float32)
        self.phases.append(self.phase())
        return action

    def phase(self) -> str:
        """What the step just planned was for: a task, a joint-space move between the
        IK's families of arm postures, or backing away from a task done."""
        expert = self.expert
        if expert.plan and expert.plan[0].joints is not None:
            return "joint-space move"
        if expert._finishing:
            return "backing away"
        return expert.task or "holding"


class AgentActor:
    """A trained agent, with the sampling its evaluation uses."""

    def __init__(self, checkpoint: str) -> None:
        self.name = checkpoint
        self.agent = load_state_agent(checkpoint, ENV_ID, "Kitchen state agents")

    def start(self, env, seed: int) -> None:
        self.agent.reset()

    def act(self, obs) -> np.ndarray:
        return self.agent.predict(obs)[0]


def episode_pace(actor, env, seed: int) -> dict:
    """One episode: its length, each task's step in the order done, and per step the
    largest |arm action| (after the env's clipping to the bound)."""
    obs, _ = env.reset(seed=seed)
    actor.start(env, seed)
    done_at: dict[str, int] = {}
    peaks, steps, finished = [], 0, False
    while True:
        action = actor.act(obs)
        peaks.append(float(np.abs(np.clip(action[:ARM_JOINTS], -1.0, 1.0)).max()))
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        for task in info.get("tasks_completed", []):
            done_at.setdefault(task, steps)
        if terminated or truncated:
            finished = bool(info.get("is_success", False))
            break
    return {"seed": seed, "length": steps, "finished": finished, "done_at": done_at,
            "peaks": np.asarray(peaks), "phases": list(getattr(actor, "phases", []))}


def phase_table(episodes: list[dict]) -> dict:
    """The expert's steps per episode and share of them at the bound, phase by phase."""
    peaks = np.concatenate([e["peaks"] for e in episodes])
    phases = np.array([p for e in episodes for p in e["phases"]])
    return {str(name): {"steps_per_episode": float(np.sum(phases == name) / len(episodes)),
                        "at_bound": float(np.mean(peaks[phases == name] > AT_BOUND))}
            for name in sorted(set(phases.tolist()))}


def summarize(episodes: list[dict]) -> dict:
    """The table's figures: p1..p4, the finished episodes' median length, the median
    steps to the first task and between later ones, the median longest stretch without
    a task (the episode's end counts as one), and the arm action at its bound."""
    ends = [sorted(e["done_at"].values()) for e in episodes]
    gaps = [b - a for marks in ends for a, b in zip(marks, marks[1:])]
    stalls = [int(np.diff([0, *marks, e["length"]]).max()) for marks, e in zip(ends, episodes)]
    peaks = np.concatenate([e["peaks"] for e in episodes])
    lengths = [e["length"] for e in episodes if e["finished"]]
    return {"episodes": len(episodes),
            "p": [float(np.mean([len(m) >= k for m in ends])) for k in range(1, 5)],
            "median_length_finished": float(np.median(lengths)) if lengths else None,
            "median_first_task": float(np.median([m[0] for m in ends if m])) if any(ends)
            else None,
            "median_between_tasks": float(np.median(gaps)) if gaps else None,
            "median_longest_stretch": float(np.median(stalls)),
            "at_bound": float(np.mean(peaks > AT_BOUND)),
            "mean_peak": float(peaks.mean())}


def fmt(value, digits: int = 0) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="*", help="Kitchen agent checkpoints (agent.zip)")
    parser.add_argument("--expert", action="store_true", help="measure the scripted expert too")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    if not args.checkpoints and not args.expert:
        raise SystemExit("kitchen-pace: name agent checkpoints, --expert, or both")
    if args.episodes < 1:
        raise SystemExit(f"--episodes must be at least 1, got {args.episodes}")
    actors = ([ExpertActor()] if args.expert else []) + [AgentActor(c) for c in args.checkpoints]
    env = imle_gym.make(ENV_ID)
    try:
        played, interrupted = play_each(
            [(actor.name, actor) for actor in actors],
            lambda actor, i: episode_pace(actor, env, SEED0 + i), args.episodes, "kitchen-pace")
    finally:
        env.close()
    results = [{"actor": name, **summarize(episodes),
                "phases": phase_table(episodes) if isinstance(actor, ExpertActor) else None,
                "per_episode": [{"seed": e["seed"], "length": e["length"],
                                 "done_at": e["done_at"]} for e in episodes]}
               for name, actor, episodes in played]
    rows = [[r["actor"], " / ".join(f"{p:.0%}" for p in r["p"]),
             fmt(r["median_length_finished"]), fmt(r["median_first_task"]),
             fmt(r["median_between_tasks"]), fmt(r["median_longest_stretch"]),
             f"{r['at_bound']:.0%}", f"{r['mean_peak']:.2f}"] for r in results]
    table = markdown_table(["actor", "p1 / p2 / p3 / p4", "median length (all four done)",
                            "steps to the first task", "steps between tasks",
                            "longest stretch without a task", "steps with an arm action "
                            "at the bound", "mean of the largest arm action (absolute)"], rows)
    for r in results:
        if r["phases"]:
            table += "\n\nThe expert, phase by phase:\n\n" + markdown_table(
                ["phase", "steps an episode", "steps with an arm action at the bound"],
                [[name, f"{v['steps_per_episode']:.1f}", f"{v['at_bound']:.0%}"]
                 for name, v in r["phases"].items()])
    write_episodes_measured(Path(args.out), "kitchen_pace", table, results, args.episodes,
                            interrupted, SEED0, " (medians)")


if __name__ == "__main__":
    main()
