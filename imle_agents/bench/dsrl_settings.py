"""DSRL's settings for latent steering on this CPU: what each costs and what it buys.

    imle bench dsrl-settings --out benchmarks                     # the toy
    imle bench dsrl-settings --pusht results/demo/agent.zip       # and Push-T's speed

Each setting is a :class:`~imle_agents.finetune.config.FinetuneConfig` (:data:`SETTINGS`):
today's defaults (SAC, 256x256, 2 updates a step), DSRL's preset as it is (3x2048 MLPs
with LayerNorm, 20 updates a vector step of 4 envs, target entropy 0), the preset with
256-wide layers (its update schedule at a width this CPU affords), DSRL-NA (the latent
critic distilled from a critic on executed chunks) at that width, and DSRL-NA alone on
the defaults.

- Toy (:mod:`imle_agents.bench.toy`: one step per episode, the rewarded mode is the 20%
  one of the demos): every setting steers the same toy IMLE agent after 500 warm-start
  steps, for ``--toy-steps`` wrapper steps or ``--toy-seconds`` of wall clock, whichever
  ends first; scored on 200 seeds with deterministic actions. Latents are bounded at 2.5
  in every setting: the rare mode's latents lie near -1.5 to -2, at DSRL's 1.5 bound.
- Push-T (``--pusht CKPT``): env steps per second of each setting over ``--pusht-seconds``
  of learning after a 64-step warm start. That is what RL costs here; what it gains on
  Push-T needs hours of learning and is measured by ``imle finetune`` (docs/finetune.md).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from imle_agents.bench.common import machine, markdown_table, write_results

#: name -> (what it is, FinetuneConfig settings or a preset name and its overrides).
SETTINGS = {
    "default": ("SAC, 256x256, 2 updates a step (today's default)", None, {}),
    "dsrl": ("DSRL preset: 3x2048 LayerNorm, 20 updates a vector step, 4 envs", "dsrl", {}),
    "dsrl-256": ("DSRL preset, 3x256 layers", "dsrl", {"net_arch": (256, 256, 256)}),
    "dsrl-na-256": ("DSRL-NA preset, 3x256 layers", "dsrl-na",
                    {"net_arch": (256, 256, 256)}),
    "sac-na": ("DSRL-NA critic alone on the defaults", None, {"algo": "sac-na"}),
}
TOY_BOUND = 2.5


def config_of(name: str, **fixed):
    from imle_agents.finetune.config import FinetuneConfig

    _, preset, overrides = SETTINGS[name]
    settings = {**overrides, **fixed}
    config = FinetuneConfig.preset(preset, **settings) if preset else FinetuneConfig(**settings)
    return config.resolved()


def budget_callback(seconds: float):
    """An SB3 callback that stops ``learn`` after ``seconds`` and counts env steps."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Budget(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.start, self.env_steps, self.steps = time.perf_counter(), 0, 0

        def _on_step(self) -> bool:
            infos = self.locals.get("infos", [])
            self.env_steps += sum(int(i.get("env_steps", 1)) for i in infos)
            self.steps += len(infos)
            return time.perf_counter() - self.start < seconds

    return Budget()


def steer(config, vec_env, agent, warm: int, steps: int, seconds: float):
    """Warm start, then learn up to ``steps`` wrapper steps or ``seconds``; returns the
    model and what the learning did (seconds, wrapper steps, env steps)."""
    import dataclasses

    from stable_baselines3.common.logger import Logger

    from imle_agents.finetune.train import new_model, warm_start

    model = new_model(config, vec_env, agent)
    model.set_logger(Logger(folder=None, output_formats=[]))
    warm_start(model, vec_env, dataclasses.replace(config, warm_start_steps=warm))
    budget = budget_callback(seconds)
    model.learn(total_timesteps=steps, callback=budget)
    return model, {"seconds": time.perf_counter() - budget.start, "wrapper_steps": budget.steps,
                   "env_steps": budget.env_steps, "updates": int(model._n_updates)}


def toy_row(name: str, agent, steps: int, seconds: float,
            learning_rate: float | None = None) -> dict:
    from stable_baselines3.common.vec_env import DummyVecEnv

    from imle_agents.bench.toy import ToyModesEnv, mean_reward
    from imle_agents.finetune import LatentSteeringEnv, SteeredAgent

    config = config_of(name, latent_bound=TOY_BOUND, learning_rate=learning_rate)
    vec_env = DummyVecEnv([lambda: LatentSteeringEnv(ToyModesEnv(), agent, TOY_BOUND)]
                          * config.n_envs)
    model, done = steer(config, vec_env, agent, warm=500, steps=steps, seconds=seconds)
    steered = SteeredAgent(agent, model, latent_bound=TOY_BOUND)
    done["reward"] = mean_reward(lambda obs: steered.predict(obs, deterministic=True)[0])
    return done


