"""IMLEAgent inference speed on Push-T state observations, at batch 1.

    python benchmarks/inference_speed.py [--down-dims 256,512,1024] [--calls 400]

Two figures, kept apart as the paper does: action-chunk generations per second (one
re-plan: encode the observation window, generate, select) and the amortised control
frequency (``predict`` calls per second, one re-plan every ``T_a`` calls). Each with and
without temporal consistency (32 candidates). Medians over many calls after warm-up.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from common import machine, markdown_table, write_results

import imle_gym  # noqa: F401
from imle_agents import IMLEAgent

DEMOS = Path(__file__).resolve().parent.parent / "datasets/pusht/pusht_expert_200.hdf5"


def time_predict(agent: IMLEAgent, obs: np.ndarray, calls: int) -> tuple[float, float]:
    """(median seconds of a re-planning call, amortised seconds per call)."""
    agent.reset()
    for _ in range(3 * agent.config.action_horizon):  # warm-up
        agent.predict(obs)
    agent.reset()
    replans, total = [], 0.0
    for i in range(calls):
        start = time.perf_counter()
        agent.predict(obs)
        elapsed = time.perf_counter() - start
        total += elapsed
        if i % agent.config.action_horizon == 0:
            replans.append(elapsed)
    return float(np.median(replans)), total / calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--down-dims", default="256,512,1024")
    parser.add_argument("--calls", type=int, default=400)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    dims = tuple(int(d) for d in args.down_dims.split(","))
    env = gym.make("imle/PushT-v0")
    agent = IMLEAgent("MlpPolicy", env, seed=0, down_dims=dims, device="cpu")
    agent.learn(DEMOS, n_steps=1)  # fits the normaliser; speed does not depend on training
    obs, _ = env.reset(seed=100000)
    rows, data = [], {"machine": machine(), "down_dims": dims,
                      "n_parameters": agent.n_parameters}
    for consistency in (False, True):
        agent.config.consistency = consistency
        replan, per_call = time_predict(agent, obs, args.calls)
        name = "IMLE + consistency (32 candidates)" if consistency else "IMLE (plain)"
        data[name] = {"chunk_hz": 1 / replan, "control_hz": 1 / per_call}
        rows.append([name, f"{1 / replan:,.0f}", f"{1 / per_call:,.0f}"])
    table = markdown_table(["method", "chunk generations/s (batch 1)",
                            "amortised control Hz (T_a = 8)"], rows)
    table += (f"\n\nUNet {dims} ({agent.n_parameters / 1e6:.1f} M parameters), "
              f"{args.threads} CPU threads, {data['machine']['cpu']}")
    write_results(Path(args.out), "inference_speed", table, data)


if __name__ == "__main__":
    main()
