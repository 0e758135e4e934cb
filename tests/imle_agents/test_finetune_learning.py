"""What RL fine-tuning finds on the toy of two modes, where behaviour cloning visits the
rare rewarded one a fifth of the time: SAC over the latent, DQN over a codebook, one
latent per episode, DSRL-NA."""

import numpy as np
import pytest
from gymnasium import spaces

from imle_agents.bench.toy import ToyModesEnv, mean_reward
from imle_agents.bench.toy import toy_agent as make_toy_agent
from imle_agents.finetune import (
    CodebookSteeringEnv,
    EpisodeCodebookEnv,
    LatentSteeringEnv,
    SteeredAgent,
)
from tests.imle_agents.finetune_envs import ToyModesEpisodes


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
