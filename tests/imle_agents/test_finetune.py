"""RL fine-tuning through Stable-Baselines3: the wrappers, SteeredAgent, imle finetune."""

import dataclasses
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import imle_gym
from imle_agents import IMLEAgent
from imle_agents.bench.toy import ToyModesEnv, mean_reward
from imle_agents.bench.toy import toy_agent as make_toy_agent
from imle_agents.finetune import (
    ChunkResidualEnv,
    CodebookSteeringEnv,
    EpisodeCodebookEnv,
    LatentSteeringEnv,
    ResidualEnv,
    SteeredAgent,
)
from imle_gym.errors import InvalidInput

CKPT = Path(__file__).resolve().parent.parent / "data/pusht_imle_format1.zip"


class ToyModesEpisodes(ToyModesEnv):
    """Three steps per episode with the same x, each paid as in :class:`ToyModesEnv`."""

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return super().reset(seed=seed)

    def step(self, action):
        self.t += 1
        obs, reward, _, _, info = super().step(action)
        return obs, reward, self.t == 3, False, info


class EndsAtThirdStep(gym.Env):
    """Push-T's spaces; terminates at the third step, reward 1 per step."""

    def __init__(self):
        env = imle_gym.make("imle/PushT-v0")
        self.observation_space, self.action_space = env.observation_space, env.action_space
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.t += 1
        return self.observation_space.sample(), 1.0, self.t == 3, False, {}


@pytest.fixture(scope="module")
def toy_agent():
    return make_toy_agent()


@pytest.mark.slow
def test_sac_over_the_latent_finds_the_rare_mode_that_bc_visits_one_time_in_five(toy_agent):
    from stable_baselines3 import SAC

    bc = mean_reward(lambda obs: toy_agent.predict(obs)[0])
    assert bc < 0.2  # BC keeps the rare mode (test_agent.py) but samples it rarely: 2.5%
    # That mode lies in the latent's tail (near z = -1.5 to -2), so the bound is wider
    # than DSRL's 1.5 here.
    env = LatentSteeringEnv(ToyModesEnv(), toy_agent, latent_bound=2.5)
    model = SAC("MlpPolicy", env, seed=0, learning_starts=100, learning_rate=1e-3,
                device="cpu")
    model.learn(3000)
    steered = SteeredAgent(toy_agent, model, latent_bound=2.5)
    assert mean_reward(lambda obs: steered.predict(obs, deterministic=True)[0]) >= 0.9


@pytest.mark.slow
def test_dqn_over_a_codebook_of_prior_latents_finds_the_rare_mode(toy_agent):
    from stable_baselines3 import DQN

    from imle_agents.finetune.train import DQN_OPTIONS

    env = CodebookSteeringEnv(ToyModesEnv(), toy_agent, n_latents=64)
    assert env.action_space == spaces.Discrete(64)
    options = {**DQN_OPTIONS, "batch_size": 64, "learning_rate": 1e-3}
    model = DQN("MlpPolicy", env, seed=0, device="cpu", **options).learn(3000)
    steered = SteeredAgent(toy_agent, model, "codebook", codebook=env.codebook)
    reached = mean_reward(lambda obs: steered.predict(obs, deterministic=True)[0])
    # The most a choice among these 64 latents can earn: the best index for each x.
    hits = np.zeros((200, 64), bool)
    for i in range(200):
        for k in range(64):
            env.reset(seed=i)
            hits[i, k] = env.step(k)[1] > 0
    best = hits.any(axis=1).mean()
    assert best > 0.8 and reached >= best - 0.05


