"""Time and peak memory of one RS-IMLE training step: efficient form vs. the authors'.

    python benchmarks/train_step.py [--down-dims 256,512,1024] [--batch 64] [--m 20]

"efficient" generates the m candidates without gradient and re-runs the generator on the
selected latents; "reference" backpropagates through all m candidates (the authors'
code). Each variant runs in a fresh process so that its peak resident memory (VmHWM,
minus the resident size before the step) is its own. Median of the timed repeats.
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--down-dims", default="256,512,1024")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--m", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    dims = tuple(int(d) for d in args.down_dims.split(","))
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
    write_results(Path(args.out), "train_step", table, data)


if __name__ == "__main__":
    main()
