"""imle/Kitchen-v0: spaces, D4RL's observation layout, first-time task rewards, exact state
restore, start states, MuJoCo stability and bad input."""

import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

import imle_gym  # noqa: E402
from imle_gym.errors import InvalidInput  # noqa: E402

ENV_ID = "imle/Kitchen-v0"


@pytest.mark.parametrize("kwargs", [{}, {"obs_type": "qpos", "goal_in_obs": True},
                                    {"obs_type": "pixels_agent_pos", "obs_size": 32}])
def test_passes_gymnasiums_checker(kwargs):
    from gymnasium.utils.env_checker import check_env

    env = imle_gym.make(ENV_ID, **kwargs)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_passes_sb3s_checker():
    from stable_baselines3.common.env_checker import check_env

    check_env(imle_gym.make(ENV_ID).unwrapped, warn=False)


def test_qpos_with_goal_is_d4rls_60_value_observation():
    env = imle_gym.make(ENV_ID, obs_type="qpos", goal_in_obs=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (60,)
    inner = env.unwrapped
    np.testing.assert_allclose(obs[:9], inner.data.qpos[:9], atol=0.05)  # noisy robot qpos
    np.testing.assert_allclose(obs[9:30], inner.data.qpos[9:30], atol=0.01)
    goal = obs[30:]
    assert goal[22] == pytest.approx(-0.75)  # microwave door
    np.testing.assert_allclose(goal[23:26], [-0.23, 0.75, 1.62], rtol=1e-6)  # kettle
    assert goal[11] == 0 and goal[12] == 0  # the bottom burner is not a task here
    state, _ = imle_gym.make(ENV_ID).reset(seed=0)
    assert state.shape == (59,)


def test_restoring_a_state_continues_exactly():
    env = imle_gym.make(ENV_ID)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (30, 9)).astype(np.float32)
    states, observations = [env.unwrapped.get_state()], [obs]
    for action in actions:
        obs, *_ = env.step(action)
        states.append(env.unwrapped.get_state())
        observations.append(obs)
    obs, _ = env.reset(options={"reset_to_state": states[10]})
    np.testing.assert_array_equal(obs, observations[10])
    for action in actions[10:]:
        obs, *_ = env.step(action)
    np.testing.assert_array_equal(env.unwrapped.get_state(), states[-1])
    np.testing.assert_array_equal(obs, observations[-1])


def with_task_done(env, state, task):
    inner = env.unwrapped
    index = inner._indices[task]
    state = state.copy()
    state[index] = inner._goals[task]
    return state


def test_each_task_pays_once_and_all_tasks_end_the_episode():
    env = imle_gym.make(ENV_ID)
    env.reset(seed=0)
    state = with_task_done(env, env.unwrapped.get_state(), "microwave")
    env.reset(options={"reset_to_state": state})
    hold = env.unwrapped.hold_action()
    _, reward, terminated, _, info = env.step(hold)
    assert reward == 1.0 and info["tasks_completed"] == ["microwave"] and not terminated
    _, reward, *_ = env.step(hold)
    assert reward == 0.0
    state = env.unwrapped.get_state()
    for task in ("light switch", "slide cabinet"):
        state = with_task_done(env, state, task)
    env.reset(options={"reset_to_state": state})
    assert env.unwrapped.completed == ["microwave"]  # restored with the state
    _, reward, terminated, _, info = env.step(hold)
    assert reward == 2.0 and info["tasks_completed"] == ["microwave", "light switch",
                                                         "slide cabinet"]
    env.reset(options={"reset_to_state": with_task_done(env, env.unwrapped.get_state(),
                                                        "kettle")})
    _, reward, terminated, _, info = env.step(hold)
    assert reward == 1.0 and terminated and info["is_success"]


def test_the_start_is_fixed_unless_start_noise_is_set():
    fixed = imle_gym.make(ENV_ID)
    noisy = imle_gym.make(ENV_ID, start_noise=0.1)
    qpos = {}
    for name, env in (("fixed", fixed), ("noisy", noisy)):
        qpos[name] = []
        for seed in (0, 1, 0):
            env.reset(seed=seed)
            qpos[name].append(env.unwrapped.data.qpos.copy())
    np.testing.assert_array_equal(qpos["fixed"][0], qpos["fixed"][1])
    assert np.abs(qpos["noisy"][0] - qpos["noisy"][1])[:7].max() > 0.01
    assert np.abs(qpos["noisy"][0] - qpos["noisy"][1])[:7].max() <= 0.2
    np.testing.assert_array_equal(qpos["noisy"][0], qpos["noisy"][2])
    np.testing.assert_array_equal(qpos["noisy"][0][7:], qpos["fixed"][0][7:])


def test_random_actions_raise_no_mujoco_warnings_or_nan():
    env = imle_gym.make(ENV_ID)
    warnings = np.zeros(len(env.unwrapped.data.warning), dtype=int)
    for episode in range(8):
        env.reset(seed=episode)
        env.action_space.seed(episode)
        for _ in range(100):
            obs, *_ = env.step(env.action_space.sample())
            assert np.all(np.isfinite(obs))
        warnings += [w.number for w in env.unwrapped.data.warning]
    assert warnings.sum() == 0, f"MuJoCo warnings: {warnings}"


def test_bad_input_is_refused_by_name():
    with pytest.raises(InvalidInput, match="tasks must be distinct names"):
        imle_gym.make(ENV_ID, tasks=["microwave", "toaster"])
    with pytest.raises(InvalidInput, match="unknown obs_type"):
        imle_gym.make(ENV_ID, obs_type="rgbd")
    env = imle_gym.make(ENV_ID)
    env.reset(seed=0)
    with pytest.raises(InvalidInput, match=r"shape \(9,\)"):
        env.step(np.zeros(7))
    with pytest.raises(InvalidInput, match="reset_to_state must be"):
        env.reset(options={"reset_to_state": np.zeros(5)})
