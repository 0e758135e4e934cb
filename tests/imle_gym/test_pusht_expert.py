import numpy as np
import pytest

from imle_gym.envs.pusht import PushTEnv
from imle_gym.experts import make_expert
from imle_gym.experts.collect import collect, run_episode
from imle_gym.experts.pusht_expert import PushTExpert, keypoint_error


def run(seed, strategy=None, steps=300, expert_seed=None):
    env, expert = PushTEnv(), PushTExpert()
    env.reset(seed=seed)
    expert.reset(seed=seed if expert_seed is None else expert_seed, strategy=strategy)
    actions, info = [], {}
    for _ in range(steps):
        actions.append(expert.act(env.get_state()))
        _, _, terminated, _, info = env.step(actions[-1])
        if terminated:
            break
    return np.array(actions), info


def test_expert_solves_test_seeds():
    solved = [run(seed)[1]["is_success"] for seed in range(100000, 100006)]
    assert sum(solved) >= 5


def test_expert_is_reproducible_from_its_seed():
    a, _ = run(3, steps=60)
    b, _ = run(3, steps=60)
    np.testing.assert_array_equal(a, b)


def test_the_two_strategies_differ():
    between, within = [], []
    for seed in range(100000, 100006):
        left, _ = run(seed, "left", steps=40)
        right, _ = run(seed, "right", steps=40)
        left_again, _ = run(seed, "left", steps=40, expert_seed=seed + 77)
        between.append(np.linalg.norm(left - right, axis=1).mean())
        within.append(np.linalg.norm(left - left_again, axis=1).mean())
    # Over the first 40 actions the two strategies are far apart (the disc is 30 px
    # wide), much farther than two plans of one strategy that differ in tie-breaks.
    assert np.median(between) > 25 and np.median(between) > 5 * np.median(within), (between, within)


def test_shipped_demos_hold_both_strategies(pusht_demos):
    strategies = [e.attrs["strategy"] for e in pusht_demos]
    share = strategies.count("left") / len(strategies)
    assert 0.3 <= share <= 0.7
    assert len(pusht_demos) == 200 and pusht_demos.success_rate == 1.0


def test_collect_records_consistent_episodes():
    episodes = list(collect("imle/PushT-v0", 2, seed=5, workers=1, progress_bar=False))
    assert [e.attrs["seed"] for e in episodes] == [5, 6]
    for ep in episodes:
        ep.check()
        assert ep.success and ep.dones[-1] == 1 and ep.states.shape == (len(ep), 10)
        assert ep.attrs["strategy"] in ("left", "right")
        # obs[t] is the observation the action at t was chosen from
        np.testing.assert_allclose(ep.obs["state"][:, :2], ep.states[:, :2], atol=1e-3)


def test_pixel_episodes_record_images():
    ep = run_episode("imle/PushT-v0", 100000, {"obs_type": "pixels_agent_pos"})
    assert ep.obs["pixels"].shape == (len(ep), 96, 96, 3)
    assert ep.obs["agent_pos"].shape == (len(ep), 2)


def test_keypoint_error_is_zero_at_goal_only():
    from imle_gym.envs.pusht.physics import GOAL_POSE

    assert keypoint_error(GOAL_POSE) == pytest.approx(0.0, abs=1e-9)
    assert keypoint_error(GOAL_POSE + [10, 0, 0]) == pytest.approx(10.0)


def test_unknown_env_has_no_expert():
    with pytest.raises(KeyError, match="no scripted expert"):
        make_expert("imle/Nothing-v0")
    # A task without one (the real robot) names what to record or train from instead.
    with pytest.raises(KeyError, match="teleoperation.*imle train --demos FILE"):
        make_expert("imle/RealRobot-v0")