@pytest.mark.slow
def test_dqn_picking_one_latent_per_episode_finds_the_rare_mode(toy_agent):
    from stable_baselines3 import DQN

    from imle_agents.finetune.train import DQN_OPTIONS

    env = EpisodeCodebookEnv(ToyModesEpisodes(), toy_agent, n_latents=64)
    obs, _ = env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(0)
    assert terminated and not truncated and info["env_steps"] == 3
    assert reward == sum(info["step_rewards"]) and len(info["step_rewards"]) == 3
    options = {**DQN_OPTIONS, "batch_size": 64, "learning_rate": 1e-3}
    model = DQN("MlpPolicy", env, seed=0, device="cpu", **options).learn(3000)  # episodes
    steered = SteeredAgent(toy_agent, model, "episode", codebook=env.codebook)
    calls = []
    predict = model.predict
    model.predict = lambda *a, **k: calls.append(1) or predict(*a, **k)
    toy, total = ToyModesEpisodes(), 0.0
    for i in range(100):
        obs, _ = toy.reset(seed=i)
        for t in range(3):
            action, _ = steered.predict(obs, episode_start=[t == 0], deterministic=True)
            obs, reward, *_ = toy.step(action)
            total += reward
    assert len(calls) == 100  # one choice per episode, held for its three steps
    hits = np.zeros((100, 64), bool)  # the most a per-episode choice can earn
    for i in range(100):
        for k in range(64):
            env.reset(seed=i)
            hits[i, k] = env.step(k)[1] == 3
    assert hits.any(axis=1).mean() > 0.8 and total / 300 >= hits.any(axis=1).mean() - 0.05


def test_an_episode_step_plays_the_codebook_latent_to_the_end_of_the_episode():
    agent = IMLEAgent.load(CKPT, device="cpu")
    per_episode = EpisodeCodebookEnv(imle_gym.make("imle/PushT-v0"), agent, n_latents=8)
    per_chunk = CodebookSteeringEnv(imle_gym.make("imle/PushT-v0"), agent, n_latents=8)
    np.testing.assert_array_equal(per_episode.codebook, per_chunk.codebook)
    per_episode.reset(seed=5)
    _, reward, terminated, truncated, info = per_episode.step(3)
    per_chunk.reset(seed=5)
    rewards, steps, done = [], 0, False
    while not done:
        _, r, term, trunc, chunk_info = per_chunk.step(3)
        rewards.append(r)
        steps += chunk_info["env_steps"]
        done = term or trunc
    assert terminated and not truncated
    assert info["env_steps"] == steps == 300 and info["episode_truncated"] != term
    assert reward == pytest.approx(sum(rewards))


def test_both_wrappers_pass_the_env_checkers():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    agent = IMLEAgent.load(CKPT, device="cpu")
    for wrapper in (LatentSteeringEnv, CodebookSteeringEnv, EpisodeCodebookEnv, ResidualEnv,
                    ChunkResidualEnv):
        env = wrapper(imle_gym.make("imle/PushT-v0"), agent)
        check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=False)
    assert LatentSteeringEnv(imle_gym.make("imle/PushT-v0"), agent).action_space.shape == (32,)


@pytest.mark.parametrize("wrapper", [LatentSteeringEnv, ChunkResidualEnv])
def test_a_termination_inside_a_chunk_ends_the_step_with_the_rewards_so_far(wrapper):
    env = wrapper(EndsAtThirdStep(), IMLEAgent.load(CKPT, device="cpu"))
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
    assert terminated and info["env_steps"] == 3 and info["step_rewards"] == [1.0] * 3
    assert reward == 3.0


def test_the_chunk_rewards_pay_the_sum_the_gain_in_the_best_or_the_change():
    from imle_agents.finetune.latent import ChunkReward

    steps = [[0.2, 0.5, 0.4], [0.3, 0.45]]
    paid = {}
    for kind in ("sum", "progress", "delta"):
        reward = ChunkReward(kind, scale=10.0)
        paid[kind] = [reward(r) for r in steps]
    assert paid["sum"] == pytest.approx([1.1, 0.75])
    assert paid["progress"] == pytest.approx([5.0, 0.0])  # the best stays 0.5
    assert paid["delta"] == pytest.approx([4.0, 0.5])  # 0 -> 0.4 -> 0.45: the final 4.5


