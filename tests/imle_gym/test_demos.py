import json

import h5py
import numpy as np
import pytest

from imle_gym import demos
from imle_gym.demos import DemoFileError, Episode, SequenceDataset


def make_episode(n=5, seed=0, state_dim=10):
    rng = np.random.default_rng(seed)
    return Episode(
        actions=rng.uniform(0, 512, (n, 2)).astype(np.float32),
        obs={"state": rng.uniform(0, 512, (n, 5)).astype(np.float32)},
        rewards=np.linspace(0, 1, n).astype(np.float32),
        dones=np.eye(n)[-1].astype(np.uint8),
        states=rng.normal(size=(n, state_dim)),
        attrs={"seed": seed, "expert": "test"},
    )


def test_round_trip(tmp_path):
    path = tmp_path / "d.hdf5"
    episodes = [make_episode(5, 0), make_episode(7, 1)]
    demos.save(path, episodes, env_id="imle/PushT-v0", env_kwargs={"obs_type": "state"})
    ds = demos.load(path)
    assert len(ds) == 2 and ds.num_steps == 12 and ds.env_id == "imle/PushT-v0"
    assert ds.env_kwargs == {"obs_type": "state"}
    for a, b in zip(episodes, ds):
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_array_equal(a.obs["state"], b.obs["state"])
        np.testing.assert_array_equal(a.states, b.states)
        assert b.attrs["seed"] == a.attrs["seed"] and b.attrs["num_samples"] == len(a)
    with h5py.File(path) as f:  # robomimic's own keys
        meta = json.loads(f["data"].attrs["env_args"])
        assert meta["type"] == 2 and f["data"].attrs["total"] == 12
    assert not list(tmp_path.glob("*.partial"))


def test_never_overwrites_silently(tmp_path):
    path = tmp_path / "d.hdf5"
    demos.save(path, [make_episode()], env_id="x")
    with pytest.raises(FileExistsError, match="overwrite=True"):
        demos.save(path, [make_episode(9)], env_id="x")
    assert len(demos.load(path)[0]) == 5
    demos.save(path, [make_episode(9)], env_id="x", overwrite=True)
    assert len(demos.load(path)[0]) == 9


