"""`imle finetune` and its benches: a run evaluates, resumes after a cut or Ctrl-C, picks
best.zip on validation seeds; the headroom and residual-speed benches."""

import numpy as np
import pytest

import imle_gym
from imle_agents import IMLEAgent
from imle_agents.finetune import (
    CodebookSteeringEnv,
    LatentSteeringEnv,
    SteeredAgent,
)
from imle_gym.errors import InvalidInput
from tests.imle_agents.finetune_envs import CKPT, EndsAtThirdStep, PaysEachGoalOnce


def test_finetune_command_runs_evaluates_and_resumes(tmp_path, capsys):
    import json

    from imle_agents.cli import main

    args = ["finetune", str(CKPT), "--out", str(tmp_path / "ft"), "--env-steps", "400",
            "--eval-freq", "200", "--eval-episodes", "2", "--warm-start", "20"]
    main(args)
    out = capsys.readouterr().out
    assert "behaviour cloning" in out
    for name in ("best.zip", "last.zip", "curve.png", "curve.json"):
        assert (tmp_path / "ft" / name).exists()
    log = json.loads((tmp_path / "ft/curve.json").read_text())
    assert log["metric"] == "score"  # Push-T: the score is what its reward pays for
    from imle_agents.finetune.progress import chosen

    best = chosen(log)["score"]  # best.zip: chosen on the validation seeds, shown on test
    assert ("no evaluation beat behaviour cloning" in out) == (best <= log["bc_score"])
    assert "chosen on the validation seeds 200000+" in out and "deterministic actions" in out
    assert {"success_rate", "mean_return", "valid_score", "valid_success_rate"} <= set(
        log["points"][0]) and {"bc_mean_return", "bc_valid_score"} <= set(log)
    main([*args[:5], "800", *args[6:], "--resume"])
    steps = [p["env_steps"] for p in json.loads((tmp_path / "ft/curve.json").read_text())
             ["points"]]
    assert steps == sorted(steps) and steps[-1] >= 700
    main(["eval", str(tmp_path / "ft/best.zip"), "--episodes", "2", "--n-envs", "2"])


def test_a_cut_finetune_run_resumes_from_its_last_evaluation(tmp_path, monkeypatch):
    import json

    from imle_agents.finetune import finetune
    from imle_agents.finetune.progress import EvalEveryEnvSteps

    write = EvalEveryEnvSteps.write

    def cut_after_the_first_evaluation(self):
        write(self)
        raise KeyboardInterrupt  # the session ends here

    monkeypatch.setattr(EvalEveryEnvSteps, "write", cut_after_the_first_evaluation)
    run = {"env_steps": 600, "eval_freq": 200, "eval_episodes": 1, "warm_start_steps": 10,
           "progress_bar": False}
    with pytest.raises(KeyboardInterrupt):
        finetune(CKPT, tmp_path / "ft", **run)
    assert (tmp_path / "ft/last_model.zip").exists()
    assert (tmp_path / "ft/replay_buffer.pkl").exists()
    cut_at = json.loads((tmp_path / "ft/curve.json").read_text())["points"][-1]["env_steps"]
    monkeypatch.setattr(EvalEveryEnvSteps, "write", write)
    log = finetune(CKPT, tmp_path / "ft", resume=True, **run)
    steps = [p["env_steps"] for p in log["points"]]
    assert steps[0] == cut_at and steps == sorted(steps) and steps[-1] >= 600
    (tmp_path / "ft/last_model.zip").unlink()
    with pytest.raises(InvalidInput, match="no saved model"):
        finetune(CKPT, tmp_path / "ft", resume=True, **run)


def test_finetune_picking_one_latent_per_episode_spends_its_env_step_budget(tmp_path):
    import json

    from imle_agents.cli import main

    out = tmp_path / "ep"
    main(["finetune", str(CKPT), "--method", "episode", "--out", str(out), "--env-steps",
          "1500", "--eval-freq", "900", "--eval-episodes", "1", "--warm-start", "2"])
    log = json.loads((out / "curve.json").read_text())
    steps = [p["env_steps"] for p in log["points"]]
    assert steps[-1] >= 1500 and steps == sorted(steps)  # Push-T: 300 env steps an episode
    loaded = SteeredAgent.load(out / "last.zip")
    assert loaded.method == "episode" and loaded.codebook.shape == (32, 32)


