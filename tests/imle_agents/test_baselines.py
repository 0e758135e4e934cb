import gymnasium as gym
import numpy as np
import pytest
import torch

import imle_gym  # noqa: F401
from imle_agents import DiffusionAgent, FlowMatchingAgent, IMLEAgent
from imle_agents.diffusion import squared_cosine_alphas_cumprod

TINY = {"down_dims": (16, 32), "n_groups": 4, "batch_size": 8, "warmup_steps": 1,
        "timestep_embed_dim": 8}


@pytest.mark.parametrize("cls, extra", [
    (DiffusionAgent, {"n_train_steps": 10, "n_inference_steps": 10}),
    (DiffusionAgent, {"n_train_steps": 10, "n_inference_steps": 3, "sampler": "ddim"}),
    (FlowMatchingAgent, {"n_inference_steps": 2}),
])
def test_baselines_share_the_api(cls, extra, pusht_demos, tmp_path):
    env = gym.make("imle/PushT-v0")
    agent = cls("MlpPolicy", env, seed=0, **TINY, **extra)
    agent.learn(pusht_demos.subset(3, seed=0), n_steps=3)
    obs = np.stack([env.reset(seed=s)[0] for s in range(2)])
    actions, state = agent.predict(obs, deterministic=True, episode_start=np.ones(2))
    assert actions.shape == (2, 2) and env.action_space.contains(actions[0])
    assert agent.sample(obs[0], n=3).shape == (3, 16, 2)
    # A seed repeats the proposals, DDPM's per-step noise included.
    np.testing.assert_array_equal(agent.sample(obs[0], n=3, seed=5),
                                  agent.sample(obs[0], n=3, seed=5))
    loaded = cls.load(agent.save(tmp_path / "a.zip"), env=env)
    again, _ = loaded.predict(obs, deterministic=True, episode_start=np.ones(2))
    np.testing.assert_array_equal(actions, again)
    with pytest.raises(ValueError, match=f"{cls.__name__}.load"):
        IMLEAgent.load(tmp_path / "a.zip")


def test_ddim_and_flow_map_latents_deterministically(pusht_demos):
    env = gym.make("imle/PushT-v0")
    obs = env.reset(seed=0)[0]
    z = np.random.default_rng(0).normal(size=(4, 16, 2)).astype(np.float32)
    for agent in (DiffusionAgent("MlpPolicy", env, sampler="ddim", n_inference_steps=5, **TINY),
                  FlowMatchingAgent("MlpPolicy", env, **TINY)):
        agent.learn(pusht_demos.subset(2), n_steps=1)
        np.testing.assert_array_equal(agent.generate(obs, z), agent.generate(obs, z))


def test_squared_cosine_schedule():
    ac = squared_cosine_alphas_cumprod(100)
    assert ac.shape == (100,) and torch.all(ac[1:] < ac[:-1])
    assert 0.99 < ac[0] <= 1 and ac[-1] < 1e-3


def test_sampler_settings_are_checked():
    env = gym.make("imle/PushT-v0")
    with pytest.raises(ValueError, match="ddim"):
        DiffusionAgent("MlpPolicy", env, n_inference_steps=10)
