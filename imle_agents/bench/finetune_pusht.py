"""RL fine-tuning on Push-T (state): the gain of latent steering and of a residual over
behaviour cloning, in env steps (primitive steps of the env, never SB3 timesteps).

    imle bench finetune-pusht [--seeds 0] [--env-steps 200000] [--residual-env-steps N]
    imle bench finetune-pusht --methods codebook --seeds 0,1,2   # DQN over 32 latents
    imle bench finetune-pusht --diffusion        # also: the same on DiffusionAgent (DDIM)

Protocol (docs/finetune.md): BC with IMLE from 20 of the shipped demos for 3,000
gradient steps (score s0, UNet 32/64/128); BC from all 200 demos for the same steps (the
second bar to clear); then, per RL seed, SAC over the latent (bound 1.5, progress
reward, discount 0.97 per chunk, 2 updates per chunk, 2,000 chunks of base-policy warm
start), DQN over a codebook of 32 prior latents (the same reward, discount, warm start
and updates) and SAC over a residual (10% of the half-range). Scores on the 50 test seeds
from 100000. Every stage writes its result and is skipped when that result exists, so
the suite resumes where it stopped (``--out``).

``--diffusion`` adds what the one-step generator buys: BC with ``DiffusionAgent`` (DDPM,
100 training steps; the same UNet, demos and gradient steps), scored with DDPM-100 and
with the deterministic DDIM-10 chain that latent steering drives, then each latent
method of ``--methods`` on it for the same env-step budget (RL seed 0): wall clock and
score beside IMLE's.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import imle_gym
from imle_agents import DiffusionAgent, IMLEAgent
from imle_agents.bench.common import machine, markdown_table, write_results
from imle_agents.common.presets import cpu_has_native_bf16
from imle_agents.evaluation import evaluate
from imle_agents.finetune.progress import chosen
from imle_agents.finetune.train import finetune
from imle_gym import demos as demo_store
from imle_gym.demos.shipped import shipped_demos

BC = {"down_dims": (32, 64, 128), "learning_rate": 3e-4, "warmup_steps": 200,
      "candidate_autocast": cpu_has_native_bf16()}  # the BC agents of docs/finetune.md


def bc(out: Path, n_demos: int, steps: int, seed: int = 0, diffusion: bool = False) -> dict:
    """Train (once) and score a BC agent on ``n_demos`` shipped demos."""
    name = f"bc_diffusion_{n_demos}" if diffusion else f"bc_{n_demos}"
    path, result = out / f"{name}.zip", out / f"{name}.json"
    if result.exists():
        return json.loads(result.read_text())
    demos = demo_store.load(shipped_demos("pusht"))
    if n_demos < len(demos):
        demos = demos.subset(n_demos, seed=seed)
    if diffusion:
        config = {k: v for k, v in BC.items() if k != "candidate_autocast"}
        agent = DiffusionAgent("MlpPolicy", imle_gym.make("imle/PushT-v0"), seed=seed,
                               **config)
    else:
        agent = IMLEAgent("MlpPolicy", imle_gym.make("imle/PushT-v0"), seed=seed, **BC)
    start = time.perf_counter()
    agent.learn(demos, n_steps=steps, progress_bar=True)
    minutes = (time.perf_counter() - start) / 60
    agent.save(path)
    score = evaluate(agent, n_episodes=50, progress_bar=False)
    data = {"demos": n_demos, "steps": steps, "train_minutes": minutes,
            "score": score.score, "success_rate": score.success_rate}
    if diffusion:  # the deterministic chain latent steering drives, z ~ N(0, I)
        ddim = DiffusionAgent.load(path, sampler="ddim", n_inference_steps=10)
        data["score_ddim10"] = evaluate(ddim, n_episodes=50, progress_bar=False).score
    result.write_text(json.dumps(data, indent=2))
    return data


def rl(out: Path, method: str, seed: int, env_steps: int, eval_freq: int,
       checkpoint: str = "bc_20.zip", tag: str = "") -> dict:
    folder = out / f"{method}{tag}_seed{seed}"
    done = folder / "done.json"
    if done.exists():
        return json.loads(done.read_text())
    start = time.perf_counter()
    algo = "dqn" if method == "codebook" else "sac"
    log = finetune(out / checkpoint, folder, method=method, algo=algo, env_steps=env_steps,
                   eval_freq=eval_freq, seed=seed, resume=(folder / "curve.json").exists())
    minutes = (time.perf_counter() - start) / 60
    best = chosen(log)  # chosen on the validation seeds, its test score reported
    data = {"method": method, "algo": algo, "seed": seed, "env_steps": env_steps,
            "minutes": minutes,
            "env_steps_per_s": env_steps / max(1e-9, minutes * 60), "bc": log["bc_score"],
            "final": log["points"][-1]["score"], "best": best["score"],
            "best_at": best["env_steps"], "curve": log["points"]}
    done.write_text(json.dumps(data, indent=2))
    return data


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0", help="RL seeds, comma-separated")
    parser.add_argument("--bc-steps", type=int, default=3000)
    parser.add_argument("--env-steps", type=int, default=200_000)
    parser.add_argument("--residual-env-steps", type=int, default=50_000)
    parser.add_argument("--methods", default="latent,residual",
                        help="comma-separated, of latent, codebook, residual")
    parser.add_argument("--eval-freq", type=int, default=20_000)
    parser.add_argument("--out", default="results/finetune_pusht")
    parser.add_argument("--diffusion", action="store_true",
                        help="also latent steering on DiffusionAgent (DDIM-10), RL seed 0")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bc20 = bc(out, 20, args.bc_steps)
    runs = []
    for seed in (int(s) for s in args.seeds.split(",")):
        for method in args.methods.split(","):
            steps = args.residual_env_steps if method == "residual" else args.env_steps
            runs.append(rl(out, method, seed, steps, min(args.eval_freq, steps)))
    bc200 = bc(out, 200, args.bc_steps)  # the second bar to clear, after the RL runs
    rows = [["BC, 20 demos (s0)", f"{args.bc_steps:,} grad steps", "-",
             f"{bc20['score']:.3f}", f"{bc20['success_rate']:.0%}", "-"],
            ["BC, 200 demos", f"{args.bc_steps:,} grad steps", "-", f"{bc200['score']:.3f}",
             f"{bc200['success_rate']:.0%}", "-"]]
    if args.diffusion:
        bcd = bc(out, 20, args.bc_steps, diffusion=True)
        rows.append(["BC, Diffusion, 20 demos", f"{args.bc_steps:,} grad steps", "-",
                     f"{bcd['score']:.3f} (DDIM-10: {bcd['score_ddim10']:.3f})",
                     f"{bcd['success_rate']:.0%}", "-"])
        for method in (m for m in args.methods.split(",") if m != "residual"):
            runs.append(rl(out, method, 0, args.env_steps, args.eval_freq,
                           checkpoint="bc_diffusion_20.zip", tag="_diffusion"))
            runs[-1]["method"] = f"{method} (Diffusion, DDIM-10)"
    for r in runs:
        last = r["curve"][-1]
        rows.append([f"{r['method']} {r.get('algo', 'sac').upper()}, seed {r['seed']}",
                     f"{r['env_steps']:,} env steps",
                     f"{r['best']:.3f} at {r['best_at']:,}", f"{r['final']:.3f}",
                     f"{last['success_rate']:.0%}", f"{r['env_steps_per_s']:.0f}"])
    table = markdown_table(["run", "budget", "best score (env steps)", "final score",
                            "final success", "env steps/s"], rows)
    table += (f"\n\nPush-T state, 50 test seeds from 100000; {machine()['cpu']}, "
              f"{machine()['date']}.")
    write_results(out, "finetune_pusht", table, {"machine": machine(), "bc_20": bc20,
                                                 "bc_200": bc200, "runs": runs})


if __name__ == "__main__":
    main()
