"""LeRobot v3.0 datasets in and out, on fixtures written in LeRobot's documented layout
(lerobot itself does not install beside torch 2.13 here; see docs/datasets.md)."""

import json

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
import pyarrow.parquet as pq  # noqa: E402

from imle_gym import demos  # noqa: E402
from imle_gym.demos import lerobot_format, lerobot_writer, video  # noqa: E402
from imle_gym.demos.lerobot_format import LeRobotFormatError  # noqa: E402

FPS = 10


def frames_for(n, offset=0):
    """Smooth frames (a bright square moving over a gradient) that video codes well."""
    out = np.zeros((n, 32, 32, 3), np.uint8)
    out[..., 0] = np.linspace(0, 200, 32)[None, None, :]
    for t in range(n):
        x = (2 * (t + offset)) % 24
        out[t, 8:16, x:x + 8] = (250, 250, 40)
    return out


def fixed_list(values):
    values = np.asarray(values, np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])


def write_fixture(root, lengths=(6, 8, 5), version="v3.0", image_dtype="video"):
    """A LeRobot v3.0 folder as lerobot's writer lays it out: episodes 0-1 in data file 0,
    episode 2 in data file 1 (chunk 0), all frames of a camera in one mp4."""
    rng = np.random.default_rng(0)
    features = {"action": {"dtype": "float32", "shape": [2], "names": None},
                "observation.state": {"dtype": "float32", "shape": [2], "names": None},
                "observation.image": {"dtype": image_dtype, "shape": [32, 32, 3],
                                      "names": ["height", "width", "channels"]},
                "next.reward": {"dtype": "float32", "shape": [1], "names": None},
                "next.done": {"dtype": "bool", "shape": [1], "names": None},
                **lerobot_format.INDEX_FEATURES}
    truth, rows, start = [], [], 0
    files = {0: [], 1: []}
    for i, n in enumerate(lengths):
        ep = {"action": rng.normal(size=(n, 2)).astype(np.float32),
              "state": rng.normal(size=(n, 2)).astype(np.float32),
              "image": frames_for(n, offset=start), "reward": rng.uniform(size=n),
              "done": np.r_[np.zeros(n - 1, bool), True]}
        truth.append(ep)
        files[0 if i < 2 else 1].append((i, start, ep))
        row = {"episode_index": i, "tasks": ["push the T"], "length": n,
               "data/chunk_index": 0, "data/file_index": 0 if i < 2 else 1,
               "dataset_from_index": start, "dataset_to_index": start + n,
               "videos/observation.image/chunk_index": 0,
               "videos/observation.image/file_index": 0,
               "videos/observation.image/from_timestamp": start / FPS,
               "videos/observation.image/to_timestamp": (start + n) / FPS,
               "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}
        rows.append(row)
        start += n
    for file_index, eps in files.items():
        cols = {k: [] for k in ("action", "observation.state", "next.reward", "next.done",
                                "timestamp", "frame_index", "episode_index", "index",
                                "task_index", "observation.image")}
        for i, first, ep in eps:
            n = len(ep["action"])
            cols["action"].append(ep["action"])
            cols["observation.state"].append(ep["state"])
            cols["next.reward"].append(ep["reward"].astype(np.float32))
            cols["next.done"].append(ep["done"])
            cols["timestamp"].append((np.arange(n) / FPS).astype(np.float32))
            cols["frame_index"].append(np.arange(n))
            cols["episode_index"].append(np.full(n, i))
            cols["index"].append(first + np.arange(n))
            cols["task_index"].append(np.zeros(n, np.int64))
            cols["observation.image"].append(ep["image"])
        table = {k: np.concatenate(v) for k, v in cols.items()}
        images = table.pop("observation.image")
        arrays = {k: fixed_list(v) if v.ndim == 2 else pa.array(v) for k, v in table.items()}
        if image_dtype == "image":  # HF datasets' Image(): {bytes, path} per frame
            import imageio.v3 as iio

            arrays["observation.image"] = pa.array(
                [{"bytes": iio.imwrite("<bytes>", im, extension=".png"), "path": None}
                 for im in images])
        path = root / f"data/chunk-000/file-{file_index:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(arrays), path)
    if image_dtype == "video":
        path = root / "videos/observation.image/chunk-000/file-000.mp4"
        path.parent.mkdir(parents=True)
        video.write_frames(path, np.concatenate([t["image"] for t in truth]), FPS)
    (root / "meta/episodes/chunk-000").mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(rows), root / "meta/episodes/chunk-000/file-000.parquet")
    info = {"codebase_version": version, "robot_type": "so100", "fps": FPS,
            "total_episodes": len(lengths), "total_frames": start, "total_tasks": 1,
            "data_path": lerobot_format.DATA_PATH, "video_path": lerobot_format.VIDEO_PATH,
            "features": features}
    (root / "meta/info.json").write_text(json.dumps(info))
    return truth


