"""RL fine-tuning through Stable-Baselines3: the wrappers, their rewards, the registered
methods, SteeredAgent, the presets, bad input."""

import dataclasses

import numpy as np
import pytest

import imle_gym
from imle_agents import IMLEAgent
from imle_agents.finetune import (
    ChunkResidualEnv,
    CodebookSteeringEnv,
    EpisodeCodebookEnv,
    LatentSteeringEnv,
    ResidualEnv,
    SteeredAgent,
)
from imle_gym.errors import InvalidInput
from tests.imle_agents.finetune_envs import (
    CKPT,
    EndsAtThirdStep,
    PaysEachGoalOnce,
)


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
