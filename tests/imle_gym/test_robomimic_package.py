"""Our robomimic-task demo files, read by robomimic's own code (robomimic 0.3.0).

robomimic installs here with ``pip install --no-deps robomimic==0.3.0`` (its torchvision
does not import beside torch 2.13, see docs/datasets.md). Its dataset class needs no
torchvision; ``file_utils`` imports it at module level through its model code, so those
tests put a stand-in module in ``sys.modules`` first: nothing of it is called.
"""

import sys
import types

import numpy as np
import pytest

pytest.importorskip("robomimic")

from imle_gym import demos  # noqa: E402

LOW_DIM = ["object", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos"]


@pytest.fixture
def can_file(tmp_path):
    rng = np.random.default_rng(0)
    episodes = []
    for i in range(4):
        n = 12 + i
        obs = [{"state": rng.normal(size=23).astype(np.float32)} for _ in range(n)]
        episodes.append(demos.Episode.from_steps(
            obs, rng.uniform(-1, 1, (n, 7)), np.r_[np.zeros(n - 1), 1], np.r_[np.zeros(n - 1), 1],
            [rng.normal(size=71) for _ in range(n)], attrs={"seed": i},
            final_obs={"state": rng.normal(size=23).astype(np.float32)}))
    path = demos.save(tmp_path / "can.hdf5", episodes, "imle/Can-v0", {"obs_type": "state"},
                      masks={"train": ["demo_0", "demo_1", "demo_2"], "valid": ["demo_3"]})
    return path, episodes


@pytest.fixture
def torchvision_stand_in(monkeypatch):
    if "torchvision" in sys.modules:
        return
    tv = types.ModuleType("torchvision")
    transforms = types.ModuleType("torchvision.transforms")
    transforms.functional = types.ModuleType("torchvision.transforms.functional")
    transforms.Lambda = transforms.Compose = object
    tv.transforms, tv.models = transforms, types.ModuleType("torchvision.models")
    for name, module in {"torchvision": tv, "torchvision.transforms": transforms,
                         "torchvision.transforms.functional": transforms.functional,
                         "torchvision.models": tv.models}.items():
        monkeypatch.setitem(sys.modules, name, module)


def test_robomimics_sequence_dataset_reads_our_file_under_its_keys(can_file):
    import robomimic.utils.obs_utils as ObsUtils
    from robomimic.utils.dataset import SequenceDataset

    path, episodes = can_file
    ObsUtils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": LOW_DIM, "rgb": []}})
    ds = SequenceDataset(hdf5_path=str(path), obs_keys=LOW_DIM,
                         dataset_keys=("actions", "rewards", "dones"), seq_length=10,
                         hdf5_cache_mode="all", filter_by_attribute="train",
                         load_next_obs=True)
    assert ds.n_demos == 3 and len(ds) == 12 + 13 + 14
    item = ds[0]
    assert item["obs"]["robot0_eef_pos"].shape == (10, 3)
    assert item["obs"]["object"].shape == (10, 14)
    assert item["next_obs"]["robot0_gripper_qpos"].shape == (10, 2)
    np.testing.assert_allclose(item["obs"]["robot0_eef_pos"], episodes[0].obs["state"][:10, :3])
    np.testing.assert_allclose(item["next_obs"]["object"], episodes[0].obs["state"][1:11, 9:])
    np.testing.assert_allclose(item["actions"], episodes[0].actions[:10], rtol=1e-6)


def test_robomimics_file_utils_reads_the_robosuite_env_metadata(can_file, torchvision_stand_in):
    import robomimic.utils.file_utils as FileUtils

    path, _ = can_file
    meta = FileUtils.get_env_metadata_from_dataset(str(path))
    assert meta["env_name"] == "PickPlaceCan" and meta["type"] == 1  # EnvType.ROBOSUITE_TYPE
    assert meta["env_kwargs"]["controller_configs"]["type"] == "OSC_POSE"
    shapes = FileUtils.get_shape_metadata_from_dataset(str(path), all_obs_keys=LOW_DIM)
    assert shapes["ac_dim"] == 7
    assert shapes["all_shapes"]["object"] == [14]


@pytest.mark.parametrize("name,task,object_size,robots", [
    ("lift", "Lift", 10, 1), ("can", "PickPlaceCan", 14, 1),
    ("square", "NutAssemblySquare", 14, 1), ("toolhang", "ToolHang", 44, 1),
    ("transport", "TwoArmTransport", 41, 2)])
def test_robomimic_reads_every_shipped_robomimic_file(name, task, object_size, robots,
                                                      torchvision_stand_in):
    import robomimic.utils.file_utils as FileUtils
    import robomimic.utils.obs_utils as ObsUtils
    from robomimic.utils.dataset import SequenceDataset

    from imle_gym.demos.shipped import shipped_demos

    keys = LOW_DIM + [k.replace("robot0", "robot1") for k in LOW_DIM[1:]] * (robots == 2)
    path = str(shipped_demos(name))
    meta = FileUtils.get_env_metadata_from_dataset(path)
    assert meta["env_name"] == task and meta["type"] == 1
    shapes = FileUtils.get_shape_metadata_from_dataset(path, all_obs_keys=keys)
    assert shapes["ac_dim"] == 7 * robots and shapes["all_shapes"]["object"] == [object_size]
    ObsUtils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": keys, "rgb": []}})
    ds = SequenceDataset(hdf5_path=path, obs_keys=keys, dataset_keys=("actions",),
                         seq_length=4, hdf5_cache_mode=None, filter_by_attribute="valid")
    ours = demos.load(path)
    first = next(e for e in ours if e.name == ds.demos[0])
    item = ds[0]
    np.testing.assert_allclose(item["obs"]["object"], first.obs["state"][:4, 9 * robots:],
                               rtol=1e-6)
    np.testing.assert_allclose(item["actions"], first.actions[:4], rtol=1e-6)


def test_the_shipped_transport_file_replays_to_success():
    """A shipped two-arm demo, replayed from its first state with its own MJCF, reaches
    the task's success as recorded (both arms' actions drive the same simulator)."""
    from imle_gym.demos.replay import replay
    from imle_gym.demos.shipped import shipped_demos

    report = replay(demos.load(shipped_demos("transport")), 0)
    assert report.recorded_success and report.replayed_success