def test_a_lerobot_dataset_imports_with_episode_boundaries_and_fps(tmp_path):
    truth = write_fixture(tmp_path / "ds")
    path = lerobot_format.import_lerobot(tmp_path / "ds", tmp_path / "demos.hdf5",
                                         env_id="imle/PushT-v0",
                                         env_kwargs={"obs_type": "pixels_agent_pos"})
    ds = demos.load(path)
    assert [len(e) for e in ds] == [6, 8, 5]
    assert ds.obs_keys == ["agent_pos", "pixels"]  # observation.state beside images
    assert ds.env_id == "imle/PushT-v0"
    from imle_gym.demos.store import read_attrs

    attrs = read_attrs(path)
    assert attrs["fps"] == FPS and attrs["robot_type"] == "so100"
    for ours, real in zip(ds, truth):
        np.testing.assert_array_equal(ours.actions, real["action"])
        np.testing.assert_array_equal(ours.obs["agent_pos"], real["state"])
        np.testing.assert_allclose(ours.rewards, real["reward"], rtol=1e-6)
        assert ours.dones[-1] == 1 and ours.attrs["task"] == "push the T"
        assert ours.obs["pixels"].dtype == np.uint8
        assert np.abs(ours.obs["pixels"].astype(int) - real["image"]).mean() < 6  # AV1 is lossy


def test_images_stored_in_parquet_import_exactly(tmp_path):
    truth = write_fixture(tmp_path / "ds", image_dtype="image")
    episodes, _ = lerobot_format.read_lerobot(tmp_path / "ds")
    np.testing.assert_array_equal(episodes[1].obs["pixels"], truth[1]["image"])


def test_export_then_import_round_trips(tmp_path):
    rng = np.random.default_rng(1)
    episodes = [demos.Episode(rng.normal(size=(n, 2)).astype(np.float32),
                              {"agent_pos": rng.normal(size=(n, 2)).astype(np.float32),
                               "pixels": frames_for(n, offset=3 * n)},
                              rng.uniform(size=n).astype(np.float32),
                              np.r_[np.zeros(n - 1), 1].astype(np.uint8))
                for n in (7, 4, 9)]
    src = demos.save(tmp_path / "src.hdf5", episodes, "imle/PushT-v0",
                     {"obs_type": "pixels_agent_pos"}, attrs={"fps": 10.0})
    out = lerobot_writer.export_lerobot(src, tmp_path / "lerobot")
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10
    assert info["total_frames"] == 20 and info["features"]["observation.image"]["dtype"] == "video"
    assert info["features"]["observation.image"]["info"]["video.codec"] == "av1"
    meta = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [(m["dataset_from_index"], m["dataset_to_index"]) for m in meta] == [
        (0, 7), (7, 11), (11, 20)]
    assert meta[1]["videos/observation.image/from_timestamp"] == pytest.approx(0.7)
    stats = json.loads((out / "meta/stats.json").read_text())
    assert np.array(stats["observation.image"]["mean"]).shape == (3, 1, 1)
    assert stats["action"]["count"] == [20]
    tasks = pq.read_table(out / "meta/tasks.parquet")
    assert tasks.schema.pandas_metadata["index_columns"] == ["task"]
    back = demos.load(lerobot_format.import_lerobot(out, tmp_path / "back.hdf5"))
    for ours, again in zip(episodes, back):
        np.testing.assert_array_equal(again.actions, ours.actions)
        np.testing.assert_array_equal(again.obs["agent_pos"], ours.obs["agent_pos"])
        np.testing.assert_array_equal(again.rewards, ours.rewards)
        assert np.abs(again.obs["pixels"].astype(int) - ours.obs["pixels"]).mean() < 6
    with pytest.raises(FileExistsError):
        lerobot_writer.export_lerobot(src, tmp_path / "lerobot")