class PaysEachGoalOnce(EndsAtThirdStep):
    """UR3's kind of reward: 1 on the step a goal is reached (steps 1 and 3), else 0."""

    metadata = {"render_modes": [], "reward_kind": "events"}

    def step(self, action):
        obs, _, terminated, truncated, info = super().step(action)
        return obs, float(self.t in (1, 3)), terminated, truncated, info


def test_the_auto_reward_pays_every_goal_where_the_env_pays_each_event_once():
    from imle_agents.finetune.latent import ChunkReward, resolve_reward

    # progress would pay the first goal only: the best step reward stays 1
    assert ChunkReward("progress")([1.0, 0.0, 1.0]) == 10.0
    assert ChunkReward("events")([1.0, 0.0, 1.0]) == 20.0
    assert resolve_reward("auto", imle_gym.make("imle/PushT-v0")) == "progress"
    assert resolve_reward("auto", PaysEachGoalOnce()) == "events"
    assert resolve_reward("auto", EndsAtThirdStep()) == "sum"  # an env that says nothing
    assert resolve_reward("delta", PaysEachGoalOnce()) == "delta"  # explicit wins
    env = LatentSteeringEnv(PaysEachGoalOnce(), IMLEAgent.load(CKPT, device="cpu"))
    env.reset(seed=0)
    assert env.step(np.zeros(env.action_space.shape, np.float32))[1] == 20.0
    with pytest.raises(InvalidInput, match="reward must be one of"):
        resolve_reward("goals", PaysEachGoalOnce())


def test_every_env_of_the_pack_says_what_kind_of_reward_it_pays():
    from gymnasium.envs.registration import load_env_creator

    from imle_agents.finetune.latent import tracked_metric

    kinds = {env_id: load_env_creator(entry).metadata.get("reward_kind")
             for env_id, (entry, *_rest) in imle_gym.ENVS.items()
             if env_id != "imle/RealRobot-v0" and _importable(entry)}
    assert kinds["imle/PushT-v0"] == "level"
    assert all(kind in ("level", "events") for kind in kinds.values()), kinds
    assert tracked_metric({"reward_kind": "events"}) == "mean_return"  # UR3: goals/episode
    assert tracked_metric(imle_gym.make("imle/PushT-v0").metadata) == "score"


def _importable(entry_point: str) -> bool:
    import importlib

    try:
        importlib.import_module(entry_point.split(":")[0])
    except ImportError:  # an extra that is not installed (robosuite in the main venv)
        return False
    return True


def test_the_chunk_residual_moves_the_zero_latent_chunk_by_the_bounded_correction():
    agent = IMLEAgent.load(CKPT, device="cpu")
    env = ChunkResidualEnv(imle_gym.make("imle/PushT-v0"), agent, scale=0.1)
    assert env.action_space.shape == (agent.config.action_horizon * 2,)
    obs, _ = env.reset(seed=0)
    base = env._base.copy()
    half = (agent.action_space.high - agent.action_space.low) / 2
    np.testing.assert_allclose(obs[-base.size:], ((base - agent.action_space.low) / half - 1)
                               .ravel(), atol=1e-5)
    push = np.tile([1.0, -0.5], len(base)).astype(np.float32)
    info = env.step(push)[-1]
    expected = np.clip(base + 0.1 * half * np.array([1.0, -0.5]), agent.action_space.low,
                       agent.action_space.high)
    np.testing.assert_allclose(info["executed_actions"], expected, rtol=1e-6)
    env.reset(seed=0)
    info = env.step(np.full(env.action_space.shape, 5.0, np.float32))[-1]  # clipped to 1
    assert np.all(info["executed_actions"] - base <= 0.1 * half + 1e-3)


@pytest.mark.parametrize("method", ["latent", "codebook", "episode", "residual",
                                    "chunk-residual"])