def pusht_row(name: str, checkpoint: str, seconds: float) -> dict:
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from imle_agents.common.checkpoint import read_meta
    from imle_agents.common.registry import checkpoint_agent_class
    from imle_agents.finetune.train import make_env_fn

    config = config_of(name)
    agent = checkpoint_agent_class(read_meta(checkpoint)).load(checkpoint, device="cpu")
    fns = [make_env_fn(checkpoint, config, i, worker=config.n_envs > 1)
           for i in range(config.n_envs)]
    vec_env = DummyVecEnv(fns) if config.n_envs == 1 else SubprocVecEnv(fns)
    vec_env.seed(0)
    try:
        _, done = steer(config, vec_env, agent, warm=64, steps=10**9, seconds=seconds)
    finally:
        vec_env.close()
    return done


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", default=",".join(SETTINGS), help=", ".join(SETTINGS))
    parser.add_argument("--toy-steps", type=int, default=3000)
    parser.add_argument("--toy-seconds", type=float, default=300.0)
    parser.add_argument("--toy-lr", type=float, default=None,
                        help="the toy's learning rate (default SB3's 3e-4; the toy tests "
                        "use 1e-3)")
    parser.add_argument("--pusht", default=None, help="a Push-T checkpoint: also time it")
    parser.add_argument("--pusht-seconds", type=float, default=120.0)
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: 40 toy steps, 5 s per Push-T setting")
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    names = [n.strip() for n in args.settings.split(",") if n.strip()]
    if unknown := [n for n in names if n not in SETTINGS]:
        raise SystemExit(f"--settings: {', '.join(unknown)} unknown; choose from "
                         f"{', '.join(SETTINGS)}")
    if args.quick:
        args.toy_steps, args.toy_seconds, args.pusht_seconds = 40, 30.0, 5.0
    from imle_agents.bench.toy import toy_agent

    agent = toy_agent()
    toy = {n: toy_row(n, agent, args.toy_steps, args.toy_seconds, args.toy_lr) for n in names}
    rows = [[n, SETTINGS[n][0], f"{r['wrapper_steps']:,}", f"{r['updates']:,}",
             f"{r['seconds']:.0f}", f"{r['wrapper_steps'] / r['seconds']:,.1f}",
             f"{r['reward']:.2f}"] for n, r in toy.items()]
    table = ("Toy (one-step bandit, rewarded mode = the demos' 20% one; behaviour cloning "
             "about 0.03):\n\n" + markdown_table(
                 ["setting", "what", "RL steps", "updates", "seconds", "steps/s",
                  "reward (200 seeds)"], rows))
    table += (f"\n\nUp to {args.toy_steps:,} RL steps or {args.toy_seconds:g} s each, after "
              f"500 warm-start steps; latents bounded at {TOY_BOUND}; learning rate "
              f"{args.toy_lr or 'SB3 default'}.")
    pusht = {}
    if args.pusht:
        pusht = {n: pusht_row(n, args.pusht, args.pusht_seconds) for n in names}
        table += "\n\nPush-T (" + args.pusht + "), speed only:\n\n" + markdown_table(
            ["setting", "chunks", "env steps", "updates", "seconds", "env steps/s",
             "s per update"],
            [[n, f"{r['wrapper_steps']:,}", f"{r['env_steps']:,}", f"{r['updates']:,}",
              f"{r['seconds']:.0f}", f"{r['env_steps'] / r['seconds']:,.1f}",
              f"{r['seconds'] / max(1, r['updates']):.2f}"] for n, r in pusht.items()])
    m = machine()
    table += f"\n\n{m['cpu_id']}, {m['date']}."
    ratio = {n: toy[n]["wrapper_steps"] / toy[n]["seconds"] /
             (toy["default"]["wrapper_steps"] / toy["default"]["seconds"])
             for n in names if "default" in toy}
    if "default" in pusht:
        base = pusht["default"]["env_steps"] / pusht["default"]["seconds"]
        ratio_pusht = {n: r["env_steps"] / r["seconds"] / base for n, r in pusht.items()}
    else:
        ratio_pusht = {}
    write_results(Path(args.out), "dsrl_settings", table,
                  {"machine": m, "toy": toy, "pusht": pusht, "pusht_checkpoint": args.pusht,
                   "toy_steps_per_second_over_default": ratio, "toy_lr": args.toy_lr,
                   "pusht_env_steps_per_second_over_default": ratio_pusht,
                   "settings": {n: SETTINGS[n] for n in names}})


if __name__ == "__main__":
    main()
