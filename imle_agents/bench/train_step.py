"""Time of one training step: RS-IMLE's forms against each other and against DDPM and Flow.

    imle bench train-step [--down-dims 256,512,1024] [--batch 64] [--m 20]
                          [--agent-dims 64,128,256] [--agent-steps-only] [--only fp32,Flow]

Table 1 (the bare UNet, random data): "efficient" generates the m candidates without
gradient and re-runs the generator on the selected latents; "reference" backpropagates
through all m candidates (the authors' code); with peak memory (VmHWM, minus the
resident size before the step).

Table 2 (the agents' own ``trainer.train_step`` on Push-T windows of the shipped demos,
the CPU preset's UNet ``--agent-dims``): a DDPM step and a Flow step beside IMLE steps
with and without bf16 candidates, fewer candidates, and reused latents
(``candidate_reuse`` R: in steady state 1/R of a batch draws candidates; the cache is
primed and staggered so that each timed step has that share), and the CPU preset with
the whole step under bf16 autocast or its generator through ``torch.compile``. The
ratio to the DDPM step is measured in the same run. Each variant runs in a fresh
process; median of the timed repeats.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from imle_agents.bench.common import machine, markdown_table, run_python, write_results

STEP = """
import json, time, torch
from imle_agents.nets import ConditionalUnet1D
from imle_agents.imle import rs_imle_loss, rs_imle_loss_reference
torch.manual_seed(0)
def rss(field):
    for line in open('/proc/self/status'):
        if line.startswith(field):
            return int(line.split()[1]) / 1024
net = ConditionalUnet1D(2, 10, {dims})
opt = torch.optim.AdamW(net.parameters(), 1e-4)
cond, targets = torch.randn({batch}, 10), torch.randn({batch}, 16, 2)
def step():
    if {efficient}:
        loss = rs_imle_loss(net, cond, targets, {m}, 0.03, {autocast})
    else:
        loss = rs_imle_loss_reference(net, cond, targets, torch.randn({batch}, {m}, 16, 2))
    opt.zero_grad(); loss.backward(); opt.step()
before = rss('VmRSS')
times = []
for _ in range({repeats}):
    start = time.perf_counter(); step(); times.append(time.perf_counter() - start)