def break_version(root):
    info = json.loads((root / "meta/info.json").read_text())
    info["codebase_version"] = "v2.1"
    (root / "meta/info.json").write_text(json.dumps(info))


def break_length(root):
    path = root / "meta/episodes/chunk-000/file-000.parquet"
    rows = pq.read_table(path).to_pylist()
    rows[1]["length"] += 1
    pq.write_table(pa.Table.from_pylist(rows), path)


def cut_video(root):
    path = root / "videos/observation.image/chunk-000/file-000.mp4"
    video.write_frames(path, frames_for(10), FPS)  # 10 of the 19 frames


@pytest.mark.parametrize("damage, message", [
    (break_version, "LeRobot v2.1 dataset; this reader takes v3.0"),
    (lambda r: (r / "meta/info.json").unlink(), "no meta/info.json"),
    (lambda r: (r / "videos/observation.image/chunk-000/file-000.mp4").unlink(),
     "video of 'observation.image' is missing"),
    (break_length, "episode 1: meta/episodes says 9 frames, the data file holds 8"),
    (cut_video, "episode 1: 'observation.image' needs frames 6..13 of its video, which has 10"),
    (lambda r: (r / "data/chunk-000/file-001.parquet").write_bytes(b"not parquet"),
     "is not a readable parquet file"),
    (lambda r: (r / "videos/observation.image/chunk-000/file-000.mp4").write_bytes(b"x" * 64),
     "could not decode"),
])
def test_bad_datasets_are_refused_by_name_and_nothing_is_written(tmp_path, damage, message):
    write_fixture(tmp_path / "ds")
    damage(tmp_path / "ds")
    out = tmp_path / "demos.hdf5"
    with pytest.raises(LeRobotFormatError, match=message.replace("(", r"\(").replace(".", r"\.")):
        lerobot_format.import_lerobot(tmp_path / "ds", out)
    assert not out.exists() and not list(tmp_path.glob("demos.hdf5*"))


def test_nan_in_a_lerobot_dataset_names_the_episode(tmp_path):
    write_fixture(tmp_path / "ds")
    path = tmp_path / "ds/data/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    action = table.column("action").combine_chunks().flatten().to_numpy().copy()
    action[-1] = np.nan
    table = table.set_column(table.column_names.index("action"), "action",
                             fixed_list(action.reshape(-1, 2)))
    pq.write_table(table, path)
    with pytest.raises(LeRobotFormatError, match="episode 1: actions holds NaN"):
        lerobot_format.read_lerobot(tmp_path / "ds")


def test_the_cli_converts_both_ways(tmp_path, capsys):
    from imle_agents.cli import main

    write_fixture(tmp_path / "ds")
    main(["import-demos", str(tmp_path / "ds"), "--format", "lerobot", "-o",
          str(tmp_path / "d.hdf5"), "--env", "imle/PushT-v0", "--env-kwarg",
          "obs_type=pixels_agent_pos"])
    assert "3 episodes, 19 steps" in capsys.readouterr().out
    main(["export-demos", str(tmp_path / "d.hdf5"), "--format", "lerobot", "-o",
          str(tmp_path / "again"), "--codec", "libx264"])
    info = json.loads((tmp_path / "again/meta/info.json").read_text())
    assert info["features"]["observation.image"]["info"]["video.codec"] == "h264"


def test_a_dataset_written_by_lerobots_own_writer_imports(tmp_path):
    """tests/data/lerobot_v30_written_by_lerobot/ was written by lerobot 0.4.4's
    ``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` / ``finalize`` (AV1 video
    through PyAV), with tests/data/make_lerobot_fixture.py."""
    from pathlib import Path

    root = Path(__file__).parents[1] / "data" / "lerobot_v30_written_by_lerobot"
    rng = np.random.default_rng(0)
    episodes, info = lerobot_format.read_lerobot(root)
    assert [len(e) for e in episodes] == [5, 7, 9] and info["codebase_version"] == "v3.0"
    assert info["features"]["observation.images.top"]["info"]["video.codec"] == "av1"
    for n, episode in zip((5, 7, 9), episodes):
        state, action = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
        np.testing.assert_array_equal(episode.obs["agent_pos"], state.astype(np.float32))
        np.testing.assert_array_equal(episode.actions, action.astype(np.float32))
        assert episode.attrs["task"] == "push"
        expected = np.zeros((n, 32, 32, 3), np.uint8)
        expected[..., 0] = np.linspace(0, 200, 32)[None, None, :]
        for t in range(n):
            expected[t, 8:16, (2 * t) % 24:(2 * t) % 24 + 8] = (250, 250, 40)
        assert np.abs(episode.obs["top"].astype(int) - expected).mean() < 4


