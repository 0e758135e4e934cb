"""The robosuite tasks (extra ``robomimic``, its own venv: see docs/envs/robomimic.md)."""

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("robosuite")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import imle_gym  # noqa: E402
from imle_gym import demos  # noqa: E402
from imle_gym.demos import make_from_demo_file  # noqa: E402
from imle_gym.demos.replay import replay  # noqa: E402
from imle_gym.envs.robomimic import TASKS  # noqa: E402
from imle_gym.experts.collect import run_episode  # noqa: E402
from tests.conftest import write_robomimic_lift  # noqa: E402


@pytest.mark.parametrize("env_id", sorted(TASKS))
def test_check_env_state(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = imle_gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=False)
    assert env.spec.max_episode_steps == TASKS[env_id].horizon
    env.close()


def test_check_env_pixels_and_render():
    env = imle_gym.make("imle/Lift-v0", obs_type="pixels_agent_pos", render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    image, frame = obs["agentview_image"], env.render()
    assert image.shape == (84, 84, 3) and image.dtype == np.uint8 and image.std() > 5
    assert frame.shape == (256, 256, 3) and frame.std() > 5
    # Upright: the white table fills the bottom rows, the robot's dark base the top ones.
    assert image[-10:].mean() > image[:10].mean() + 50
    # What robomimic's image policies see: cameras and the robot's own state, never the
    # object's simulator state (a pixel policy that could read it would not need eyes).
    assert set(obs) == {"agentview_image", "robot0_eef_pos", "robot0_eef_quat",
                        "robot0_eye_in_hand_image", "robot0_gripper_qpos"}
    # check_env makes a second env and closes it; the first must still draw the same
    # pictures (robosuite renders into whichever GL context is current).
    check_env(env.unwrapped)
    again, _ = env.reset(seed=0)
    np.testing.assert_array_equal(again["agentview_image"], image)
    np.testing.assert_array_equal(env.render(), frame)
    model = env.unwrapped._env.sim.model._model
    assert model.vis.quality.shadowsize == 0 and model.vis.quality.offsamples == 0
    env.close()


def test_seed_reproduces_and_grippers_do_not_carry_over():
    env = imle_gym.make("imle/Lift-v0")
    first, _ = env.reset(seed=7)
    for _ in range(15):  # close the gripper, so a stale command would show next episode
        env.step(np.r_[np.zeros(6), 1.0].astype(np.float32))
    again, _ = env.reset(seed=7)
    np.testing.assert_array_equal(first, again)
    a = [env.step(np.r_[0.3, 0, 0, 0, 0, 0, -1].astype(np.float32))[0] for _ in range(5)]
    env.reset(seed=7)
    b = [env.step(np.r_[0.3, 0, 0, 0, 0, 0, -1].astype(np.float32))[0] for _ in range(5)]
    np.testing.assert_array_equal(np.array(a), np.array(b))
    other, _ = env.reset(seed=8)
    assert not np.array_equal(first, other)
    env.close()
    # A fresh instance is the same env (robosuite sizes the cube when it builds the model).
    fresh = imle_gym.make("imle/Lift-v0")
    np.testing.assert_array_equal(fresh.reset(seed=7)[0], first)
    fresh.close()


def test_bad_actions_and_states_are_refused():
    env = imle_gym.make("imle/Lift-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(6, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(7, np.nan, np.float32))
    with pytest.raises(ValueError, match="reset_to_state needs a state of shape"):
        env.reset(options={"reset_to_state": np.zeros(3)})
    with pytest.raises(ValueError, match="obs_type"):
        imle_gym.make("imle/Lift-v0", obs_type="keypoints")
    env.close()


@pytest.mark.parametrize("env_id,seeds", [("imle/Lift-v0", range(4)), ("imle/Can-v0", range(2)),
                                          ("imle/ToolHang-v0", range(2)),
                                          ("imle/Transport-v0", [0, 3])])
def test_experts_succeed_and_replay(env_id, seeds):
    episodes = [run_episode(env_id, s) for s in seeds]
    assert all(e.success for e in episodes)
    assert len({e.attrs["strategy"] for e in episodes}) == 2  # both modes appear
    ds = demos.DemoDataset(episodes, {"env_name": env_id, "type": 2,
                                      "env_kwargs": {"obs_type": "state"}})
    report = replay(ds, 0)
    assert report.recorded_success and report.replayed_success
    assert report.steps == len(episodes[0])
    assert report.max_state_error == 0.0  # the controllers' nullspace pose is restored too


def test_demos_of_another_robomimic_task_are_refused_by_name():
    from imle_agents import IMLEAgent
    from imle_gym.errors import InvalidInput

    square = demos.DemoDataset([run_episode("imle/Square-v0", 0)],
                               {"env_name": "imle/Square-v0", "type": 2,
                                "env_kwargs": {"obs_type": "state"}})
    agent = IMLEAgent("MlpPolicy", "imle/Can-v0")  # Can's and Square's states are both 23
    with pytest.raises(InvalidInput, match="of imle/Square-v0, and this agent acts in imle/Can"):
        agent.learn(square, n_steps=1)


def test_make_from_a_robomimic_file_converts_its_controller(tmp_path):
    env = make_from_demo_file(write_robomimic_lift(tmp_path / "lift_ph.hdf5", n_demos=2))
    controller = env.unwrapped.robosuite_kwargs["controller_configs"]
    assert controller["type"] == "BASIC"
    arm = env.unwrapped._env.robots[0].composite_controller.part_controllers["right"]
    assert arm.input_ref_frame == "world" and arm.input_type == "delta"
    obs, _ = env.reset(seed=0)
    assert obs.shape == (19,) and env.spec.id == "imle/Lift-v0"
    env.close()


def test_images_are_rendered_from_states(tmp_path):
    episode = run_episode("imle/Lift-v0", 0)
    path = demos.save(tmp_path / "lift.hdf5", [episode], env_id="imle/Lift-v0",
                      env_kwargs={"obs_type": "state"})
    ds = demos.load(path).render_obs("pixels_agent_pos")
    images = ds[0].obs["agentview_image"]
    assert images.shape == (len(episode), 84, 84, 3) and images.dtype == np.uint8
    assert not np.array_equal(images[0], images[-1])  # the cube has been lifted
    assert json.loads(json.dumps(ds.env_kwargs)) == {"obs_type": "state"}
    # observation_at (no reset per frame) sees what a reset to the same state sees.
    env = imle_gym.make("imle/Lift-v0", obs_type="pixels_agent_pos")
    env.reset(seed=1)
    for t in (5, len(episode) - 1):
        by_reset = env.reset(options={"reset_to_state": episode.states[t]})[0]
        at = env.unwrapped.observation_at(episode.states[t])
        for key in ("agentview_image", "robot0_eye_in_hand_image", "robot0_eef_pos"):
            np.testing.assert_array_equal(at[key], by_reset[key])
            np.testing.assert_array_equal(images[t] if key == "agentview_image" else at[key],
                                          at[key])
    env.close()


def test_replay_loads_a_robomimic_demo_model_file(tmp_path):
    """robomimic files carry each demo's MJCF with the recording machine's asset paths."""
    episode = run_episode("imle/Lift-v0", 1)
    env = imle_gym.make("imle/Lift-v0")
    env.reset(seed=1)
    xml = env.unwrapped._env.model.get_xml()  # robosuite MJCF, absolute asset paths
    assert "robosuite/models/assets" in xml
    env.close()
    import robosuite

    local = str(Path(robosuite.__file__).parent)
    episode.attrs["model_file"] = xml.replace(local, "/home/someone/src/robosuite/robosuite")
    assert local not in episode.attrs["model_file"]
    path = tmp_path / "lift_robosuite_type.hdf5"
    demos.save(path, [episode], env_id="Lift", env_type=1, env_kwargs={})
    ds = demos.load(path)
    assert ds.env_id == "imle/Lift-v0" and ds.is_robosuite
    report = replay(ds, 0)
    assert report.recorded_success and report.replayed_success


def test_a_collected_file_is_in_robomimics_form_and_replays(tmp_path):
    import h5py

    episode = run_episode("imle/Lift-v0", 2)
    assert episode.attrs["model_file"].startswith("<mujoco")
    np.testing.assert_array_equal(episode.next_obs["state"][:-1], episode.obs["state"][1:])
    path = demos.save(tmp_path / "lift.hdf5", [episode], env_id="imle/Lift-v0",
                      env_kwargs={"obs_type": "state"})
    with h5py.File(path, "r") as f:
        assert json.loads(f["data"].attrs["env_args"])["env_name"] == "Lift"
        assert "robot0_eef_pos" in f["data/demo_0/next_obs"]
    ds = demos.load(path)
    assert ds.env_id == "imle/Lift-v0" and ds.is_robosuite
    report = replay(ds, 0)  # with the demo's own model_file, as robomimic's playback does
    assert report.recorded_success and report.replayed_success
