"""Evaluation with every episode in one policy batch, against batches of 10 envs.

    imle bench eval-batch [--episodes 50] [--steps 16] [--methods diffusion,flow,imle]

``imle bench paper`` scores a policy on its 50 test seeds with all 50 envs stepped at
once in this process (``n_envs = episodes``), so each re-plan is one policy pass over
50 observations instead of five passes over 10. This measures what that buys: the wall
time of ``evaluate`` on Push-T (state observations) with ``n_envs=10`` and with
``n_envs=episodes``, the same seeds and the same untrained CPU-preset agent (speed does
not depend on the weights), episodes cut at ``--steps`` steps, both in one run. The
gain is largest for Diffusion's 100 DDPM passes a chunk, where the policy is all of the
cost.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from imle_agents.bench.common import machine, markdown_table, write_results
from imle_agents.bench.eval_speed import seconds_to_evaluate, untrained_agent

PUSHT = "imle/PushT-v0"
METHODS = {"diffusion": ("Diffusion (DDPM 100)", "DiffusionAgent", {}),
           "flow": ("Flow (1 step)", "FlowMatchingAgent", {"n_inference_steps": 1}),
           "imle": ("IMLE (plain)", "IMLEAgent", {"consistency": False})}


def main(argv: list[str] | None = None) -> None:
    from imle_gym.errors import InvalidInput

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--steps", type=int, default=16, help="steps per episode")
    parser.add_argument("--methods", default="diffusion,flow,imle")
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args(argv)
    methods = args.methods.split(",")
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise InvalidInput(f"unknown method {unknown[0]!r}: choose from {', '.join(METHODS)}")
    if args.steps < 1:
        raise InvalidInput(f"--steps must be at least 1 step an episode, got {args.steps}")
    if args.episodes <= 10:
        raise InvalidInput("--episodes must be over 10 (the batch of 10 is the baseline)")
    data = {"machine": machine(), "episodes": args.episodes, "steps": args.steps,
            "methods": {}}
    rows = []
    for method in methods:
        _, cls_name, settings = METHODS[method]
        agent = untrained_agent(PUSHT, {}, cls_name, settings)
        seconds = {n_envs: seconds_to_evaluate(agent, PUSHT, args.episodes, n_envs=n_envs,
                                               env_kwargs={"max_episode_steps": args.steps})
                   for n_envs in (10, args.episodes)}
        data["methods"][method] = {str(k): v for k, v in seconds.items()}
        name = METHODS[method][0]
        rows.append([name, f"{seconds[10] / args.episodes:.3f}",
                     f"{seconds[args.episodes] / args.episodes:.3f}",
                     f"{seconds[10] / seconds[args.episodes]:.2f}x"])
        print(f"{name}: {rows[-1][1]} s an episode in batches of 10, {rows[-1][2]} s in one "
              f"batch of {args.episodes} ({rows[-1][3]})", flush=True)
    table = markdown_table(["method", "s/episode, 10 envs",
                            f"s/episode, {args.episodes} envs", "speed-up"], rows)
    table += (f"\n\nPush-T state, {args.episodes} episodes of {args.steps} steps, untrained "
              f"CPU-preset agents, {data['machine']['cpu_id']}, "
              f"{data['machine']['torch_threads']} torch threads")
    write_results(Path(args.out), "eval_batch", table, data)


if __name__ == "__main__":
    main()
