"""The scripted Kitchen expert: it completes the four tasks in the order it draws, the
order is its recorded strategy, every order can be drawn, and the shipped demos replay."""

import itertools
from collections import Counter

import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

import imle_gym  # noqa: E402
from imle_gym.errors import InvalidInput  # noqa: E402
from imle_gym.experts import make_expert  # noqa: E402
from imle_gym.experts.kitchen_expert import SCRIPTED, KitchenExpert  # noqa: E402

ENV_ID = "imle/Kitchen-v0"


def run(expert, seed, **env_kwargs):
    env = imle_gym.make(ENV_ID, **env_kwargs)
    env.reset(seed=seed)
    expert.reset(seed=seed)
    for _ in range(280):
        _, _, terminated, truncated, info = env.step(expert.act(env.unwrapped))
        if terminated or truncated:
            break
    env.close()
    return info


@pytest.mark.parametrize("seed", [3, 10])
def test_completes_all_four_tasks_in_the_order_it_drew(seed):
    expert = make_expert(ENV_ID)
    info = run(expert, seed)
    assert info["is_success"]
    assert " > ".join(info["tasks_completed"]) == expert.strategy


def test_single_task_envs_are_done_quickly():
    for task, limit in [("light switch", 60), ("slide cabinet", 60), ("microwave", 90),
                        ("kettle", 110)]:
        env = imle_gym.make(ENV_ID, tasks=[task])
        env.reset(seed=0)
        expert = KitchenExpert()
        expert.reset(seed=0)
        for _ in range(limit):
            *_, terminated, _, info = env.step(expert.act(env.unwrapped))
            if terminated:
                break
        assert info["tasks_completed"] == [task], task


def test_every_order_of_the_four_tasks_is_drawn_about_equally():
    env = imle_gym.make(ENV_ID).unwrapped
    env.reset(seed=0)
    orders = Counter()
    for seed in range(480):
        expert = KitchenExpert()
        expert.reset(seed=seed)
        expert._start(env)  # draws the order for the env's tasks
        orders[expert.order] += 1
    assert set(orders) == set(itertools.permutations(SCRIPTED))
    assert max(orders.values()) < 2 * 480 / 24


def test_tasks_without_a_script_are_refused_clearly():
    env = imle_gym.make(ENV_ID, tasks=["kettle", "bottom burner"])
    env.reset(seed=0)
    with pytest.raises(InvalidInput, match="bottom burner"):
        KitchenExpert().act(env.unwrapped)


def test_shipped_demos_replay_and_record_their_orders():
    from imle_gym import demos
    from imle_gym.demos.replay import replay
    from imle_gym.demos.shipped import shipped_demos

    ds = demos.load(shipped_demos("kitchen"))
    assert len(ds) == 200 and ds.env_id == ENV_ID
    strategies = Counter(e.attrs["strategy"] for e in ds.episodes)
    assert len(strategies) >= 12 and max(strategies.values()) <= 0.15 * len(ds)
    assert all(e.attrs["success"] for e in ds.episodes)
    report = replay(ds, 3, render=False)
    assert report.max_state_error == 0 and report.replayed_success
    assert np.all(np.abs(ds.episodes[3].actions) <= 1.0)


def test_shipped_dart_demos_are_the_documented_command_and_replay():
    """kitchen_dart_200.hdf5: the expert recorded with 0.1 of action noise (DART)."""
    from imle_gym import demos
    from imle_gym.demos.replay import replay
    from imle_gym.demos.shipped import shipped_demos
    from imle_gym.experts.collect import run_episode

    ds = demos.load(shipped_demos("kitchen_dart"))
    assert len(ds) == 200 and ds.env_id == ENV_ID and ds.success_rate == 1.0
    assert {e.attrs["action_noise"] for e in ds.episodes} == {0.1}
    assert len({e.attrs["strategy"] for e in ds.episodes}) == 24
    seeds = [int(e.attrs["seed"]) for e in ds.episodes]
    assert seeds[0] == 0 and max(seeds) == 276  # 77 of seeds 0..276 failed, as the card says
    # Its first demo is what `imle collect ... --seed 0 --action-noise 0.1` records.
    again = run_episode(ENV_ID, 0, {"obs_type": "state"}, action_noise=0.1)
    np.testing.assert_array_equal(again.executed_actions, ds[0].executed_actions)
    np.testing.assert_array_equal(again.actions, ds[0].actions)
    # Replay plays what was executed, so the noisy demo still reproduces exactly.
    report = replay(ds, 3, render=False)
    assert report.max_state_error == 0 and report.replayed_success
