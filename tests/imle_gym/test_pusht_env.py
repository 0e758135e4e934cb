import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import imle_gym
from imle_gym.envs.pusht import OBS_TYPES, PushTEnv
from imle_gym.envs.pusht.physics import GOAL_POSE, STATE_DIM


@pytest.mark.parametrize("obs_type", OBS_TYPES)
def test_gymnasium_check_env(obs_type):
    env = gym.make("imle/PushT-v0", obs_type=obs_type, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)


@pytest.mark.parametrize("obs_type", OBS_TYPES)
def test_sb3_check_env(obs_type):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    sb3_check_env(PushTEnv(obs_type=obs_type), warn=False)


def test_documented_spaces_are_the_real_ones():
    shapes = {"state": (5,), "keypoints": (20,), "pixels": (96, 96, 3)}
    for obs_type, shape in shapes.items():
        env = PushTEnv(obs_type=obs_type)
        assert env.observation_space.shape == shape
        obs, _ = env.reset(seed=0)
        assert obs.shape == shape and obs.dtype == env.observation_space.dtype
    env = PushTEnv(obs_type="pixels_agent_pos")
    assert set(env.observation_space.spaces) == {"pixels", "agent_pos"}
    assert env.action_space.shape == (2,)
    assert gym.spec("imle/PushT-v0").max_episode_steps == 300


def test_seeded_start_matches_diffusion_policy_protocol():
    env = PushTEnv()
    obs, info = env.reset(seed=100000)
    rs = np.random.RandomState(100000)
    agent = [rs.randint(50, 450), rs.randint(50, 450)]
    block = [rs.randint(100, 400), rs.randint(100, 400)]
    np.testing.assert_allclose(obs[:2], agent, atol=1e-4)
    # The block position is set before its angle, as the original evaluation does, so
    # the observed origin moves with the rotation about the centre of gravity.
    assert np.linalg.norm(obs[2:4] - block) < 60
    assert 0 <= obs[4] < 2 * np.pi
    assert set(info) >= {"coverage", "is_success"}


def rollout(env, seed, n=60):
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        obs, reward, *_ = env.step(rng.uniform(0, 512, 2))
        out.append(np.concatenate([obs, [reward]]))
    return np.array(out)


def test_same_seed_same_rollout():
    a = rollout(gym.make("imle/PushT-v0"), 3)
    b = rollout(gym.make("imle/PushT-v0"), 3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, rollout(gym.make("imle/PushT-v0"), 4))


def test_reset_to_state_replays_exactly():
    env = PushTEnv()
    env.reset(seed=7)
    rng = np.random.default_rng(0)
    for _ in range(20):
        env.step(rng.uniform(100, 400, 2))
    state = env.get_state()
    assert state.shape == (STATE_DIM,)
    actions = rng.uniform(100, 400, (30, 2))
    first = [env.step(a)[0] for a in actions]
    other = PushTEnv()
    other.reset(options={"reset_to_state": state})
    np.testing.assert_allclose(other.get_state(), state)
    second = [other.step(a)[0] for a in actions]
    np.testing.assert_allclose(np.array(first), np.array(second), atol=1e-3)


def test_goal_pose_is_success_with_full_reward():
    env = PushTEnv()
    env.reset(options={"reset_to_state": [50, 50, *GOAL_POSE]})
    _, reward, terminated, _, info = env.step(np.array([50.0, 50.0]))
    assert info["coverage"] > 0.99 and info["is_success"]
    assert reward == 1.0 and terminated


def test_hard_pushes_cannot_tunnel_the_block_out_of_the_walls():
    # A pusher rushing from the far side squeezes the T into the left wall; with the
    # original 2-px segment walls 6 of these 108 starts push the T out of the workspace.
    escaped = []
    for angle in np.linspace(0, 2 * np.pi, 12, endpoint=False):
        for block_x in (40, 60, 80):
            for agent_y in (200, 256, 300):
                env = PushTEnv()
                env.reset(options={"reset_to_state": [500, agent_y, block_x, 256, angle]})
                for _ in range(20):
                    env.step(np.array([0.0, 256.0]))
                x, y, _ = env.sim.block_pose
                if not (0 < x < 512 and 0 < y < 512):
                    escaped.append((angle, block_x, agent_y))
    assert not escaped


def test_bad_actions_are_refused_clearly():
    env = PushTEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 3.0]))
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="obs_type"):
        PushTEnv(obs_type="depth")
    with pytest.raises(ValueError, match="reset_to_state"):
        env.reset(options={"reset_to_state": [1.0, 2.0]})
    with pytest.raises(gym.error.Error, match="imle/PushT-v0"):
        imle_gym.make("imle/PushTT-v0")


def test_render_frames_and_pixels():
    env = PushTEnv(obs_type="pixels", render_mode="rgb_array", render_size=200)
    obs, _ = env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (200, 200, 3) and frame.dtype == np.uint8
    assert obs.shape == (96, 96, 3) and len(np.unique(obs.reshape(-1, 3), axis=0)) > 3