# -- LeRobot's conventions, both ways (the five cases of issue 32) ---------------------
def test_our_envs_export_without_building_the_env(tmp_path, monkeypatch):
    """A UR3 file exports where the mujoco extra is missing: the rate is ours to know."""
    import gymnasium as gym
    import h5py

    rng = np.random.default_rng(0)
    episodes = [demos.Episode(rng.normal(size=(5, 2)).astype(np.float32),
                              {"state": rng.normal(size=(5, 6)).astype(np.float32)})]
    src = demos.save(tmp_path / "ur3.hdf5", episodes, "imle/UR3BlockPush-v0")
    with h5py.File(src, "a") as f:  # as the shipped files, written before the attribute
        del f["data"].attrs["fps"]

    def no_env(*args, **kwargs):
        raise ImportError("mujoco is not installed")

    monkeypatch.setattr(gym, "make", no_env)
    out = lerobot_writer.export_lerobot(src, tmp_path / "lr")
    assert json.loads((out / "meta/info.json").read_text())["fps"] == 10


def test_new_demo_files_carry_their_control_rate(tmp_path):
    rng = np.random.default_rng(0)
    episodes = [demos.Episode(rng.normal(size=(3, 2)).astype(np.float32),
                              {"state": rng.normal(size=(3, 5)).astype(np.float32)})]
    path = demos.save(tmp_path / "d.hdf5", episodes, "imle/Kitchen-v0")
    from imle_gym.demos.store import read_attrs

    assert read_attrs(path)["fps"] == 12


def test_the_control_rates_are_the_envs_own():
    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    import imle_gym

    for env_id, hz in imle_gym.CONTROL_HZ.items():
        env_class = load_env_creator(gym.spec(env_id).entry_point)
        assert env_class.metadata["render_fps"] == hz, env_id


def rendered_pusht(tmp_path):
    rng = np.random.default_rng(2)
    episodes = [demos.Episode(rng.uniform(0, 512, size=(n, 2)).astype(np.float32),
                              {"state": rng.uniform(0, 512, size=(n, 5)).astype(np.float32),
                               "agent_pos": rng.uniform(0, 512, size=(n, 2)).astype(np.float32),
                               "pixels": frames_for(n)},
                              states=rng.normal(size=(n, 10)))
                for n in (6, 4, 5)]
    return episodes, demos.save(tmp_path / "rendered.hdf5", episodes, "imle/PushT-v0",
                                {"obs_type": "pixels_agent_pos"},
                                masks={"train": ["demo_0", "demo_2"], "valid": ["demo_1"]})


def test_a_rendered_pusht_file_exports_in_lerobots_image_layout(tmp_path):
    episodes, src = rendered_pusht(tmp_path)
    out = lerobot_writer.export_lerobot(src, tmp_path / "lr", codec="libx264")
    features = json.loads((out / "meta/info.json").read_text())["features"]
    assert features["observation.state"]["shape"] == [2]  # the agent, as LeRobot's Push-T
    assert "observation.environment_state" not in features  # no privileged state by default
    back = demos.load(lerobot_format.import_lerobot(out, tmp_path / "back.hdf5"))
    assert back.episodes[0].obs["agent_pos"].shape == (6, 2)
    np.testing.assert_array_equal(back.episodes[1].obs["agent_pos"], episodes[1].obs["agent_pos"])


def test_our_export_comes_back_whole_without_naming_the_env(tmp_path):
    episodes, src = rendered_pusht(tmp_path)
    out = lerobot_writer.export_lerobot(src, tmp_path / "lr",
                                        obs_keys=["pixels", "agent_pos", "state"],
                                        codec="libx264")
    features = json.loads((out / "meta/info.json").read_text())["features"]
    assert features["observation.environment_state"]["shape"] == [5]
    back = demos.load(lerobot_format.import_lerobot(out, tmp_path / "back.hdf5"))
    assert (back.env_id, back.env_kwargs) == ("imle/PushT-v0", {"obs_type": "pixels_agent_pos"})
    assert sorted(back.episodes[0].obs) == ["agent_pos", "pixels", "state"]
    assert back.masks == {"train": ["demo_0", "demo_2"], "valid": ["demo_1"]}
    for ours, again in zip(episodes, back.episodes):
        np.testing.assert_array_equal(again.states, ours.states)  # exact, for replay
        np.testing.assert_array_equal(again.obs["state"], ours.obs["state"])


