"""The ``imle`` policy inside LeRobot, tested with LeRobot's own classes and CLI (run in
the LeRobot venv, README.md's third test command): ``lerobot-train --policy.type=imle``
learns, its checkpoint acts in imle/PushT-v0 through LeRobot's processors, the converter
carries the same network both ways, and our datasets cross in LeRobot's conventions."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from lerobot_policy_imle.convert import agent_to_lerobot, lerobot_to_agent
from lerobot_policy_imle.modeling_imle import IMLEPolicy

import imle_gym  # noqa: F401
from imle_agents import IMLEAgent
from imle_gym import demos
from imle_gym.demos import lerobot_format, lerobot_writer
from imle_gym.demos.shipped import shipped_demos

torch.set_num_threads(int(os.environ.get("IMLE_TEST_THREADS", "2")))
TINY = ["--policy.down_dims=[16,32]", "--policy.n_groups=4", "--policy.n_samples=4",
        "--policy.scheduler_warmup_steps=10", "--policy.optimizer_lr=1e-3"]
STEPS = 200


@pytest.fixture(scope="module")
def pusht_dataset(tmp_path_factory) -> Path:
    """30 of the shipped Push-T demos as a LeRobot v3.0 dataset (state observations)."""
    root = tmp_path_factory.mktemp("pusht")
    ds = demos.load(shipped_demos("pusht"))
    small = demos.save(root / "small.hdf5", ds.episodes[:30], ds.env_id, ds.env_kwargs)
    return lerobot_writer.export_lerobot(small, root / "lerobot")


@pytest.fixture(scope="module")
def trained(pusht_dataset, tmp_path_factory) -> tuple[Path, str]:
    """``lerobot-train --policy.type=imle`` for 200 steps: (checkpoint folder, its log)."""
    out = tmp_path_factory.mktemp("train") / "run"
    command = [str(Path(sys.executable).with_name("lerobot-train")), "--policy.type=imle",
               f"--dataset.root={pusht_dataset}", "--dataset.repo_id=local/pusht",
               "--policy.device=cpu", "--policy.push_to_hub=false", f"--steps={STEPS}",
               "--batch_size=32", "--log_freq=20", f"--save_freq={STEPS}", "--num_workers=0",
               "--trackio.enable=false", f"--output_dir={out}", *TINY]
    env = {**os.environ, "HF_HUB_OFFLINE": "1",
           "OMP_NUM_THREADS": os.environ.get("IMLE_TEST_THREADS", "2")}
    run = subprocess.run(command, capture_output=True, text=True, env=env, timeout=900)
    log = run.stdout + run.stderr
    assert run.returncode == 0, log[-3000:]
    return out / "checkpoints" / f"{STEPS:06d}" / "pretrained_model", log


def test_lerobot_train_learns_imle(trained):
    _, log = trained
    losses = [float(x) for x in re.findall(r"step:\S+ .*?loss:([0-9.]+)", log)]
    print("lerobot-train losses", losses)
    assert len(losses) == STEPS // 20
    assert np.mean(losses[-3:]) < 0.6 * np.mean(losses[:2]), losses


def test_the_checkpoint_acts_in_pusht_through_lerobots_processors(trained):
    from lerobot.policies.factory import make_pre_post_processors

    checkpoint, _ = trained
    policy = IMLEPolicy.from_pretrained(checkpoint)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    plans = []
    chunk = policy.predict_action_chunk
    policy.predict_action_chunk = lambda batch, **kw: plans.append(1) or chunk(batch, **kw)
    env = gym.make("imle/PushT-v0")
    obs, _ = env.reset(seed=100000)
    policy.reset()
    for _ in range(24):
        batch = pre({"observation.state": torch.as_tensor(obs).unsqueeze(0)})
        action = post(policy.select_action(batch)).squeeze(0).numpy()
        assert action.shape == (2,) and np.all((action > -50) & (action < 560))
        obs, *_ = env.step(action)
    assert len(plans) == 24 // policy.config.n_action_steps  # one chunk per T_a steps


def test_a_checkpoint_converts_both_ways_to_the_same_network(trained, tmp_path):
    checkpoint, _ = trained
    policy = IMLEPolicy.from_pretrained(checkpoint)
    zip_path = lerobot_to_agent(checkpoint, tmp_path / "agent.zip", "imle/PushT-v0")
    agent = IMLEAgent.load(zip_path, env=gym.make("imle/PushT-v0"))
    window = torch.as_tensor(np.random.default_rng(0).uniform(0, 512, (3, 2, 5)),
                             dtype=torch.float32)
    z = torch.randn(3, 16, 2, generator=torch.Generator().manual_seed(1))
    ours = policy.predict_action_chunk({"observation.state": window}, noise=z)
    theirs = agent.ema.averaged({"obs": window}, z)[:, 1:9]
    torch.testing.assert_close(ours, theirs)
    again = IMLEPolicy.from_pretrained(agent_to_lerobot(zip_path, tmp_path / "back"))
    torch.testing.assert_close(again.predict_action_chunk({"observation.state": window},
                                                          noise=z), ours)


def test_an_agent_trained_here_runs_in_lerobot(tmp_path):
    env = gym.make("imle/PushT-v0", obs_type="environment_state_agent_pos")
    agent = IMLEAgent("MultiInputPolicy", env, seed=0, down_dims=(16, 32), n_groups=4,
                      batch_size=8, n_samples=4)
    ds = demos.load(shipped_demos("pusht"))
    agent.learn(ds[:3].render_obs("environment_state_agent_pos"), n_steps=2)
    agent.save(tmp_path / "a.zip")
    policy = IMLEPolicy.from_pretrained(agent_to_lerobot(tmp_path / "a.zip", tmp_path / "lr"))
    assert set(policy.config.input_features) == {"observation.state",
                                                 "observation.environment_state"}
    obs, _ = env.reset(seed=3)
    batch = {"observation.state": torch.as_tensor(obs["agent_pos"])[None],
             "observation.environment_state": torch.as_tensor(obs["environment_state"])[None]}
    assert policy.select_action(batch).shape == (1, 2)


def test_lerobots_dataset_class_reads_our_export_with_states(pusht_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/pusht", root=pusht_dataset,
                        delta_timestamps={"action": [0.0, 0.1, 0.2]})
    assert ds.num_episodes == 30
    item = ds[5]
    assert item["action"].shape == (3, 2) and item["observation.state"].shape == (5,)
    ours = demos.load(shipped_demos("pusht")).episodes[0]
    np.testing.assert_allclose(item[lerobot_format.STATES_FEATURE].numpy(), ours.states[5])


def test_lerobots_keypoint_pusht_written_by_lerobot_imports_for_our_env(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    vector = {"dtype": "float32", "names": None}
    features = {"observation.state": {**vector, "shape": (2,)},
                "observation.environment_state": {**vector, "shape": (16,)},
                "action": {**vector, "shape": (2,)}}
    ds = LeRobotDataset.create("local/kp", fps=10, features=features, root=tmp_path / "kp",
                               use_videos=False)
    env = gym.make("imle/PushT-v0", obs_type="environment_state_agent_pos")
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        for _ in range(6):
            action = env.action_space.sample().astype(np.float32)
            ds.add_frame({"observation.state": obs["agent_pos"],
                          "observation.environment_state": obs["environment_state"],
                          "action": action, "task": "push the T"})
            obs, *_ = env.step(action)
        ds.save_episode()
    ds.finalize()
    back = demos.load(lerobot_format.import_lerobot(tmp_path / "kp", tmp_path / "kp.hdf5",
                                                    env_id="imle/PushT-v0"))
    assert back.env_kwargs == {"obs_type": "environment_state_agent_pos"}
    assert back.episodes[1].obs["environment_state"].shape == (6, 16)
    assert json.loads((tmp_path / "kp/meta/info.json").read_text())["fps"] == 10


# -- docs/envs/lerobot.md runs as written (budgets shrunk) -----------------------------
GUIDE = Path(__file__).resolve().parents[3] / "docs" / "envs" / "lerobot.md"
#: Installs and venv activation: this venv is the one they make. The robot link's
#: lines (a server left running, a leader arm) run in tests/imle_gym/test_lerobot_link.py.
NOT_RUN = ("python3.12 -m venv", ".venv-lerobot/bin/pip", ". .venv-lerobot", "echo ",
           "export ", "imle serve", "imle record")
SHRINK = ((r"--steps=\d+", "--steps=2"), (r"--episodes \d+", "--episodes 2"),
          (r"range\(300\)", "range(20)"))


def guide_steps() -> list[tuple[str, str]]:
    """("sh", command) or ("py", code) of every block of the guide, in order, shrunk."""
    out = []
    for language, code in re.findall(r"```(\w*)\n(.*?)```", GUIDE.read_text(), re.S):
        for pattern, value in SHRINK:
            code = re.sub(pattern, value, code)
        if language == "python":
            out.append(("py", code))
            continue
        joined = re.sub(r"\\\n\s*", " ", code)
        out += [("sh", line.strip()) for line in joined.splitlines()
                if line.strip() and not line.strip().startswith(NOT_RUN)]
    return out


def test_the_guide_runs_as_written(tmp_path):
    root = Path(__file__).resolve().parents[3]
    (tmp_path / "datasets").symlink_to(root / "datasets")
    bin_dir = Path(sys.executable).parent
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "PATH": f"{bin_dir}:{os.environ['PATH']}",
           "OMP_NUM_THREADS": os.environ.get("IMLE_TEST_THREADS", "2")}
    ran = []
    for kind, what in guide_steps():
        argv = [sys.executable, "-c", what] if kind == "py" else ["bash", "-c", what]
        result = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True,
                                timeout=900)
        assert result.returncode == 0, f"`{what[:200]}` failed:\n{result.stderr[-3000:]}"
        ran.append(what.split()[0])
    assert ran == ["imle", "lerobot-train", "imle-lerobot-convert", "imle",
                   "imle-lerobot-convert", "import"]
