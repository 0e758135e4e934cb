"""How far a ToolHang agent's test episodes get: frame lifted, frame stood in its mount,
wrench lifted, wrench hung (success).

    imle bench toolhang-stages CKPT [CKPT ...] [--episodes 20]

ToolHang is two high-precision insertions in a row, and success alone does not say which
of them an agent misses: a policy at 5% may stand the frame in most episodes and never
hang the wrench, or never stand the frame at all. This suite records, per episode,
whether each stage was reached at some step:

- frame lifted: the frame's body rose more than 5 cm above where the episode began;
- frame stood: robosuite's own check that the frame's tip is in the stand's mount
  (``_check_frame_assembled``), at any step;
- wrench lifted: the wrench's body rose more than 5 cm;
- hung: the episode's success (robosuite's ``_check_success``).

Each episode runs in ``imle/ToolHang-v0`` (state observations) from test seed 100000 + i,
with the agent's own sampling (what ``imle eval`` scores), in robosuite's venv.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import imle_gym
from imle_agents.bench.common import (
    load_state_agent,
    markdown_table,
    play_each,
    write_episodes_measured,
)

ENV_ID = "imle/ToolHang-v0"
SEED0 = 100_000
LIFTED = 0.05  # metres a body rose above its start: it was lifted
STAGES = ("frame_lifted", "frame_stood", "tool_lifted", "hung")


def episode_outcome(agent, env, seed: int) -> dict:
    """One episode: its length, and which of :data:`STAGES` it reached at some step."""
    obs, _ = env.reset(seed=seed)
    agent.reset()
    sim_env = env.unwrapped.expert_state().env  # robosuite's ToolHang behind the env
    bodies = {name: sim_env.obj_body_id[name] for name in ("frame", "tool")}

    def height(name: str) -> float:
        return float(sim_env.sim.data.body_xpos[bodies[name]][2])

    start = {name: height(name) for name in bodies}
    rose = dict.fromkeys(bodies, 0.0)
    stood = hung = done = False
    steps = 0
    while not done:
        obs, _, terminated, truncated, info = env.step(agent.predict(obs)[0])
        steps, done = steps + 1, terminated or truncated
        rose = {name: max(rose[name], height(name) - start[name]) for name in bodies}
        stood = stood or bool(sim_env._check_frame_assembled())
        hung = hung or bool(info.get("is_success", False))
    return {"seed": seed, "steps": steps, "frame_lifted": rose["frame"] > LIFTED,
            "frame_stood": stood, "tool_lifted": rose["tool"] > LIFTED, "hung": hung,
            "frame_rose": round(rose["frame"], 4), "tool_rose": round(rose["tool"], 4)}


def load_toolhang_agent(checkpoint: str):
    return load_state_agent(checkpoint, ENV_ID, "ToolHang state agents")


def classify(outcomes: list[dict]) -> dict:
    """How many episodes reached each stage, and where the others stopped: the first
    stage each episode missed."""
    counts = {"episodes": len(outcomes), **{s: sum(o[s] for o in outcomes) for s in STAGES}}
    first_missed = {s: 0 for s in STAGES}
    for o in outcomes:
        missed = next((s for s in STAGES if not o[s]), None)
        if missed:
            first_missed[missed] += 1
    return {**counts, "stopped_before": first_missed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", help="ToolHang agent checkpoints (agent.zip)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    agents = [(path, load_toolhang_agent(path)) for path in args.checkpoints]  # refuse first
    env = imle_gym.make(ENV_ID)
    try:
        played, interrupted = play_each(
            agents, lambda agent, i: episode_outcome(agent, env, SEED0 + i), args.episodes,
            "toolhang-stages")
    finally:
        env.close()
    results = [{"checkpoint": path, **classify(outcomes), "per_episode": outcomes}
               for path, _, outcomes in played]
    rows = [[r["checkpoint"], r["episodes"]] + [r[s] for s in STAGES]
            + [" / ".join(str(r["stopped_before"][s]) for s in STAGES)] for r in results]
    table = markdown_table(["checkpoint", "episodes", "frame lifted > 5 cm", "frame stood",
                            "wrench lifted > 5 cm", "wrench hung",
                            "stopped before: frame lift / stand / wrench lift / hang"], rows)
    write_episodes_measured(Path(args.out), "toolhang_stages", table, results, args.episodes,
                            interrupted, SEED0)


if __name__ == "__main__":
    main()
