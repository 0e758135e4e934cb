"""Evaluation speed: envs stepped in this process or in worker processes.

    imle bench eval-speed [--episodes 10] [--n-envs 10] [--steps 80]

For Push-T and UR3 with ``pixels_agent_pos`` observations (rendering each step) and
Push-T with state observations: the wall time of ``evaluate`` with Gymnasium's
``SyncVectorEnv`` and with ``AsyncVectorEnv`` (``async_envs=True``), the same episodes
and the same policy, an untrained IMLE agent with the CPU preset (speed does not depend
on the weights), episodes cut at ``--steps`` steps. The ratio is measured in one run;
the async time includes starting the workers (from a fresh server process).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from imle_agents.bench.common import machine, markdown_table, write_results

CASES = {"Push-T state": ("imle/PushT-v0", {"obs_type": "state"}),
         "Push-T pixels_agent_pos": ("imle/PushT-v0", {"obs_type": "pixels_agent_pos"}),
         "UR3 pixels_agent_pos": ("imle/UR3BlockPush-v0", {"obs_type": "pixels_agent_pos"})}


def untrained_agent(env_id: str, env_kwargs: dict, cls_name: str = "IMLEAgent",
                    settings: dict | None = None):
    """An untrained agent of ``cls_name`` with the CPU preset (and ``settings``) for the
    env's spaces: evaluation speed does not depend on the weights."""
    import imle_agents
    import imle_gym
    from imle_agents.bench.speed import untrained
    from imle_agents.common.presets import cpu_preset

    cls = getattr(imle_agents, cls_name)
    env = imle_gym.make(env_id, **env_kwargs)
    agent = untrained(cls, env.observation_space, {**cpu_preset(cls), **(settings or {})},
                      action_space=env.action_space)
    env.close()
    return agent


def seconds_to_evaluate(agent, env_id: str, episodes: int, **kwargs) -> float:
    """Wall time of one ``evaluate`` call (``kwargs`` go to it)."""
    from imle_agents.evaluation import evaluate

    start = time.perf_counter()
    evaluate(agent, env_id, episodes, progress_bar=False, **kwargs)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--n-envs", type=int, default=10)
    parser.add_argument("--steps", type=int, default=80, help="steps per episode")
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    data, rows = {"machine": machine(), "episodes": args.episodes, "n_envs": args.n_envs,
                  "steps": args.steps, "cases": {}}, []
    for name, (env_id, env_kwargs) in CASES.items():
        agent = untrained_agent(env_id, env_kwargs)
        kwargs = {**env_kwargs, "max_episode_steps": args.steps}
        seconds = {"async" if mode else "sync": seconds_to_evaluate(
            agent, env_id, args.episodes, n_envs=args.n_envs, env_kwargs=kwargs,
            async_envs=mode) for mode in (False, True)}
        data["cases"][name] = seconds
        steps = args.episodes * args.steps
        rows.append([name, f"{steps / seconds['sync']:,.0f}", f"{steps / seconds['async']:,.0f}",
                     f"{seconds['sync'] / seconds['async']:.2f}x"])
        print(f"{name}: {rows[-1][1]} env steps/s in process, {rows[-1][2]} in worker "
              f"processes ({rows[-1][3]})", flush=True)
    table = markdown_table(["env, observations", "sync env steps/s", "async env steps/s",
                            "async speed-up"], rows)
    table += (f"\n\n{args.episodes} episodes of {args.steps} steps, {args.n_envs} envs, "
              f"untrained CPU-preset IMLE, {data['machine']['cpu']}, "
              f"{data['machine']['torch_threads']} torch threads")
    write_results(Path(args.out), "eval_speed", table, data)


if __name__ == "__main__":
    main()
