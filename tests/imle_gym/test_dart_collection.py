"""Expert demos recorded with noise injected into what the expert executes (DART): the
labels stay the expert's clean actions, the file keeps what was executed, and replay plays
that, so the recorded states come back exactly."""

import numpy as np
import pytest

from imle_gym import demos
from imle_gym.demos.replay import replay
from imle_gym.errors import InvalidInput
from imle_gym.experts import make_expert
from imle_gym.experts.collect import collect, run_episode

ENV_ID = "imle/UR3BlockPush-v0"


def test_labels_are_the_clean_expert_actions_of_the_noisy_states():
    episode = run_episode(ENV_ID, 100003, {"obs_type": "state"}, action_noise=0.01)
    assert episode.attrs["action_noise"] == 0.01
    assert episode.executed_actions.shape == episode.actions.shape
    gap = np.abs(episode.executed_actions - episode.actions)
    assert 0.003 < gap.mean() < 0.02  # noise of std 0.01 m was executed
    # A fresh expert fed the recorded observations asks for exactly the labels.
    expert = make_expert(ENV_ID)
    expert.reset(seed=100003)
    asked = np.array([expert.act(s) for s in episode.obs["state"]], dtype=np.float32)
    np.testing.assert_array_equal(asked, episode.actions)
    # The noise comes from the episode seed: the same seed records the same file.
    again = run_episode(ENV_ID, 100003, {"obs_type": "state"}, action_noise=0.01)
    np.testing.assert_array_equal(again.executed_actions, episode.executed_actions)


def test_the_file_keeps_what_was_executed_and_replay_plays_it(tmp_path):
    episodes = list(collect(ENV_ID, 1, seed=100000, env_kwargs={"obs_type": "state"},
                            workers=1, progress_bar=False, action_noise=0.01))
    path = demos.save(tmp_path / "dart.hdf5", episodes, ENV_ID, {"obs_type": "state"})
    loaded = demos.load(path)
    np.testing.assert_array_equal(loaded[0].executed_actions, episodes[0].executed_actions)
    np.testing.assert_array_equal(loaded[0].actions, episodes[0].actions)
    report = replay(loaded, 0)
    assert report.max_state_error < 1e-9 and report.replayed_success
    # Playing the labels instead would not have reproduced the demo.
    loaded[0].executed_actions = None
    assert replay(loaded, 0).max_state_error > 1e-4


def test_clean_demos_store_no_executed_actions_and_bad_noise_is_refused():
    assert run_episode(ENV_ID, 100000).executed_actions is None
    for bad in (-0.1, float("nan")):
        with pytest.raises(InvalidInput, match="action_noise"):
            next(collect(ENV_ID, 1, workers=1, progress_bar=False, action_noise=bad))


def test_the_shipped_dart_file_is_the_documented_command_and_replays():
    from imle_gym.demos.shipped import shipped_demos

    ds = demos.load(shipped_demos("ur3_dart"))
    assert len(ds) == 200 and ds.success_rate == 1.0
    assert {e.attrs["action_noise"] for e in ds.episodes} == {0.01}
    assert all(e.executed_actions is not None for e in ds.episodes)
    seeds = [int(e.attrs["seed"]) for e in ds.episodes]
    assert sorted(set(range(202)) - set(seeds)) == [130, 170]  # as the card says
    # Its first demo is what `imle collect ... --seed 0 --action-noise 0.01` records.
    again = run_episode(ENV_ID, seeds[0], {"obs_type": "state"}, action_noise=0.01)
    np.testing.assert_array_equal(again.executed_actions, ds[0].executed_actions)
    for index in (0, 77, 199):
        report = replay(ds, index)
        assert report.max_state_error < 1e-9 and report.replayed_success
