#!/usr/bin/env bash
# GPU figures for docs/scaling.md, for owners of an NVIDIA GPU (optional; nothing else
# in the project needs one). From the repository root:
#
#     bash scripts/gpu_check.sh [OUT]          # default OUT: results/gpu_check
#
# It makes its own venv (.venv-gpu) with PyPI's torch 2.13.0 (the CUDA build on Linux),
# then writes to OUT/gpu_check.md, with the GPU's name:
#   1. the inference table (imle bench speed --device cuda): chunk generations per second
#      at batch 1 for IMLE plain, IMLE with consistency (32 candidates), DDPM-100, DDIM-10
#      and Flow, state and two 96x96 cameras, paper-size UNet and ResNet-18-GN;
#   2. a Push-T pixels_agent_pos training of IMLE for MINUTES minutes (default 5), paper
#      preset, and its score on the 50 test seeds.
# Environment: DEVICE (default cuda), MINUTES (5), VENV (.venv-gpu),
# SKIP_INSTALL=1 to use an existing venv (e.g. DEVICE=cpu MINUTES=0.2 SKIP_INSTALL=1
# VENV=.venv checks the script itself on a CPU machine).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-results/gpu_check}
DEVICE=${DEVICE:-cuda}
MINUTES=${MINUTES:-5}
VENV=${VENV:-.venv-gpu}
export MUJOCO_GL=${MUJOCO_GL:-egl}
if [ "${SKIP_INSTALL:-0}" != 1 ]; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q torch==2.13.0
  "$VENV/bin/pip" install -q -e . -c constraints.txt
fi
PY="$VENV/bin/python"
mkdir -p "$OUT"
GPU=$("$PY" -c "import torch; print(torch.cuda.get_device_name() if '$DEVICE'.startswith('cuda') else 'none (DEVICE=$DEVICE)')")
echo "device: $DEVICE, GPU: $GPU"
QUICK=$([ "$DEVICE" = cpu ] && echo --quick || true)
"$VENV/bin/imle" bench speed $QUICK --no-train --device "$DEVICE" --out "$OUT"
DEMOS="$OUT/pusht_pixels_200.hdf5"
[ -e "$DEMOS" ] || "$VENV/bin/imle" render-obs datasets/pusht/pusht_expert_200.hdf5 \
  --obs-type pixels_agent_pos -o "$DEMOS"
"$VENV/bin/imle" train --demos "$DEMOS" --obs-type pixels_agent_pos --preset paper \
  --config batch_size=64 --minutes "$MINUTES" --device "$DEVICE" \
  --out "$OUT/pusht_pixels_imle" --overwrite
"$VENV/bin/imle" eval "$OUT/pusht_pixels_imle/agent.zip" --episodes 50 --async-envs \
  --json "$OUT/pusht_pixels_imle/eval.json"
"$PY" - "$OUT" "$GPU" "$MINUTES" <<'PYEOF'
import json, sys
from pathlib import Path
out, gpu, minutes = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
ev = json.loads((out / "pusht_pixels_imle" / "eval.json").read_text())
logs = json.loads((out / "pusht_pixels_imle" / "train_log.json").read_text())
text = (f"# GPU check\n\nGPU: {gpu}\n\n## Inference (imle bench speed --device)\n\n"
        + (out / "speed.md").read_text()
        + f"\n## Push-T pixels_agent_pos, IMLE, paper preset, {minutes} min\n\n"
        f"{logs[-1]['step']} steps; score {ev['score']:.3f}, success "
        f"{ev['success_rate']:.0%} on 50 test seeds (100000+)\n")
(out / "gpu_check.md").write_text(text)
print(text)
PYEOF