def lerobot_keypoint_pusht(root, lengths=(7, 5)):
    """LeRobot's keypoint Push-T layout: observation.state (agent, 2) and
    observation.environment_state (gym-pusht's 8 keypoints, 16); robot_type unknown."""
    import gymnasium as gym

    env = gym.make("imle/PushT-v0", obs_type="environment_state_agent_pos")
    cols = {k: [] for k in ("action", "observation.state", "observation.environment_state",
                            "timestamp", "frame_index", "episode_index", "index",
                            "task_index")}
    rows, start = [], 0
    for i, n in enumerate(lengths):
        obs, _ = env.reset(seed=i)
        for t in range(n):
            action = env.action_space.sample()
            cols["observation.state"].append(obs["agent_pos"])
            cols["observation.environment_state"].append(obs["environment_state"])
            cols["action"].append(action)
            for k, v in (("timestamp", t / FPS), ("frame_index", t), ("episode_index", i),
                         ("index", start + t), ("task_index", 0)):
                cols[k].append(v)
            obs, *_ = env.step(action)
        rows.append({"episode_index": i, "tasks": ["push the T"], "length": n,
                     "data/chunk_index": 0, "data/file_index": 0,
                     "dataset_from_index": start, "dataset_to_index": start + n})
        start += n
    arrays = {k: fixed_list(np.stack(v)) if k.startswith(("action", "observation")) else
              pa.array(np.asarray(v, np.float32 if k == "timestamp" else np.int64))
              for k, v in cols.items()}
    (root / "data/chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(arrays), root / "data/chunk-000/file-000.parquet")
    (root / "meta/episodes/chunk-000").mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(rows), root / "meta/episodes/chunk-000/file-000.parquet")
    vector = {"dtype": "float32", "names": None}
    features = {"action": {**vector, "shape": [2]}, "observation.state": {**vector, "shape": [2]},
                "observation.environment_state": {**vector, "shape": [16]},
                **lerobot_format.INDEX_FEATURES}
    (root / "meta/info.json").write_text(json.dumps({
        "codebase_version": "v3.0", "robot_type": "unknown", "fps": FPS,
        "data_path": lerobot_format.DATA_PATH, "features": features}))


def test_lerobots_keypoint_pusht_trains_on_our_env(tmp_path):
    from imle_agents import IMLEAgent

    lerobot_keypoint_pusht(tmp_path / "lr")
    path = lerobot_format.import_lerobot(tmp_path / "lr", tmp_path / "kp.hdf5",
                                         env_id="imle/PushT-v0")
    ds = demos.load(path)
    assert ds.env_kwargs == {"obs_type": "environment_state_agent_pos"}
    agent = IMLEAgent("MultiInputPolicy", ds.make_env(), seed=0, down_dims=(16, 32),
                      n_groups=4, batch_size=4, n_samples=4)
    agent.learn(ds, n_steps=2)
    assert agent.demo_keys == {"agent_pos": "agent_pos", "environment_state": "environment_state"}


def test_gym_pusht_keypoints_follow_the_block():
    """Keypoint 0 is the bar's corner at the T's local (-60, 0); 6-7 end the stem."""
    import gymnasium as gym

    env = gym.make("imle/PushT-v0", obs_type="environment_state_agent_pos")
    obs, _ = env.reset(options={"reset_to_state": [100, 100, 256, 200, 0.0]})
    kp = obs["environment_state"].reshape(8, 2)
    np.testing.assert_allclose(kp[[0, 1, 6, 7]], [[196, 200], [316, 200], [271, 320],
                                                  [241, 320]], atol=1e-3)


def test_a_v21_dataset_names_lerobots_converter(tmp_path):
    write_fixture(tmp_path / "old", version="v2.1")
    with pytest.raises(LeRobotFormatError,
                       match=r"python -m lerobot.scripts.convert_dataset_v21_to_v30 .*--root="):
        lerobot_format.read_lerobot(tmp_path / "old")
