"""Data-parallel training: 2 CPU processes on gloo take the steps of 1 process."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from imle_agents import AGENTS

WORKER = Path(__file__).with_name("ddp_worker.py")


def _run(out: Path, kind: str, nproc: int) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("WORLD_SIZE", None)
    launcher = ([sys.executable, "-m", "torch.distributed.run", "--standalone",
                 f"--nproc_per_node={nproc}"] if nproc > 1 else [sys.executable])
    done = subprocess.run([*launcher, str(WORKER), str(out), kind], env=env,
                          capture_output=True, text=True, timeout=300)
    if done.returncode:
        pytest.fail(f"{nproc} process(es) exited {done.returncode}:\n{done.stderr[-3000:]}")
    return json.loads((out / "logs.json").read_text())


@pytest.mark.parametrize("kind", ["imle", "diffusion"])
def test_two_gloo_processes_equal_one_process_with_the_whole_batch(tmp_path, kind):
    one = _run(tmp_path / "one", kind, 1)
    two = _run(tmp_path / "two", kind, 2)
    assert one["world"] == 1 and two["world"] == 2
    losses_one = [r["loss"] for r in one["logs"]]
    losses_two = [r["loss"] for r in two["logs"]]
    assert len(losses_one) == len(losses_two) == 10
    np.testing.assert_allclose(losses_two, losses_one, rtol=1e-4)
    a = AGENTS[kind].load(tmp_path / "one" / "agent.zip")
    b = AGENTS[kind].load(tmp_path / "two" / "agent.zip")
    assert a.num_steps == b.num_steps == 10
    obs = np.random.default_rng(0).uniform(0, 512, (3, 5)).astype(np.float32)
    np.testing.assert_allclose(b.predict(obs, deterministic=True)[0],
                               a.predict(obs, deterministic=True)[0], rtol=0, atol=1e-2)


def test_imle_train_nproc_runs_under_torchrun():
    from imle_agents.train_cli import torchrun_command

    cmd = torchrun_command(["train", "--demos", "d.hdf5", "--nproc", "2", "--out", "o"], 2)
    assert cmd[1:5] == ["-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2"]
    assert cmd[5:] == ["-m", "imle_agents.cli", "train", "--demos", "d.hdf5", "--out", "o"]
