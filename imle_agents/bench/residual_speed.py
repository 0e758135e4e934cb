"""Residual PPO's env steps per second: one ``ResidualEnv`` per env (each its own process,
each running its own agent) against the batched vector (one agent pass for every env).

    imle bench residual-speed CHECKPOINT [--n-envs 4,16,64] [--quick]
    imle bench residual-speed CHECKPOINT --n-envs 64 --batch-size 4096 --batched-only

For each vector size, SB3's PPO (its defaults; ``n_steps`` 2,048 per env) learns for two
rollouts on the checkpoint's env with a per-step residual, timed from the first reset
to the end; env steps/s counts primitive env steps. The env alone (random actions, one
process) is the ceiling. Above :data:`MAX_PROCESSES` envs only the batched vector runs
(each process of the other path loads torch and the agent: hundreds of MB apiece).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import imle_gym
from imle_agents.bench.common import machine, markdown_table, write_results

MAX_PROCESSES = 16


def env_alone(env_id: str, env_kwargs: dict, steps: int) -> float:
    env = imle_gym.make(env_id, **env_kwargs)
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def ppo_speed(checkpoint: str, n_envs: int, batched: bool, n_steps: int,
              batch_size: int = 64) -> float:
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from imle_agents.common.checkpoint import read_meta
    from imle_agents.common.registry import checkpoint_agent_class
    from imle_agents.finetune.config import FinetuneConfig
    from imle_agents.finetune.methods import get
    from imle_agents.finetune.train import make_env_fn

    settings = FinetuneConfig(method="residual", n_envs=n_envs)
    agent = checkpoint_agent_class(read_meta(checkpoint)).load(checkpoint, device="cpu")
    start = time.perf_counter()
    if batched:
        venv = get("residual").vec_env(agent, settings)
    else:
        venv = SubprocVecEnv([make_env_fn(checkpoint, settings, i, worker=True)
                              for i in range(n_envs)])
    model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=batch_size, seed=0,
                device="cpu", verbose=0)
    model.set_logger(Logger(folder=None, output_formats=[]))
    total = 2 * n_steps * n_envs
    model.learn(total_timesteps=total)
    seconds = time.perf_counter() - start
    venv.close()
    return total / seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--n-envs", default="4,16,64")
    parser.add_argument("--quick", action="store_true", help="256 steps per env a rollout")
    parser.add_argument("--batch-size", type=int, default=64,
                        help="PPO's minibatch (SB3's default 64; ResiP's are thousands)")
    parser.add_argument("--batched-only", action="store_true",
                        help="time the batched vector only")
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    from imle_agents.common.checkpoint import read_meta

    meta = read_meta(args.checkpoint)
    n_steps = 256 if args.quick else 2048
    ceiling = env_alone(meta["env_id"], meta.get("env_kwargs") or {}, 5_000)
    rows, data = [], []
    for n in (int(x) for x in args.n_envs.split(",")):
        per_env = (ppo_speed(args.checkpoint, n, batched=False, n_steps=n_steps,
                             batch_size=args.batch_size)
                   if n <= MAX_PROCESSES and not args.batched_only else None)
        batched = ppo_speed(args.checkpoint, n, batched=True, n_steps=n_steps,
                            batch_size=args.batch_size)
        rows.append([str(n), f"{per_env:,.0f}" if per_env else "not run",
                     f"{batched:,.0f}", f"{batched / per_env:.1f}x" if per_env else "-"])
        data.append({"n_envs": n, "per_env_processes": per_env, "batched": batched})
    table = markdown_table(["envs", "one ResidualEnv per process: env steps/s",
                            "batched vector: env steps/s", "ratio"], rows)
    table += (f"\n\n{meta['env_id']} alone (random actions, one process): {ceiling:,.0f} "
              f"steps/s. PPO (SB3 defaults but minibatches of {args.batch_size}, n_steps "
              f"{n_steps} per env, two rollouts), "
              f"{args.checkpoint}; {machine()['cpu_id']}, {machine()['date']}.")
    name = "residual_speed" + ("" if args.batch_size == 64 else f"_batch{args.batch_size}")
    write_results(Path(args.out), name, table,
                  {"machine": machine(), "env_alone": ceiling, "runs": data,
                   "checkpoint": args.checkpoint, "n_steps": n_steps,
                   "batch_size": args.batch_size,
                   "median_ratio": float(np.median([d["batched"] / d["per_env_processes"]
                                                    for d in data if d["per_env_processes"]]
                                                   or [np.nan]))})


if __name__ == "__main__":
    main()
