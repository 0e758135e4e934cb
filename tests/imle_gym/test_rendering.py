"""Images re-rendered from states: stored in the file, or cached in memory within a bound."""

from pathlib import Path

import h5py
import numpy as np
import pytest

from imle_gym import demos
from imle_gym.demos import rendering


@pytest.fixture()
def state_file(tmp_path, pusht_demos):
    sub = pusht_demos.subset(2, seed=0)
    return demos.save(tmp_path / "two.hdf5", sub.episodes, sub.env_id, sub.env_kwargs)


def test_render_obs_stores_images_under_the_envs_keys(state_file):
    before = demos.load(state_file)
    rendering.render_into_file(state_file, "pixels_agent_pos", progress=False)
    after = demos.load(state_file)
    assert after.summary()["obs"]["pixels"] == ["uint8", 96, 96, 3]
    for old, new in zip(before.episodes, after.episodes, strict=True):
        np.testing.assert_array_equal(new.obs["state"], old.obs["state"])  # kept as recorded
        np.testing.assert_array_equal(new.obs["agent_pos"], old.obs["state"][:, :2])
    with h5py.File(state_file) as f:
        images = f["data/demo_0/obs/pixels"]
        assert images.compression == "gzip" and images.chunks == (1, 96, 96, 3)
    # The stored images are the ones an in-memory render makes, and are used as they are.
    memory = before.render_obs("pixels_agent_pos")
    np.testing.assert_array_equal(memory[1].obs["pixels"], after[1].obs["pixels"])
    assert after.render_obs("pixels_agent_pos") is after
    assert rendering.rendered_kwargs(state_file, "pixels_agent_pos") == {}
    assert rendering.rendered_kwargs(state_file, "pixels") is None


def test_render_obs_refuses_to_replace_images_and_leaves_the_file_whole(state_file, tmp_path):
    rendering.render_into_file(state_file, "pixels_agent_pos", progress=False)
    stamp = state_file.read_bytes()
    with pytest.raises(FileExistsError, match="--overwrite"):
        rendering.render_into_file(state_file, "pixels_agent_pos", progress=False)
    assert state_file.read_bytes() == stamp
    assert not list(tmp_path.glob("*.partial"))
    rendering.render_into_file(state_file, "pixels_agent_pos", progress=False, overwrite=True)


def test_render_obs_to_another_file_at_another_size(state_file, tmp_path):
    stamp = state_file.read_bytes()
    out = rendering.render_into_file(state_file, "pixels", size=48, out=tmp_path / "px.hdf5",
                                     progress=False)
    assert state_file.read_bytes() == stamp  # the source is untouched
    assert demos.load(out).summary()["obs"]["pixels"] == ["uint8", 48, 48, 3]
    assert rendering.rendered_kwargs(out, "pixels") == {"obs_size": 48}
    with pytest.raises(FileExistsError):
        rendering.render_into_file(state_file, "pixels", out=out, progress=False)


UR3_DEMOS = Path(__file__).parents[2] / "datasets/ur3_block_push/ur3_expert_200.hdf5"


def test_ur3_renders_a_second_camera_that_training_then_builds(tmp_path):
    """The angled camera sees the blocks the arm hides from the top one: rendered into
    the file under its own key, and recorded so that training makes the same env."""
    one = demos.load(UR3_DEMOS).subset(1, seed=0)
    path = demos.save(tmp_path / "ur3.hdf5", one.episodes, one.env_id, one.env_kwargs)
    out = rendering.render_into_file(path, "pixels_agent_pos", size=32, cameras=["top", "angled"],
                                     out=tmp_path / "ur3_px.hdf5", progress=False)
    ds = demos.load(out)
    assert ds.summary()["obs"]["pixels_angled"] == ["uint8", 32, 32, 3]
    extra = rendering.rendered_kwargs(out, "pixels_agent_pos")
    assert extra == {"obs_size": 32, "cameras": ["top", "angled"]}
    env = ds.make_env(obs_type="pixels_agent_pos", **extra)
    assert set(env.observation_space.spaces) == {"pixels", "pixels_angled", "agent_pos"}
    first, _ = env.reset(options={"reset_to_state": ds[0].states[0]})
    np.testing.assert_array_equal(first["pixels_angled"], ds[0].obs["pixels_angled"][0])
    assert not np.array_equal(ds[0].obs["pixels"][0], ds[0].obs["pixels_angled"][0])
    env.close()
    assert ds.render_obs("pixels_agent_pos", **extra) is ds  # stored: nothing re-rendered


def test_cameras_for_an_env_without_that_choice_are_refused(state_file):
    stamp = state_file.read_bytes()
    with pytest.raises(ValueError, match="no choice of cameras"):
        rendering.render_into_file(state_file, "pixels", cameras=["top"], progress=False)
    assert state_file.read_bytes() == stamp


def test_a_file_without_states_is_refused_clearly(tmp_path, pusht_demos):
    ep = pusht_demos[0]
    bare = demos.Episode(ep.actions, ep.obs, ep.rewards, ep.dones, None, name="demo_0")
    path = demos.save(tmp_path / "bare.hdf5", [bare], pusht_demos.env_id, pusht_demos.env_kwargs)
    with pytest.raises(ValueError, match="states"):
        rendering.render_into_file(path, "pixels", progress=False)
    assert not (tmp_path / "bare.hdf5.partial").exists()


def test_the_in_memory_cache_keeps_the_most_recent_renders_within_its_bound():
    cache = rendering.RenderCache(max_bytes=300)
    for i in range(4):
        cache.put(("ep", i), {"pixels": np.zeros(100, np.uint8)})
    assert len(cache) == 3 and cache.bytes == 300 and cache.get(("ep", 0)) is None
    cache.get(("ep", 1))  # used: now the most recent
    cache.put(("ep", 4), {"pixels": np.zeros(100, np.uint8)})
    assert cache.get(("ep", 1)) is not None and cache.get(("ep", 2)) is None
    cache.put(("big",), {"pixels": np.zeros(1000, np.uint8)})  # larger than the bound
    assert cache.get(("big",)) is None and cache.bytes <= 300