def test_a_failed_write_leaves_the_old_file(tmp_path):
    path = tmp_path / "d.hdf5"
    demos.save(path, [make_episode()], env_id="x")
    bad = make_episode()
    bad.actions[2, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        demos.save(path, [make_episode(), bad], env_id="x", overwrite=True)
    assert len(demos.load(path)) == 1 and not list(tmp_path.glob("*.partial"))


@pytest.mark.parametrize("damage, message", [
    ("text", "not a readable HDF5"),
    ("truncate", "not a readable HDF5"),
    ("no_data", "no 'data' group"),
    ("no_actions", "no 'actions'"),
    ("length", "has 3 steps but actions has 5"),
    ("nan", "NaN or inf"),
    ("num_samples", "num_samples=99"),
    ("env_args", "not valid JSON"),
])
def test_damaged_files_are_refused_with_the_reason(tmp_path, damage, message):
    path = tmp_path / "d.hdf5"
    demos.save(path, [make_episode()], env_id="x")
    if damage == "text":
        path.write_text("episode,action\n1,2\n")
    elif damage == "truncate":
        path.write_bytes(path.read_bytes()[:3000])
    else:
        with h5py.File(path, "a") as f:
            g = f["data/demo_0"]
            if damage == "no_data":
                f.move("data", "other")
            elif damage == "no_actions":
                del g["actions"]
            elif damage == "length":
                del g["obs/state"]
                g.create_dataset("obs/state", data=np.zeros((3, 5)))
            elif damage == "nan":
                g["actions"][1, 1] = np.nan
            elif damage == "num_samples":
                g.attrs["num_samples"] = 99
            elif damage == "env_args":
                f["data"].attrs["env_args"] = "{not json"
    with pytest.raises(DemoFileError, match=message):
        demos.load(path)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.hdf5"):
        demos.load(tmp_path / "nope.hdf5")


def test_interrupted_recording_keeps_flushed_episodes(tmp_path):
    path = tmp_path / "rec.hdf5"
    writer = demos.DemoWriter(path, env_id="imle/PushT-v0")
    writer.add(make_episode(5, 0))
    writer.add(make_episode(6, 1))
    writer.abort()  # as if the recorder was killed
    assert not path.exists()
    recovered = demos.load(writer.partial)
    assert [len(e) for e in recovered] == [5, 6]


def test_windows_pad_edges_by_repetition():
    ep = make_episode(5)
    ep.obs["state"] = np.arange(5, dtype=np.float32)[:, None].repeat(5, 1)
    ep.actions = np.arange(5, dtype=np.float32)[:, None].repeat(2, 1)
    ds = SequenceDataset(demos.DemoDataset([ep]), ["state"], obs_horizon=2, pred_horizon=4)
    assert len(ds) == 5 + 1  # every step is the current observation of one window
    first, last = ds[0], ds[len(ds) - 1]
    np.testing.assert_array_equal(first["obs"]["state"][:, 0], [0, 0])
    np.testing.assert_array_equal(first["actions"][:, 0], [0, 0, 1, 2])
    np.testing.assert_array_equal(last["obs"]["state"][:, 0], [4, 4])
    np.testing.assert_array_equal(last["actions"][:, 0], [4, 4, 4, 4])
    batch = ds.batch(np.array([1, 2]))
    assert batch["obs"]["state"].shape == (2, 2, 5) and batch["actions"].shape == (2, 4, 2)
    np.testing.assert_array_equal(batch["actions"][1, :, 0], [1, 2, 3, 4])


def test_subset_is_deterministic_and_split_is_disjoint():
    ds = demos.DemoDataset([make_episode(3, i) for i in range(10)])
    for i, e in enumerate(ds.episodes):
        e.name = f"demo_{i}"
    a, b = ds.subset(4, seed=1), ds.subset(4, seed=1)
    assert [e.name for e in a] == [e.name for e in b]
    assert [e.name for e in a] != [e.name for e in ds.subset(4, seed=2)]
    train, valid = ds.split(0.2, seed=0)
    assert len(train) == 8 and len(valid) == 2
    assert not {e.name for e in train} & {e.name for e in valid}
    with pytest.raises(ValueError, match="1..10"):
        ds.subset(11)


def test_a_users_own_robot_data_loads_and_windows(tmp_path):
    path = tmp_path / "my_robot.hdf5"
    demos.save(path, [make_episode(8)], env_id="MyLab/ArmThing-v3")
    ds = demos.load(path)
    assert ds.env_id == "MyLab/ArmThing-v3"
    assert len(SequenceDataset(ds, ["state"])) == 9
    with pytest.raises(Exception, match="ArmThing"):
        ds.make_env()


def test_images_are_rerendered_from_states(pusht_demos):
    ds = pusht_demos.subset(1, seed=0)
    rendered = ds.render_obs("pixels")
    ep = rendered[0]
    assert ep.obs["pixels"].shape == (len(ep), 96, 96, 3)
    env = ds.make_env(obs_type="pixels")
    obs, _ = env.reset(options={"reset_to_state": ep.states[10]})
    np.testing.assert_array_equal(obs, ep.obs["pixels"][10])
    assert rendered.render_obs("pixels")[0].obs["pixels"] is ep.obs["pixels"]  # cached


def _imports_of(path):
    """Every module a file imports, at its top or inside a function."""
    import ast

    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:  # a.b import c: a.b.c
            found |= {f"{node.module}.{a.name}" for a in node.names}
            if node.module != "imle_gym.demos":  # its submodules, not the package face
                found.add(node.module)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
    return found


def test_the_data_layer_has_no_import_loops_and_sees_envs_only_through_neutral_modules():
    from pathlib import Path

    import imle_gym.demos

    folder = Path(imle_gym.demos.__file__).parent
    modules = {p.stem: p for p in folder.glob("*.py") if p.stem != "__init__"}
    graph = {name: {m.split(".")[2] for m in _imports_of(path)
                    if m.startswith("imle_gym.demos.") and m.split(".")[2] in modules} - {name}
             for name, path in modules.items()}
    for name, path in modules.items():
        imported = _imports_of(path)
        face = {m for m in imported if m == "imle_gym.demos" or (
            m.startswith("imle_gym.demos.") and m.split(".")[2] not in modules)}
        assert not face, f"{name} imports the package face: {face}"
        assert not any(m.startswith("imle_agents") for m in imported), name
        concrete = {m for m in imported if m.startswith("imle_gym.envs.")
                    and not m.startswith("imle_gym.envs.protocol")}
        assert not concrete, f"{name} imports {concrete}"

    def reaches(start, node, seen):
        for nxt in graph[node]:
            if nxt == start or (nxt not in seen and reaches(start, nxt, seen | {nxt})):
                return True
        return False

    loops = sorted(name for name in graph if reaches(name, name, {name}))
    assert not loops, f"import loops through {loops}"
