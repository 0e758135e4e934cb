"""imle/UR3BlockPush-v0: API checks, reproducibility, state restore, stability, expert."""

import numpy as np
import pytest

import imle_gym  # noqa: E402
from imle_gym.experts import make_expert  # noqa: E402

ENV_ID = "imle/UR3BlockPush-v0"


@pytest.mark.parametrize("obs_type", ["state", "pixels", "pixels_agent_pos"])
def test_passes_gymnasium_and_sb3_env_checkers(obs_type):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = imle_gym.make(ENV_ID, obs_type=obs_type)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped)
    env.close()


def test_seed_reproduces_and_state_restores_exactly():
    env = imle_gym.make(ENV_ID)
    rng = np.random.default_rng(0)
    actions = rng.uniform(env.action_space.low, env.action_space.high, (30, 2))
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=7)
        runs.append([obs] + [env.step(a)[0] for a in actions])
    np.testing.assert_array_equal(np.array(runs[0]), np.array(runs[1]))
    env.reset(seed=7)
    for a in actions[:10]:
        env.step(a)
    state = env.unwrapped.get_state()
    after = [env.step(a)[0] for a in actions[10:]]
    env.reset(options={"reset_to_state": state})
    replayed = [env.step(a)[0] for a in actions[10:]]
    np.testing.assert_array_equal(np.array(after), np.array(replayed))
    with pytest.raises(ValueError, match="reset_to_state"):
        env.reset(options={"reset_to_state": state[:-1]})


def test_random_actions_raise_no_mujoco_warnings_or_nan():
    env = imle_gym.make(ENV_ID)
    warnings = np.zeros(len(env.unwrapped.data.warning), dtype=int)
    for episode in range(20):
        obs, _ = env.reset(seed=episode)
        env.action_space.seed(episode)
        for _ in range(60):
            obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            assert np.all(np.isfinite(obs))
            if terminated:
                break
        warnings += [w.number for w in env.unwrapped.data.warning]
        assert np.all(np.isfinite(env.unwrapped.data.qacc))
    assert warnings.sum() == 0, f"MuJoCo warnings: {warnings}"


def test_rejects_bad_actions():
    env = imle_gym.make(ENV_ID)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.2]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))


def test_pixels_show_the_scene_headless():
    env = imle_gym.make(ENV_ID, obs_type="pixels", render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    frame = env.render()
    assert obs.shape == (96, 96, 3) and frame.shape == (256, 256, 3)
    assert obs.std() > 5  # table, blocks and goals are visible, not a blank frame
    env.close()


def test_an_angled_second_camera_sees_the_blocks_from_another_side():
    env = imle_gym.make(ENV_ID, obs_type="pixels_agent_pos", cameras=("top", "angled"))
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"pixels", "pixels_angled", "agent_pos"}
    assert env.observation_space["pixels_angled"].shape == (96, 96, 3)
    top, angled = obs["pixels"].astype(int), obs["pixels_angled"].astype(int)
    assert angled.std() > 5 and np.abs(top - angled).mean() > 10
    # The red and the blue block are both in view of the angled camera.
    red = (angled[..., 0] > 150) & (angled[..., 1] < 100) & (angled[..., 2] < 100)
    blue = (angled[..., 2] > 150) & (angled[..., 0] < 100)
    assert red.sum() > 3 and blue.sum() > 3
    env.close()
    with pytest.raises(ValueError, match="cameras"):
        imle_gym.make(ENV_ID, obs_type="pixels_agent_pos", cameras=("side",))
    with pytest.raises(ValueError, match="one image"):
        imle_gym.make(ENV_ID, obs_type="pixels", cameras=("top", "angled"))


def test_expert_solves_seeds_and_both_orders_occur():
    from imle_gym.experts.collect import run_episode

    episodes = [run_episode(ENV_ID, seed) for seed in range(100000, 100010)]
    assert sum(e.attrs["success"] for e in episodes) >= 9
    orders = {e.attrs["strategy"] for e in episodes}
    assert orders == {"block_0_first", "block_1_first"}
    reward = [e.rewards.sum() for e in episodes if e.attrs["success"]]
    assert all(r == 2.0 for r in reward)  # +1 per goal, once each


def test_expert_order_is_the_first_block_to_reach_a_goal():
    env = imle_gym.make(ENV_ID)
    expert = make_expert(ENV_ID)
    for first in (0, 1):
        obs, _ = env.reset(seed=3)
        expert.reset(seed=3, first=first)
        info, done = {}, False
        while not done:
            obs, _, terminated, truncated, info = env.step(expert.act(obs))
            done = terminated or truncated
        assert info["is_success"] and info["order"][0] == first