def test_steered_agent_save_and_load_act_the_same(tmp_path, method):
    from stable_baselines3 import DQN, SAC

    agent = IMLEAgent.load(CKPT, device="cpu")
    wrapper = {"latent": LatentSteeringEnv, "codebook": CodebookSteeringEnv,
               "episode": EpisodeCodebookEnv, "residual": ResidualEnv,
               "chunk-residual": ChunkResidualEnv}[method]
    env = wrapper(imle_gym.make("imle/PushT-v0"), agent)
    discrete = method in ("codebook", "episode")
    model = (DQN if discrete else SAC)("MlpPolicy", env, seed=0, learning_starts=0,
                                       device="cpu")
    model.learn(2 if method == "episode" else 10)  # an episode step is 300 env steps
    steered = SteeredAgent(agent, model, method, codebook=getattr(env, "codebook", None))
    loaded = SteeredAgent.load(steered.save(tmp_path / "steered.zip"))
    env = imle_gym.make("imle/PushT-v0")
    obs, _ = env.reset(seed=3)
    for _ in range(10):  # across a re-plan
        a, _ = steered.predict(obs, deterministic=True)
        b, _ = loaded.predict(obs, deterministic=True)
        np.testing.assert_array_equal(a, b)
        obs = env.step(a)[0]


def test_bad_input_is_refused_clearly():
    agent = IMLEAgent.load(CKPT, device="cpu")
    with pytest.raises(InvalidInput, match="spaces"):
        LatentSteeringEnv(imle_gym.make("imle/PushT-v0", obs_type="keypoints"), agent)
    env = LatentSteeringEnv(imle_gym.make("imle/PushT-v0"), agent)
    env.reset(seed=0)
    with pytest.raises(InvalidInput, match="latent has shape"):
        env.step(np.zeros(5, np.float32))
    with pytest.raises(InvalidInput, match="NaN"):
        env.step(np.full(32, np.nan, np.float32))
    chunk_residual = ChunkResidualEnv(imle_gym.make("imle/PushT-v0"), agent)
    chunk_residual.reset(seed=0)
    with pytest.raises(InvalidInput, match="NaN"):
        chunk_residual.step(np.full(chunk_residual.action_space.shape, np.nan, np.float32))
    with pytest.raises(InvalidInput, match="residual has shape"):
        chunk_residual.step(np.zeros(3, np.float32))
    per_step = ResidualEnv(imle_gym.make("imle/PushT-v0"), agent)
    per_step.reset(seed=0)
    with pytest.raises(InvalidInput, match="NaN"):
        per_step.step(np.full(per_step.action_space.shape, np.nan, np.float32))
    with pytest.raises(InvalidInput, match="residual has shape"):
        per_step.step(np.zeros(3, np.float32))
    codebook = CodebookSteeringEnv(imle_gym.make("imle/PushT-v0"), agent, n_latents=4)
    codebook.reset(seed=0)
    with pytest.raises(InvalidInput, match="outside 0..3"):
        codebook.step(4)
    from imle_agents.finetune import finetune
    with pytest.raises(InvalidInput, match="needs one of --algo dqn/ppo"):
        finetune(CKPT, "unused", method="codebook", algo="sac")
    with pytest.raises(InvalidInput, match="needs one of --algo dqn/ppo"):
        finetune(CKPT, "unused", method="episode", algo="td3")
    with pytest.raises(InvalidInput, match="would all go to the warm start"):
        finetune(CKPT, "unused", env_steps=1000, warm_start_steps=2000)
    fresh = IMLEAgent("MlpPolicy", imle_gym.make("imle/PushT-v0"))
    with pytest.raises(InvalidInput, match="untrained"):
        LatentSteeringEnv(imle_gym.make("imle/PushT-v0"), fresh)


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


