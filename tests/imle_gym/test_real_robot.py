"""imle/RealRobot-v0 against a SimDriver server on loopback: the protocol, the env, safety."""

import time

import gymnasium as gym
import numpy as np
import pytest

import imle_gym
from imle_gym.real import (
    RobotRefused,
    SafetyLimits,
    SimDriver,
    UnsafeAction,
    protocol,
)
from tests.imle_gym.robot_proxy import TOKEN, connect


# -- protocol --------------------------------------------------------------------------
def test_messages_round_trip_and_refuse_tampering_and_replay():
    token = b"k" * 16
    image = np.arange(96 * 96 * 3, dtype=np.uint8).reshape(96, 96, 3)
    frames = protocol.encode(token, "step", {"x": 1}, {"image": image, "a": np.ones(2)})
    message = protocol.decode(token, frames)
    assert message.kind == "step" and message.fields == {"x": 1}
    np.testing.assert_array_equal(message.arrays["image"], image)
    with pytest.raises(protocol.ProtocolError, match="authentication"):
        protocol.decode(b"other-token-xx", frames)
    altered = list(frames)
    altered[1] = bytes(len(frames[1]))
    with pytest.raises(protocol.ProtocolError, match="authentication"):
        protocol.decode(token, altered)
    cache = protocol.NonceCache()
    cache.check(message.nonce)
    with pytest.raises(protocol.ProtocolError, match="replayed"):
        cache.check(message.nonce)
    with pytest.raises(TypeError, match="dtype"):
        protocol.encode(token, "step", arrays={"o": np.array([object()])})


def test_a_token_is_required(monkeypatch):
    monkeypatch.delenv(protocol.TOKEN_ENV, raising=False)
    with pytest.raises(ValueError, match="IMLE_ROBOT_TOKEN"):
        protocol.resolve_token(None)


# -- the env ---------------------------------------------------------------------------
def test_passes_gymnasium_and_sb3_env_checkers(serve):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    server = serve()
    env = connect(server)
    check_env(env)
    sb3_check_env(env)
    env.close()


def test_gymnasium_check_env_with_its_defaults_on_the_registered_env(serve):
    """check_env makes more envs from the spec (render and close checks) while the first
    is open: each takes over, and the first takes control back when they have left."""
    from gymnasium.utils.env_checker import check_env

    server = serve()
    env = gym.make("imle/RealRobot-v0", address=server.endpoint, token=TOKEN)
    check_env(env.unwrapped)
    env.reset(seed=0)  # the checker's envs closed: the first env controls again
    env.step(env.action_space.sample())
    env.close()


def test_registered_id_and_dict_observations(serve):
    server = serve(driver=SimDriver("imle/PushT-v0", obs_type="pixels_agent_pos"))
    env = imle_gym.make("imle/RealRobot-v0", address=server.endpoint, token=TOKEN)
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert env.unwrapped.observation_time is not None
    env.close()


def test_expert_through_the_proxy_matches_the_env_exactly(serve):
    from imle_gym.experts import make_expert

    server = serve()
    proxy = connect(server)
    direct = imle_gym.make("imle/PushT-v0")
    expert = make_expert("imle/PushT-v0")
    for seed in (100000, 100001):
        rewards = []
        for env in (direct, proxy):
            obs, _ = env.reset(seed=seed)
            expert.reset(seed=seed)
            total, done = [], False
            while not done:
                action = np.asarray(expert.act(obs), np.float32)  # the action space dtype
                obs, reward, terminated, truncated, _ = env.step(action)
                total.append(reward)
                done = terminated or truncated
            rewards.append(total)
        assert rewards[0] == rewards[1]
    proxy.close()


def test_trained_agent_scores_the_same_through_the_proxy(serve, pusht_demos):
    from imle_agents import IMLEAgent
    from imle_agents.evaluation import evaluate

    server = serve()
    agent = IMLEAgent("MlpPolicy", imle_gym.make("imle/PushT-v0"), seed=0, backbone="mlp",
                      mlp_hidden=(64, 64), batch_size=32)
    agent.learn(pusht_demos.subset(5), n_steps=20)
    kwargs = {"address": server.endpoint, "token": TOKEN}
    via_proxy = evaluate(agent, "imle/RealRobot-v0", n_episodes=2, n_envs=1, env_kwargs=kwargs,
                         deterministic=True, progress_bar=False)
    direct = evaluate(agent, "imle/PushT-v0", n_episodes=2, n_envs=1, env_kwargs={},
                      deterministic=True, progress_bar=False)
    np.testing.assert_array_equal(via_proxy.scores, direct.scores)


def test_real_time_mode_paces_steps_and_measures_jitter(serve):
    server = serve(lockstep=False)
    env = connect(server)
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(5):
        env.step(env.action_space.sample())
    assert time.perf_counter() - start > 0.3  # 10 Hz: about 0.5 s
    status = env.status()
    assert status["ticks"] >= 5 and status["steps"] >= 5
    assert 0 <= status["jitter_ms_p50"] <= status["jitter_ms_p99"]  # measured (figures: bench)
    env.close()


# -- safety ----------------------------------------------------------------------------
def test_safety_limits_clip_cap_and_refuse():
    from gymnasium import spaces

    limits = SafetyLimits(spaces.Box(0, 512, (2,), np.float32), max_relative_target=10)
    np.testing.assert_allclose(limits.apply([600, -5], previous=None), [512, 0])
    np.testing.assert_allclose(limits.apply([300, 100], previous=np.array([100, 95.0])),
                               [110, 100])
    for bad in ([np.nan, 1], [np.inf, 1], [1, 2, 3]):
        with pytest.raises(UnsafeAction):
            limits.apply(bad, previous=None)
    assert limits.counters() == {"clipped": 1, "rate_limited": 1, "refused": 3}


def test_server_refuses_nan_and_caps_jumps(serve):
    server = serve(max_relative_target=5.0)
    env = connect(server)
    obs, _ = env.reset(seed=0)
    with pytest.raises(RobotRefused, match="NaN") as err:
        env.step(np.array([np.nan, 1.0], np.float32))
    assert err.value.code == "bad_action"
    obs, *_ = env.step(np.array([511.0, 511.0], np.float32))  # far away: capped
    status = env.status()
    assert status["safety"]["rate_limited"] == 1
    env.close()


def test_emergency_stop_latches_until_explicitly_cleared(serve, caplog):
    server = serve()
    env = connect(server)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    env.emergency_stop()
    for call in (lambda: env.step(env.action_space.sample()), lambda: env.reset(seed=0)):
        with pytest.raises(RobotRefused) as err:  # a reset would move the robot: refused too
            call()
        assert err.value.code == "estop"
    assert env.status()["estopped"] and server.driver.held
    with caplog.at_level("WARNING", logger="imle_gym.real"):
        env.clear_emergency_stop()
    assert "emergency stop cleared by client" in caplog.text
    with pytest.raises(RobotRefused, match="call reset"):  # cleared, but nothing moves yet
        env.step(env.action_space.sample())
    env.reset(seed=0)
    env.step(env.action_space.sample())
    env.close()
