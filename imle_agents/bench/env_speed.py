"""Env steps per second of an imle/ env (Push-T: against gym-pusht, in one run).

    python benchmarks/env_speed.py [--env imle/PushT-v0] [--gym-pusht PATH] [--steps 3000]
    python benchmarks/env_speed.py --env imle/Lift-v0 --obs-types state,pixels_agent_pos

gym-pusht 0.1.8 needs pymunk < 7, which cannot sit beside ours: install it into a folder
of its own (``pip install --target PATH --no-deps gym-pusht==0.1.8 'pymunk>=6,<7'``) and
pass that folder; it is then timed in a subprocess with that folder first on its path.
Random actions, one core, resets on episode end; the median over repeats is quoted.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from imle_agents.bench.common import machine, markdown_table, run_python, write_results

TIMER = """
import json, time, numpy as np, gymnasium as gym
{imports}
env = gym.make({env_id!r}, obs_type={obs_type!r}, **{kwargs!r})
env.reset(seed=0)
env.action_space.seed(0)
actions = [env.action_space.sample() for _ in range({steps})]
rates = []
for _ in range({repeats}):
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    rates.append({steps} / (time.perf_counter() - start))
print(json.dumps(rates))
"""


def measure(env_id: str, imports: str, obs_type: str, steps: int, repeats: int,
            path: str | None = None, kwargs: dict | None = None) -> float:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "SDL_VIDEODRIVER": "dummy",
           "SDL_AUDIODRIVER": "dummy"}
    if path:
        env["PYTHONPATH"] = path
    code = TIMER.format(imports=imports, env_id=env_id, obs_type=obs_type, steps=steps,
                        repeats=repeats, kwargs=kwargs or {})
    rates = json.loads(run_python(code, env).strip().splitlines()[-1])
    return sorted(rates)[len(rates) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="imle/PushT-v0")
    parser.add_argument("--gym-pusht", default=None,
                        help="folder gym-pusht is installed in (Push-T only)")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--obs-types", default="state,pixels",
                        help="comma-separated (the robomimic tasks: state,pixels_agent_pos)")
    parser.add_argument("--env-kwargs", default="{}",
                        help="JSON keyword arguments for the env, e.g. "
                             "'{\"fast_rendering\": false}'")
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    rows, data = [], {"machine": machine(), "env": args.env, "steps": args.steps,
                      "repeats": args.repeats, "env_kwargs": json.loads(args.env_kwargs)}
    for obs_type in args.obs_types.split(","):
        ours = measure(args.env, "import imle_gym", obs_type, args.steps, args.repeats,
                       kwargs=json.loads(args.env_kwargs))
        theirs = None
        if args.gym_pusht and args.env == "imle/PushT-v0":
            theirs = measure("gym_pusht/PushT-v0", "import gym_pusht", obs_type, args.steps,
                             args.repeats, args.gym_pusht)
        data[obs_type] = {args.env: ours, "gym_pusht/PushT-v0": theirs}
        rows.append([obs_type, f"{ours:,.0f}", "-" if theirs is None else f"{theirs:,.0f}",
                     "-" if theirs is None else f"{ours / theirs:.2f}x"])
    table = markdown_table(["obs_type", f"{args.env} steps/s", "gym-pusht 0.1.8 steps/s",
                            "ratio"], rows)
    name = "env_speed" + ("" if args.env == "imle/PushT-v0" else "_" + args.env.split("/")[-1])
    if json.loads(args.env_kwargs):
        name += "_" + "_".join(f"{k}-{v}" for k, v in json.loads(args.env_kwargs).items())
    write_results(Path(args.out), name, table, data)


if __name__ == "__main__":
    main()
