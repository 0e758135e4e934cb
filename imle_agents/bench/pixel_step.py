"""Training throughput with images: samples per second of each agent's training step.

    imle bench pixel-step [--demos FILE] [--batch 64] [--repeats 4]

Push-T ``pixels_agent_pos`` windows (96x96 camera, 2 frames, agent position), the CPU
preset's UNet (64/128/256), batch 64, each agent's own ``trainer.train_step`` including
the batch gather from the loaded windows (the data pipeline) and the uint8 crop; IMLE
draws fresh candidates every step (no latent reuse, its costliest form). Rows:
the paper's encoder (ResNet-18-GN, width 64, float32), and the CPU encoder preset
(width 32, bf16 autocast in the encoder), for IMLE, Diffusion (DDPM) and Flow. Each row
runs in a fresh process; the median of the timed steps after two warm-up steps. The
gather alone is timed too, to show how much of a step the loader takes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from imle_agents.bench.common import machine, markdown_table, run_python, write_results

STEP = """
import json, time, numpy as np, torch
import imle_gym
from imle_agents import AGENTS
from imle_agents.common.presets import cpu_preset
from imle_gym import demos as demo_store
torch.manual_seed(0)
demos = demo_store.load({demos!r}).render_obs("pixels_agent_pos")
env = imle_gym.make("imle/PushT-v0", obs_type="pixels_agent_pos")
cls = AGENTS[{kind!r}]
config = {{**cpu_preset(cls, reuse_latents=False), "batch_size": {batch}, **{config!r}}}
agent = cls("MultiInputPolicy", env, seed=0, **config)
run = agent.trainer.setup_learn(demos, n_steps=10)
rng = np.random.default_rng(0)
steps, gathers = [], []
for i in range({repeats} + 2):
    rows = rng.choice(len(run.windows), {batch}, replace=False)
    start = time.perf_counter()
    batch = run.windows.batch(rows)
    gathered = time.perf_counter()
    agent.trainer.train_step(batch, rows)
    if i >= 2:
        steps.append(time.perf_counter() - start); gathers.append(gathered - start)
params = sum(p.numel() for p in agent.policy.parameters())
print(json.dumps({{"seconds": float(np.median(steps)), "gather_s": float(np.median(gathers)),
                  "params": params}}))
"""

ENCODERS = {"ResNet-18-GN (paper), fp32": {"image_width": 64, "image_bf16": False},
            "ResNet-18-GN width 32, bf16 (CPU preset)": {"image_width": 32, "image_bf16": True}}
KINDS = {"IMLE": "imle", "Diffusion (DDPM)": "diffusion", "Flow": "flow"}


def main() -> None:
    from imle_gym.demos.shipped import shipped_demos

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", default=None, help="Push-T demo file (default: 5 of the "
                        "shipped demos, rendered in memory)")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=4)
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    demos = args.demos
    if demos is None:
        from imle_gym import demos as demo_store

        demos = str(Path(args.out) / "pusht_5_demos.hdf5")
        ds = demo_store.load(shipped_demos("pusht")).subset(5, seed=0)
        demo_store.save(demos, ds.episodes, ds.env_id, ds.env_kwargs, overwrite=True)
    data, rows = {"machine": machine(), "batch": args.batch, "rows": {}}, []
    for enc_name, enc in ENCODERS.items():
        for kind_name, kind in KINDS.items():
            code = STEP.format(demos=demos, kind=kind, batch=args.batch, config=enc,
                               repeats=args.repeats)
            r = json.loads(run_python(code).strip().splitlines()[-1])
            data["rows"][f"{kind_name} | {enc_name}"] = r
            rows.append([kind_name, enc_name, f"{r['params'] / 1e6:.1f} M",
                         f"{r['seconds']:.2f}", f"{args.batch / r['seconds']:.0f}",
                         f"{r['gather_s'] * 1000:.1f}"])
            print(rows[-1], flush=True)
    table = markdown_table(["agent", "image encoder", "parameters", "s / step", "samples / s",
                            "gather ms"], rows)
    table += (f"\n\nPush-T pixels_agent_pos, batch {args.batch}, UNet 64/128/256, "
              f"{data['machine']['cpu']}, {data['machine']['torch_threads']} threads")
    write_results(Path(args.out), "pixel_step", table, data)


if __name__ == "__main__":
    main()