def test_the_latent_wrapper_runs_in_subprocess_vector_envs():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from imle_agents.finetune.train import make_env_fn

    envs = SubprocVecEnv([make_env_fn(str(CKPT), "latent", seed=i, worker=True)
                          for i in range(2)])
    try:
        obs = envs.reset()
        obs, rewards, dones, infos = envs.step(np.zeros((2, 32), np.float32))
        assert obs.shape == (2, 10) and [i["env_steps"] for i in infos] == [8, 8]
    finally:
        envs.close()


def test_the_headroom_bench_measures_how_far_the_latent_moves_the_actions():
    from imle_agents.bench.steering_headroom import chunk_spread

    env = CodebookSteeringEnv(imle_gym.make("imle/PushT-v0"), IMLEAgent.load(CKPT), n_latents=8)
    env.reset(seed=0)
    assert np.all(chunk_spread(env) > 0)  # distinct latents, distinct chunks
    env.codebook[:] = env.codebook[3]
    np.testing.assert_allclose(chunk_spread(env), 0, atol=1e-4)


def test_the_headroom_bench_refuses_a_steered_checkpoint(tmp_path):
    from stable_baselines3 import SAC

    from imle_agents.bench.steering_headroom import headroom

    agent = IMLEAgent.load(CKPT, device="cpu")
    model = SAC("MlpPolicy", LatentSteeringEnv(imle_gym.make("imle/PushT-v0"), agent),
                device="cpu")
    path = SteeredAgent(agent, model).save(tmp_path / "steered.zip")
    with pytest.raises(InvalidInput, match="measure the agent it steers"):
        headroom(str(path))


def test_the_headroom_bench_counts_every_goal_where_the_env_pays_each_event_once():
    from imle_agents.bench.steering_headroom import rollout

    agent = IMLEAgent.load(CKPT, device="cpu")
    events = CodebookSteeringEnv(PaysEachGoalOnce(), agent, n_latents=4)
    assert rollout(events, 0, lambda t: 0) == 2.0  # the return: two goals
    level = CodebookSteeringEnv(EndsAtThirdStep(), agent, n_latents=4)
    assert rollout(level, 0, lambda t: None) == 1.0  # the score: the maximum reward


def test_best_zip_is_chosen_on_the_validation_seeds_not_the_test_seeds():
    from imle_agents.finetune.progress import chosen

    log = {"metric": "score", "points": [
        {"env_steps": 100, "score": 0.9, "valid_score": 0.2},   # lucky on the test seeds
        {"env_steps": 200, "score": 0.6, "valid_score": 0.7}]}
    assert chosen(log)["env_steps"] == 200  # reported at its test score, 0.6, not 0.9
    old = {"metric": "score", "points": [{"env_steps": 100, "score": 0.3},
                                         {"env_steps": 200, "score": 0.5}]}
    assert chosen(old)["env_steps"] == 200  # a run from before validation: its best test


def test_ctrl_c_in_finetune_is_one_line_naming_the_resume(tmp_path, monkeypatch, capsys):
    from imle_agents.cli import main
    from imle_agents.finetune.progress import EvalEveryEnvSteps

    write = EvalEveryEnvSteps.write

    def interrupted_after_writing(self):
        write(self)
        raise KeyboardInterrupt

    monkeypatch.setattr(EvalEveryEnvSteps, "write", interrupted_after_writing)
    args = ["finetune", str(CKPT), "--out", str(tmp_path / "ft"), "--env-steps", "400",
            "--eval-freq", "200", "--eval-episodes", "1", "--warm-start", "10"]
    with pytest.raises(SystemExit) as stop:
        main(args)
    err = capsys.readouterr().err
    assert stop.value.code == 130 and "Traceback" not in err
    assert f"go on with: imle {' '.join(args)} --resume" in err
    assert (tmp_path / "ft" / "last_model.zip").exists()



def test_the_residual_speed_bench_times_ppo_with_the_minibatch_it_is_given(tmp_path,
                                                                            monkeypatch):
    import json
    import sys

    from imle_agents.bench import residual_speed

    monkeypatch.setattr(sys, "argv", ["residual-speed", str(CKPT), "--n-envs", "2", "--quick",
                                      "--batch-size", "128", "--batched-only",
                                      "--out", str(tmp_path)])
    residual_speed.main()
    data = json.loads((tmp_path / "residual_speed_batch128.json").read_text())
    assert data["batch_size"] == 128 and data["runs"][0]["per_env_processes"] is None
    assert data["runs"][0]["batched"] > 0
    assert "minibatches of 128" in (tmp_path / "residual_speed_batch128.md").read_text()