def test_a_method_is_one_registered_object_that_every_part_uses(tmp_path):
    """A new method is one Method object: finetune, SteeredAgent, the CLI's choices and
    help all take it from the registry (here a latent method with a tighter bound)."""
    from imle_agents.cli import build_parser
    from imle_agents.finetune import finetune, methods
    from imle_agents.finetune.methods import latent

    assert methods.names()[:3] == ["latent", "chunk-residual", "codebook"]
    assert methods.get("episode").defaults["gradient_steps"] == 16
    with pytest.raises(InvalidInput, match="unknown fine-tuning method 'nope'.*'latent'"):
        methods.get("nope")
    tight = dataclasses.replace(methods.get("latent"), name="tight-latent",
                                help="latents within 0.5", algorithms=("td3",))
    assert isinstance(tight, latent.LatentMethod)
    methods.register(tight)
    try:
        help_text = build_parser()._subparsers._group_actions[0].choices["finetune"] \
            .format_help()
        assert "tight-latent: latents within 0.5" in " ".join(help_text.split())
        log = finetune(CKPT, tmp_path / "ft", method="tight-latent", env_steps=200,
                       eval_freq=200, eval_episodes=1, warm_start_steps=5, latent_bound=0.5,
                       progress_bar=False)
        assert log["points"][-1]["env_steps"] >= 200
        steered = SteeredAgent.load(tmp_path / "ft/last.zip")
        assert steered.method == "tight-latent"
    finally:
        methods._REGISTRY.pop("tight-latent")


