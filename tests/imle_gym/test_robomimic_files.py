"""robomimic files and settings without robosuite: layout, order, masks, flat state,
controller conversion from the pre-1.5 format, and training one step from such a file."""

import importlib.util
import json

import h5py
import numpy as np
import pytest
from gymnasium import spaces

from imle_gym import demos
from imle_gym.envs.robomimic import config
from imle_gym.robomimic_tasks import TASKS, task_for
from tests.conftest import OLD_CONTROLLER_JSON, write_robomimic_lift

HAS_ROBOSUITE = importlib.util.find_spec("robosuite") is not None


def test_old_controller_config_is_converted_with_its_meaning():
    new = config.convert_controller_config(json.loads(OLD_CONTROLLER_JSON))
    assert new["type"] == "BASIC" and list(new["body_parts"]) == ["right"]
    arm = new["body_parts"]["right"]
    assert arm["type"] == "OSC_POSE" and arm["damping_ratio"] == 1
    assert arm["damping_ratio_limits"] == [0, 10] and arm["kp"] == 150
    assert arm["input_type"] == "delta" and arm["input_ref_frame"] == "world"
    assert arm["gripper"] == {"type": "GRIP"}
    assert not {"damping", "damping_limits", "control_delta"} & set(arm)
    # A config already in robosuite 1.5's format is left as it is, and a copy is returned.
    assert config.convert_controller_config(new) == new
    assert config.convert_controller_config(new) is not new
    absolute = config.convert_controller_config({"type": "OSC_POSE", "control_delta": False})
    assert absolute["body_parts"]["right"]["input_type"] == "absolute"


def test_bad_controller_configs_are_refused_by_name():
    with pytest.raises(ValueError, match="unknown controller config type 'TELEPORT'"):
        config.convert_controller_config({"type": "TELEPORT"})
    with pytest.raises(TypeError, match="must be a dict"):
        config.convert_controller_config("OSC_POSE")


def test_robosuite_kwargs_from_a_file_keep_the_task_and_drop_rendering():
    kwargs = config.robosuite_kwargs({"controller_configs": json.loads(OLD_CONTROLLER_JSON),
                                      "has_offscreen_renderer": False, "horizon": 10,
                                      "env_configuration": "single-arm-opposed",
                                      "control_freq": 20, "robots": ["Panda", "Panda"]})
    assert kwargs["controller_configs"]["type"] == "BASIC"
    assert kwargs["env_configuration"] == "opposed"
    assert kwargs["robots"] == ["Panda", "Panda"]
    assert "horizon" not in kwargs and "has_offscreen_renderer" not in kwargs
    defaults = config.robosuite_kwargs(None)
    assert defaults["control_freq"] == 20 and defaults["reward_shaping"] is False
    assert defaults["controller_configs"]["body_parts"]["right"]["kp"] == 150
    with pytest.warns(UserWarning, match=r"\['lite'\]"):
        assert config.drop_unknown({"lite": 1, "robots": 2}, {"robots"}, "x") == {"robots": 2}