print(json.dumps({{"seconds": sorted(times)[len(times) // 2], "peak_mb": rss('VmHWM') - before}}))
"""


AGENT_STEP = """
import json, time, numpy as np, torch
import imle_gym
from imle_agents import AGENTS
from imle_agents.imle import LatentCache
from imle_gym import demos as demo_store
from imle_gym.demos.shipped import shipped_demos
torch.manual_seed(0)
demos = demo_store.load(shipped_demos("pusht")).subset(50, seed=0)
agent = AGENTS[{kind!r}]("MlpPolicy", imle_gym.make("imle/PushT-v0"), seed=0,
                         down_dims={dims}, batch_size={batch}, **{config!r})
run = agent.trainer.setup_learn(demos, n_steps=10)
reuse, b, extra = {reuse}, {batch}, {extra!r}
groups = [np.arange(g * b, (g + 1) * b) for g in range(reuse)]
if extra == "compile":  # the generator's forward through inductor; its shapes vary
    net = agent.policy.generator
    net.forward = torch.compile(net.forward, dynamic=True)
def step(rows):
    with torch.autocast("cpu", torch.bfloat16, enabled=extra == "bf16 step"):
        agent.trainer.train_step(run.windows.batch(rows), rows if reuse > 1 else None)
if reuse > 1:  # prime every latent, then stagger: 1/R of each visit draws candidates
    agent._latent_cache = LatentCache(reuse * b, agent.chunk_shape, reuse)
    for rows in groups:
        step(rows)
    for rows in groups:
        agent._latent_cache.uses_left[rows] = torch.arange(b) % reuse
else:
    step(groups[0])
for rows in groups * (3 if extra == "compile" else 0):  # compile every shape untimed
    step(rows)
times = []
for i in range({repeats} * reuse):
    rows = groups[i % reuse]
    start = time.perf_counter(); step(rows); times.append(time.perf_counter() - start)
mean_of_cycles = [sum(times[k:k + reuse]) / reuse for k in range(0, len(times), reuse)]
print(json.dumps({{"seconds": sorted(mean_of_cycles)[len(mean_of_cycles) // 2]}}))
"""

#: Table 2's variants: (agent kind, config over the agent's defaults, candidate_reuse,
#: extra), extra "compile" (``torch.compile`` of the generator, compiled before timing) or
#: "bf16 step" (the whole step, backward included, under bfloat16 autocast).
AGENT_VARIANTS = {
    "DDPM (Diffusion)": ("diffusion", {}, 1, ""),
    "Flow matching": ("flow", {}, 1, ""),
    "IMLE m=20, fp32 candidates": ("imle", {"candidate_autocast": False}, 1, ""),
    "IMLE m=20, bf16 candidates": ("imle", {"candidate_autocast": True, "candidate_reuse": 1},
                                   1, ""),
    "IMLE m=10, bf16": ("imle", {"candidate_autocast": True, "n_samples": 10}, 1, ""),
    "IMLE m=20, bf16, reuse 2": ("imle", {"candidate_autocast": True, "candidate_reuse": 2},
                                 2, ""),
    "IMLE m=20, bf16, reuse 4 (CPU preset, native bf16)": ("imle", {"candidate_autocast": True,
                                                                    "candidate_reuse": 4}, 4, ""),
    "IMLE m=20, fp32, reuse 4": ("imle", {"candidate_autocast": False, "candidate_reuse": 4},
                                 4, ""),
    "IMLE m=10, fp32, reuse 4 (CPU preset, no native bf16)": (
        "imle", {"candidate_autocast": False, "n_samples": 10, "candidate_reuse": 4}, 4, ""),
    "IMLE CPU preset, bf16 whole step": ("imle", {"candidate_autocast": True,
                                                  "candidate_reuse": 4}, 4, "bf16 step"),
    "IMLE CPU preset, torch.compile": ("imle", {"candidate_autocast": True,
                                                "candidate_reuse": 4}, 4, "compile"),
    "DDPM, torch.compile": ("diffusion", {}, 1, "compile"),
}


def selected_variants(only: list[str] | None) -> dict:
    """Table 2's variants whose names contain one of ``only`` (all for None), DDPM always
    (the ratios' baseline); refuses an ``only`` that selects nothing else."""
    if not only:
        return AGENT_VARIANTS
    chosen = {name: v for name, v in AGENT_VARIANTS.items()
              if name == "DDPM (Diffusion)" or any(o in name for o in only)}
    if len(chosen) == 1:
        raise SystemExit(f"--only {','.join(only)} matches no variant; names: "
                         + "; ".join(AGENT_VARIANTS))
    return chosen


def agent_steps(dims: tuple[int, ...], batch: int, repeats: int,
                only: list[str] | None = None) -> tuple[str, dict]:
    """Table 2: each variant's step through its agent's trainer, and its ratio to DDPM's
    (always measured). ``only``: see :func:`selected_variants`."""
    data = {}
    for name, (kind, config, reuse, extra) in selected_variants(only).items():
        code = AGENT_STEP.format(kind=kind, config=config, dims=dims, batch=batch,
                                 reuse=reuse, repeats=repeats, extra=extra)
        data[name] = json.loads(run_python(code).strip().splitlines()[-1])
    ddpm = data["DDPM (Diffusion)"]["seconds"]
    rows = [[name, f"{r['seconds'] * 1000:.0f}", f"{r['seconds'] / ddpm:.2f}x"]
            for name, r in data.items()]
    table = markdown_table(["training step (agent's train_step)", "ms", "/ DDPM step"], rows)
    return table + f"\n\nUNet {dims}, batch {batch}, Push-T state windows", data


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--down-dims", default="256,512,1024")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--m", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--agent-dims", default="64,128,256",
                        help="UNet of table 2 (default: the CPU preset's)")
    parser.add_argument("--agent-steps-only", action="store_true",
                        help="table 2 only (table 1's paper-size reference step takes minutes)")
    parser.add_argument("--only", help="comma-separated: table 2's variants whose names "
                        "contain one of these (DDPM always runs), e.g. 'fp32,Flow'")
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    dims = tuple(int(d) for d in args.down_dims.split(","))
    agent_dims = tuple(int(d) for d in args.agent_dims.split(","))
    only = args.only.split(",") if args.only else None
    selected_variants(only)  # refuse a bad --only before minutes of timing
    if args.agent_steps_only:
        table, data = agent_steps(agent_dims, args.batch, 3 * args.repeats, only)
        write_results(Path(args.out), "train_step_agents", table,
                      {"machine": machine(), "agent_steps": data})
        return
    variants = {"reference (backprop through all m)": (False, False),
                "efficient": (True, False), "efficient + bf16 candidates": (True, True)}
    data, rows = {"machine": machine(), "down_dims": dims, "batch": args.batch, "m": args.m}, []
    for name, (efficient, autocast) in variants.items():
        code = STEP.format(dims=dims, batch=args.batch, m=args.m, efficient=efficient,
                           autocast=autocast, repeats=args.repeats)
        data[name] = json.loads(run_python(code).strip().splitlines()[-1])
    ref = data["reference (backprop through all m)"]
    for name in variants:
        r = data[name]
        rows.append([name, f"{r['seconds']:.2f}", f"{ref['seconds'] / r['seconds']:.1f}x",
                     f"{r['peak_mb']:,.0f}"])
    table = markdown_table(["RS-IMLE step", "seconds", "speed-up", "peak extra memory (MB)"],
                           rows)
    table += f"\n\nUNet {dims}, batch {args.batch}, m = {args.m}, {data['machine']['cpu']}"
    agent_table, data["agent_steps"] = agent_steps(agent_dims, args.batch, 3 * args.repeats,
                                                   only)
    write_results(Path(args.out), "train_step", table + "\n\n" + agent_table, data)


if __name__ == "__main__":
    main()
