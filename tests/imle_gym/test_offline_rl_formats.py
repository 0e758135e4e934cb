"""D4RL and Minari files to demo files, on fixtures in each format's documented layout
(Minari's written by Minari's own DataCollector; D4RL's by h5py, as d4rl needs mujoco-py)."""

from pathlib import Path

import h5py
import numpy as np
import pytest

from imle_gym import demos
from imle_gym.demos.offline_rl_formats import import_offline, read_d4rl, read_minari
from imle_gym.demos.store import DemoFileError

pytest.importorskip("gymnasium_robotics")  # the Kitchen task table

MINARI_FIXTURE = Path(__file__).parents[1] / "data" / "minari_kitchen_written_by_minari"
#: D4RL's "complete" goal: microwave (22), kettle (23..29), light switch (17, 18),
#: slide cabinet (19), in qpos indices.
GOAL = np.zeros(30, np.float32)
GOAL[22] = -0.75
GOAL[23:30] = [-0.23, 0.75, 1.62, 0.99, 0.0, 0.0, -0.06]
GOAL[17:19] = [-0.69, -0.05]
GOAL[19] = 0.37


def write_d4rl_kitchen(path, lengths=(5, 7, 4), flags=("terminals", "timeouts", "timeouts")):
    rng = np.random.default_rng(0)
    n = sum(lengths)
    obs = np.concatenate([rng.normal(size=(n, 30)), np.tile(GOAL, (n, 1))], axis=1)
    terminals, timeouts = np.zeros(n, bool), np.zeros(n, bool)
    for stop, flag in zip(np.cumsum(lengths), flags):
        if flag != "none":
            (terminals if flag == "terminals" else timeouts)[stop - 1] = True
    with h5py.File(path, "w") as f:
        f["observations"] = obs.astype(np.float32)
        f["actions"] = rng.uniform(-1, 1, (n, 9)).astype(np.float32)
        f["rewards"] = rng.integers(0, 2, n).astype(np.float32)
        f["terminals"], f["timeouts"] = terminals, timeouts
    return obs


def test_a_d4rl_kitchen_file_becomes_kitchen_demos_in_episodes(tmp_path):
    obs = write_d4rl_kitchen(tmp_path / "kitchen_complete-v0.hdf5")
    path = import_offline(tmp_path / "kitchen_complete-v0.hdf5", tmp_path / "k.hdf5", "d4rl")
    ds = demos.load(path)
    assert [len(e) for e in ds] == [5, 7, 4]
    assert ds.env_id == "imle/Kitchen-v0"
    assert ds.env_kwargs["obs_type"] == "qpos" and ds.env_kwargs["goal_in_obs"] is True
    assert sorted(ds.env_kwargs["tasks"]) == ["kettle", "light switch", "microwave",
                                              "slide cabinet"]
    np.testing.assert_array_equal(ds[1].obs["qpos"], obs[5:12].astype(np.float32))
    assert [e.dones[-1] for e in ds] == [1, 1, 1] and ds[2].attrs["d4rl_first_step"] == 12


def test_steps_after_the_last_flag_are_a_final_episode(tmp_path):
    write_d4rl_kitchen(tmp_path / "d.hdf5", flags=("terminals", "timeouts", "none"))
    episodes, _, _ = read_d4rl(tmp_path / "d.hdf5")
    assert [len(e) for e in episodes] == [5, 7, 4]
    assert episodes[-1].attrs["ended_by"] == "file end"


def test_bad_d4rl_files_are_refused_by_name_and_nothing_is_written(tmp_path):
    out = tmp_path / "out.hdf5"
    write_d4rl_kitchen(tmp_path / "short.hdf5")
    with h5py.File(tmp_path / "short.hdf5", "a") as f:
        del f["rewards"]
        f["rewards"] = np.zeros(3, np.float32)
    with pytest.raises(DemoFileError, match=r"actions has 16 and \{'rewards': 3\}"):
        import_offline(tmp_path / "short.hdf5", out, "d4rl")
    write_d4rl_kitchen(tmp_path / "nan.hdf5")
    with h5py.File(tmp_path / "nan.hdf5", "a") as f:
        f["actions"][8, 2] = np.nan
    with pytest.raises(DemoFileError, match=r"episode 1 \(steps 5\.\.11\).*actions holds NaN"):
        import_offline(tmp_path / "nan.hdf5", out, "d4rl")
    robomimic = demos.save(tmp_path / "ours.hdf5", [demos.Episode(
        np.zeros((2, 2), np.float32), {"state": np.zeros((2, 3), np.float32)})], "x")
    with pytest.raises(DemoFileError, match="robomimic's layout: load it directly"):
        import_offline(robomimic, out, "d4rl")
    (tmp_path / "text.hdf5").write_text("not hdf5")
    with pytest.raises(DemoFileError, match="not a readable HDF5 file"):
        import_offline(tmp_path / "text.hdf5", out, "d4rl")
    assert not out.exists() and not list(tmp_path.glob("out.hdf5*"))


@pytest.mark.parametrize("use_package", [False, True])
def test_a_minari_kitchen_dataset_imports_with_its_final_observations(use_package):
    if use_package:
        pytest.importorskip("minari")
    episodes, env_id, env_kwargs = read_minari(MINARI_FIXTURE, use_package=use_package)
    assert env_id == "imle/Kitchen-v0" and env_kwargs == {"obs_type": "state",
                                                          "tasks": ["microwave", "kettle"]}
    assert [len(e) for e in episodes] == [6, 6, 6]
    with h5py.File(MINARI_FIXTURE / "data" / "main_data.hdf5", "r") as f:
        stored = f["episode_1/observations/observation"][()]
        actions = f["episode_1/actions"][()]
    assert stored.shape == (7, 59)  # Minari keeps one more observation than actions
    np.testing.assert_array_equal(episodes[1].obs["state"], stored[:6].astype(np.float32))
    np.testing.assert_array_equal(episodes[1].next_obs["state"][-1], stored[6].astype(np.float32))
    np.testing.assert_array_equal(episodes[1].actions, actions.astype(np.float32))
    assert episodes[1].attrs["truncated"] is True


def test_the_package_and_h5py_readers_agree():
    pytest.importorskip("minari")
    a, *_ = read_minari(MINARI_FIXTURE, use_package=True)
    b, *_ = read_minari(MINARI_FIXTURE, use_package=False)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.obs["state"], y.obs["state"])
        np.testing.assert_array_equal(x.rewards, y.rewards)


def test_minari_datasets_are_found_by_id_under_minari_datasets_path(tmp_path, monkeypatch):
    import shutil

    shutil.copytree(MINARI_FIXTURE, tmp_path / "test" / "kitchen-v0")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    out = import_offline("test/kitchen-v0", tmp_path / "k.hdf5", "minari")
    assert demos.load(out).env_id == "imle/Kitchen-v0"
    with pytest.raises(DemoFileError, match="no Minari dataset at nothing/here"):
        read_minari("nothing/here")


def test_a_cut_minari_episode_is_refused_by_name(tmp_path):
    import shutil

    shutil.copytree(MINARI_FIXTURE, tmp_path / "ds")
    with h5py.File(tmp_path / "ds" / "data" / "main_data.hdf5", "a") as f:
        obs = f["episode_2/observations/observation"][()]
        del f["episode_2/observations/observation"]
        f["episode_2/observations/observation"] = obs[:3]
    with pytest.raises(DemoFileError, match="episode_2: 6 actions but observations of"):
        read_minari(tmp_path / "ds", use_package=False)