def test_task_table_matches_the_paper():
    assert {t.robosuite_name: t.horizon for t in TASKS.values()} == {
        "Lift": 400, "PickPlaceCan": 400, "NutAssemblySquare": 400, "ToolHang": 700,
        "TwoArmTransport": 700}
    assert task_for("Lift") is task_for("imle/Lift-v0")
    assert task_for("TwoArmTransport").low_dim_keys[:3] == (
        "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
    with pytest.raises(KeyError, match="not a robomimic task"):
        task_for("Stack")


def test_a_robomimic_file_loads_unchanged(tmp_path):
    path = write_robomimic_lift(tmp_path / "lift_ph.hdf5", images=True)
    ds = demos.load(path)
    assert [e.name for e in ds][9:] == ["demo_9", "demo_10", "demo_11"]  # numeric order
    assert ds.env_meta["env_name"] == "Lift" and ds.env_meta["type"] == 1
    assert ds.env_id == "imle/Lift-v0" and ds.is_robosuite  # robosuite names map to our ids
    assert ds.env_kwargs["robosuite_kwargs"]["controller_configs"]["type"] == "OSC_POSE"
    ep = ds[10]
    assert ep.obs["state"].shape == (30, 19) and ep.obs["state"].dtype == np.float32
    np.testing.assert_array_equal(ep.obs["state"][:, :3], 10.0)  # robot0_eef_pos first
    np.testing.assert_allclose(ep.obs["state"][:, -10:], ep.obs["object"], rtol=1e-6)
    assert ep.obs["agentview_image"].shape == (30, 84, 84, 3)
    assert ep.obs["agentview_image"].dtype == np.uint8
    assert ep.states.shape == (30, 32) and ep.attrs["model_file"].startswith("<mujoco")
    assert ep.success is True
    train, valid = ds.split()
    assert [e.name for e in valid] == ["demo_10", "demo_11"] and len(train) == 10
    only_valid = demos.load(path, filter_key="valid")
    assert [e.name for e in only_valid] == ["demo_10", "demo_11"]
    assert demos.load(path, obs_keys=["object"]).obs_keys == ["object"]
    with pytest.raises(KeyError, match="no mask"):
        demos.load(path, filter_key="test")
    with pytest.raises(KeyError, match="robot0_eye_in_hand_image"):
        demos.load(path, obs_keys=["robot0_eye_in_hand_image"])


def test_an_agent_trains_one_step_from_a_robomimic_file(tmp_path):
    from imle_agents import IMLEAgent

    ds = demos.load(write_robomimic_lift(tmp_path / "lift_ph.hdf5"))
    agent = IMLEAgent(observation_space=spaces.Box(-np.inf, np.inf, (19,), np.float32),
                      action_space=spaces.Box(-1, 1, (7,), np.float32), seed=0, device="cpu",
                      down_dims=(16, 32), n_samples=4, batch_size=8)
    agent.learn(ds, n_steps=1, progress_bar=False)
    assert agent.num_steps == 1 and agent.demo_keys == {"obs": "state"}
    assert agent.env_id == "imle/Lift-v0"
    action = agent.predict(ds[0].obs["state"][0], deterministic=True)[0]
    assert action.shape == (7,) and np.all(np.isfinite(action))


@pytest.mark.skipif(HAS_ROBOSUITE, reason="robosuite is installed here")
def test_without_robosuite_the_env_names_the_extra(tmp_path):
    import imle_gym
    from imle_gym.demos import make_from_demo_file
    from imle_gym.errors import MissingExtra

    for make in (lambda: imle_gym.make("imle/Can-v0"),
                 lambda: make_from_demo_file(write_robomimic_lift(tmp_path / "lift_ph.hdf5"))):
        with pytest.raises(MissingExtra) as refused:
            make()
        message = str(refused.value)  # the extra and its own venv, named once
        assert "robosuite" in message and message.count(".[robomimic,dev]") == 1
        assert ".venv-robomimic" in message


def can_episode(n, seed):
    """An episode as the Can env's ``state`` obs type records it (23 values)."""
    rng = np.random.default_rng(seed)
    obs = [{"state": rng.normal(size=23).astype(np.float32)} for _ in range(n)]
    final = {"state": rng.normal(size=23).astype(np.float32)}
    return demos.Episode.from_steps(obs, rng.uniform(-1, 1, (n, 7)), np.r_[np.zeros(n - 1), 1],
                                    np.r_[np.zeros(n - 1), 1], [rng.normal(size=71)] * n,
                                    attrs={"seed": seed, "model_file": "<mujoco/>"},
                                    final_obs=final)


def test_our_robomimic_task_files_are_written_in_robomimics_form(tmp_path):
    episodes = [can_episode(6 + i, i) for i in range(3)]
    path = demos.save(tmp_path / "can.hdf5", episodes, "imle/Can-v0", {"obs_type": "state"},
                      masks={"train": ["demo_0", "demo_1"], "valid": ["demo_2"]})
    with h5py.File(path, "r") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        demo = f["data/demo_1"]
        assert sorted(demo["obs"]) == ["object", "robot0_eef_pos", "robot0_eef_quat",
                                       "robot0_gripper_qpos"]
        assert sorted(demo["next_obs"]) == sorted(demo["obs"])
        assert demo["obs/object"].shape == (7, 14) and demo.attrs["model_file"] == "<mujoco/>"
        np.testing.assert_array_equal(demo["next_obs/robot0_eef_pos"][:-1],
                                      demo["obs/robot0_eef_pos"][1:])
        np.testing.assert_array_equal(demo["next_obs/object"][-1],
                                      episodes[1].next_obs["state"][-1, 9:])
    assert env_args["env_name"] == "PickPlaceCan" and env_args["type"] == 1
    kwargs = env_args["env_kwargs"]
    assert kwargs["controller_configs"]["type"] == "OSC_POSE"  # robomimic's old format
    assert kwargs["robots"] == ["Panda"] and kwargs["control_freq"] == 20
    assert kwargs["reward_shaping"] is False and kwargs["use_camera_obs"] is False
    # ... and our loader reads it back as the same env and obs type, state included.
    ds = demos.load(path)
    assert ds.env_id == "imle/Can-v0" and ds.env_kwargs == {"obs_type": "state"}
    for ours, back in zip(episodes, ds):
        np.testing.assert_array_equal(back.obs["state"], ours.obs["state"])
        np.testing.assert_array_equal(back.next_obs["state"], ours.next_obs["state"])
        np.testing.assert_array_equal(back.actions, ours.actions.astype(np.float32))
    assert [e.name for e in ds.split()[1]] == ["demo_2"]
    only_state = demos.load(path, obs_keys=["state"])
    assert only_state.obs_keys == ["state"]
    np.testing.assert_array_equal(only_state[0].obs["state"], episodes[0].obs["state"])


def test_files_of_the_earlier_form_keep_loading(tmp_path):
    path = tmp_path / "old.hdf5"
    ep = can_episode(5, 0)
    with h5py.File(path, "w") as f:  # as this package wrote them before: flat state, type 2
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "imle/Can-v0", "type": 2,
                                             "env_kwargs": {"obs_type": "state"}})
        g = data.create_group("demo_0")
        g.attrs["num_samples"] = 5
        g.create_dataset("actions", data=ep.actions)
        g.create_dataset("obs/state", data=ep.obs["state"])
    ds = demos.load(path)
    assert ds.env_id == "imle/Can-v0" and ds.obs_keys == ["state"]
    np.testing.assert_array_equal(ds[0].obs["state"], ep.obs["state"])
    from imle_gym.demos.convert import convert

    new = convert(path, tmp_path / "new.hdf5", model_files=False)
    back = demos.load(new)
    assert back.env_meta["env_name"] == "PickPlaceCan" and back.env_id == "imle/Can-v0"
    np.testing.assert_array_equal(back[0].obs["state"], ep.obs["state"])
    assert "repeats obs" in back[0].attrs["next_obs_last_row"]


