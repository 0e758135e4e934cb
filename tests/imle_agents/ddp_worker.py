"""Train a small IMLE agent for 10 steps on 5 Push-T demos; run alone or under torchrun.

    python tests/imle_agents/ddp_worker.py OUT_DIR AGENT
    python -m torch.distributed.run --standalone --nproc_per_node=2 \
        tests/imle_agents/ddp_worker.py OUT_DIR AGENT

Under torchrun the ranks split the batch one process draws by rows (with the same
latents), so both runs must take the same steps; rank 0 writes OUT_DIR/agent.zip and
OUT_DIR/logs.json. Used by tests/imle_agents/test_distributed.py.
"""

import json
import sys
from pathlib import Path

import gymnasium as gym

import imle_gym  # noqa: F401  (registers the envs)
from imle_agents import AGENTS
from imle_agents.common import distributed
from imle_gym import demos as demo_store
from imle_gym.demos.shipped import shipped_demos

out, kind = Path(sys.argv[1]), sys.argv[2]
config = {"down_dims": (16, 32), "n_groups": 4, "batch_size": 8, "learning_rate": 1e-3,
          "warmup_steps": 2}
if kind == "imle":
    config.update(n_samples=4, candidate_reuse=1)
agent = AGENTS[kind]("MlpPolicy", gym.make("imle/PushT-v0"), seed=0, **config)
demos = demo_store.load(shipped_demos("pusht")).subset(5, seed=0)
with distributed.rows_of_one_batch():
    agent.learn(demos, n_steps=10, log_interval=1)
group = distributed.current()
if group.is_main:
    out.mkdir(parents=True, exist_ok=True)
    agent.save(out / "agent.zip")
    (out / "logs.json").write_text(json.dumps({"world": group.world, "logs": agent.logs}))