def test_the_batched_residual_vector_acts_as_one_residual_env_per_env():
    """Env 0 of the batched vector sees what a lone ResidualEnv sees (same seed, same
    residuals): the agent batched over the vector plans as it plans alone."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from imle_agents.finetune.batched import BatchedResidualVecEnv

    agent = IMLEAgent.load(CKPT)
    lone = ResidualEnv(imle_gym.make("imle/PushT-v0"), agent, scale=0.2)
    batched = BatchedResidualVecEnv(DummyVecEnv([lambda: imle_gym.make("imle/PushT-v0")] * 3),
                                    agent, scale=0.2)
    assert batched.observation_space == lone.observation_space
    batched.seed(7)
    rl_batch = batched.reset()
    rl_lone, _ = lone.reset(seed=7)
    np.testing.assert_allclose(rl_batch[0], rl_lone, rtol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(20):
        residual = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        rl_batch, rewards, dones, infos = batched.step(residual)
        rl_lone, reward, *_, info = lone.step(residual[0])
        # One generator pass for the batch rounds a little differently from a pass of one.
        np.testing.assert_allclose(infos[0]["executed_action"], info["executed_action"],
                                   rtol=1e-5)
        np.testing.assert_allclose(rl_batch[0], rl_lone, rtol=1e-5, atol=1e-5)
        assert rewards[0] == pytest.approx(reward, abs=1e-5)
    with pytest.raises(InvalidInput, match="NaN"):
        batched.step(np.full((3, 2), np.nan, np.float32))


def test_residual_ppo_trains_over_a_batched_vector(tmp_path):
    from imle_agents.finetune import finetune

    log = finetune(CKPT, tmp_path / "ft", method="residual", algo="ppo", n_envs=4,
                   env_steps=2_048, eval_freq=2_048, eval_episodes=1, progress_bar=False)
    assert log["points"][-1]["env_steps"] >= 2_048
    steered = SteeredAgent.load(tmp_path / "ft/last.zip")
    assert steered.method == "residual"


@pytest.mark.slow
def test_dsrl_na_learns_the_chunk_critic_and_finds_the_rare_mode(toy_agent):
    """SAC over the latent with DSRL-NA's critic on executed chunks (the latent critic
    distilled from it) steers the toy to its rare mode, as plain SAC does."""
    from imle_agents.finetune.dsrl import ChunkDecoder, NoiseAliasedSAC

    env = LatentSteeringEnv(ToyModesEnv(), toy_agent, latent_bound=2.5)
    # A fixed entropy coefficient: with SB3's automatic one it takes 3,000 steps, as
    # plain SAC does above; here 1.0 from 800 steps on (2026-12-22).
    model = NoiseAliasedSAC("MlpPolicy", env, chunk_dim=1, seed=0, learning_starts=100,
                            learning_rate=1e-3, ent_coef=0.05, device="cpu")
    model.attach(ChunkDecoder(toy_agent, latent_bound=2.5))
    model.learn(1000)
    steered = SteeredAgent(toy_agent, model, latent_bound=2.5)
    assert mean_reward(lambda obs: steered.predict(obs, deterministic=True)[0]) >= 0.9


def test_the_chunk_decoder_makes_the_chunks_the_env_executes():
    """What DSRL-NA's critic is trained on (info["chunk"], from the env) and what it is
    queried with (ChunkDecoder, from the RL observation) are the same chunk."""
    import torch

    from imle_agents.finetune.dsrl import ChunkDecoder

    agent = IMLEAgent.load(CKPT, device="cpu")
    env = LatentSteeringEnv(imle_gym.make("imle/PushT-v0"), agent)
    decoder = ChunkDecoder(agent, latent_bound=env.latent_bound)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(3):
        z = rng.uniform(-1.5, 1.5, env.action_space.shape).astype(np.float32)
        decoded = decoder(torch.as_tensor(obs)[None], torch.as_tensor(z / 1.5)[None])
        obs, _, _, _, info = env.step(z)
        assert info["chunk"].shape == (8 * 2,)
        np.testing.assert_allclose(decoded[0].numpy(), info["chunk"], atol=1e-5)


def test_the_dsrl_presets_fill_what_is_not_given_and_run(tmp_path):
    from imle_agents.finetune import finetune
    from imle_agents.finetune.config import FinetuneConfig

    dsrl = FinetuneConfig.preset("dsrl")
    assert (dsrl.algo, dsrl.net_arch, dsrl.layer_norm, dsrl.gradient_steps, dsrl.n_envs,
            dsrl.target_entropy) == ("sac", (2048, 2048, 2048), True, 20, 4, 0.0)
    small = FinetuneConfig.preset("dsrl-na", net_arch=(32,), gradient_steps=2, n_envs=1,
                                  env_steps=160, eval_freq=160, eval_episodes=1,
                                  warm_start_steps=4)
    assert (small.algo, small.net_arch, small.layer_norm) == ("sac-na", (32,), True)
    with pytest.raises(InvalidInput, match="preset dsrl steers the latent"):
        FinetuneConfig.preset("dsrl", method="codebook")
    with pytest.raises(InvalidInput, match="unknown fine-tuning preset 'dsrlx'"):
        FinetuneConfig.preset("dsrlx")
    log = finetune(CKPT, tmp_path / "ft", small, progress_bar=False)
    assert log["points"][-1]["env_steps"] >= 160
    steered = SteeredAgent.load(tmp_path / "ft/last.zip")
    from imle_agents.finetune.dsrl import LayerNormReLU, NoiseAliasedSAC

    assert type(steered.model) is NoiseAliasedSAC
    assert any(isinstance(m, LayerNormReLU) for m in steered.model.critic.modules())
    # The run resumes with its chunk critic (saved beside SB3's own networks).
    log = finetune(CKPT, tmp_path / "ft", dataclasses.replace(small, env_steps=320),
                   resume=True, progress_bar=False)
    assert log["points"][-1]["env_steps"] >= 320


def test_dsrl_settings_are_refused_where_they_do_not_apply():
    from imle_agents.finetune import finetune

    with pytest.raises(InvalidInput, match="--net-arch and --layer-norm set SAC/TD3"):
        finetune(CKPT, "unused", method="codebook", algo="dqn", layer_norm=True,
                 env_steps=10_000)
    with pytest.raises(InvalidInput, match="--target-entropy is SAC's"):
        finetune(CKPT, "unused", algo="td3", target_entropy=0.0, env_steps=100_000)
    with pytest.raises(InvalidInput, match="sac-na.*drop --n-step"):
        finetune(CKPT, "unused", algo="sac-na", n_step=3, env_steps=100_000)
    with pytest.raises(InvalidInput, match="needs one of --algo sac/td3/ppo, got 'sac-na'"):
        finetune(CKPT, "unused", method="residual", algo="sac-na")
    with pytest.raises(InvalidInput, match="net_arch must be layer widths"):
        finetune(CKPT, "unused", net_arch=(0,))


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