def test_split_state_inverts_flat_state():
    from imle_gym.robomimic_tasks import flat_state, split_state

    for task in TASKS.values():
        n = 9 * task.n_robots + 5
        state = np.arange(2 * n, dtype=np.float32).reshape(2, n)
        parts = split_state(state, task)
        assert list(parts) == list(task.low_dim_keys)
        np.testing.assert_array_equal(flat_state(parts, task), state)
    with pytest.raises(KeyError, match="more than 9 values"):
        split_state(np.zeros(9), task_for("Lift"))


def test_camera_observations_keep_robomimics_image_keys(tmp_path):
    rng = np.random.default_rng(0)
    n = 4
    obs = {"robot0_eef_pos": rng.normal(size=(n, 3)), "robot0_eef_quat": rng.normal(size=(n, 4)),
           "robot0_gripper_qpos": rng.normal(size=(n, 2)), "object": rng.normal(size=(n, 10)),
           "agentview_image": rng.integers(0, 255, (n, 84, 84, 3), dtype=np.uint8),
           "robot0_eye_in_hand_image": rng.integers(0, 255, (n, 84, 84, 3), dtype=np.uint8)}
    obs = {k: v.astype(np.float32) if v.dtype != np.uint8 else v for k, v in obs.items()}
    path = demos.save(tmp_path / "lift_images.hdf5",
                      [demos.Episode(rng.uniform(-1, 1, (n, 7)).astype(np.float32), obs)],
                      "imle/Lift-v0", {"obs_type": "pixels_agent_pos"})
    with h5py.File(path, "r") as f:
        kwargs = json.loads(f["data"].attrs["env_args"])["env_kwargs"]
        assert f["data/demo_0/obs/agentview_image"].dtype == np.uint8
        assert f["data/demo_0/obs/agentview_image"].compression == "gzip"
    assert kwargs["use_camera_obs"] is True and kwargs["camera_heights"] == 84
    assert kwargs["camera_names"] == ["agentview", "robot0_eye_in_hand"]
    ds = demos.load(path)
    assert ds.env_kwargs == {"obs_type": "pixels_agent_pos"}
    np.testing.assert_array_equal(ds[0].obs["robot0_eye_in_hand_image"],
                                  obs["robot0_eye_in_hand_image"])
