"""``imle bench wallclock``: method variants parse as documented, a saved suite is never
overwritten without ``--resume``, and ``--resume`` skips the runs already saved."""

import json
import sys

import pytest

from imle_agents.bench import wallclock
from imle_agents.bench.common import parse_methods


def test_methods_and_variants_parse():
    methods = parse_methods("imle,reuse4=imle:candidate_reuse=4+n_samples=10,flow")
    assert methods == {"imle": ("imle", {}),
                       "reuse4": ("imle", {"candidate_reuse": 4, "n_samples": 10}),
                       "flow": ("flow", {})}
    assert parse_methods("imle,wide=imle:mlp_hidden=[256,256]+epsilon=0.1,diffusion") == {
        "imle": ("imle", {}), "wide": ("imle", {"mlp_hidden": [256, 256], "epsilon": 0.1}),
        "diffusion": ("diffusion", {})}  # a list's commas do not split methods
    with pytest.raises(SystemExit, match="no agent"):
        parse_methods("imle,gan")
    with pytest.raises(SystemExit, match="key=value"):
        parse_methods("x=imle:candidate_reuse")


def saved_run(folder, name, minutes, seed, score):
    record = {"method": name, "agent": "imle", "config": {}, "minutes": minutes, "seed": seed,
              "train_seconds": 60.0 * minutes, "gradient_steps": 100, "score": score,
              "success_rate": 0.0, "mean_return": 0.0, "episodes": 3,
              "machine": {"cpu": "test"}}
    wallclock.write_json(folder / f"{name}_{minutes:g}min_seed{seed}.json", record)


def test_saved_runs_need_resume_and_are_kept(tmp_path, monkeypatch):
    folder = tmp_path / "wallclock_pusht"
    folder.mkdir()
    saved_run(folder, "imle", 1.0, 0, 0.25)
    argv = ["wallclock", "--minutes", "1", "--seeds", "0", "--methods", "imle",
            "--episodes", "3", "--out", str(tmp_path)]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit, match="--resume"):
        wallclock.main()
    trained = []
    monkeypatch.setattr(wallclock, "run_once", lambda *a, **k: trained.append(a))
    monkeypatch.setattr(sys, "argv", argv + ["--resume"])
    wallclock.main()
    assert trained == []  # the saved run is the result; nothing trained again
    saved = json.loads((folder / "imle_1min_seed0.json").read_text())
    assert saved["score"] == 0.25
    table = (tmp_path / "wallclock_pusht.md").read_text()
    assert "0.250" in table and (tmp_path / "wallclock_pusht.png").exists()


def test_the_ur3_table_leads_with_both_blocks_success_and_goals_per_episode(tmp_path):
    folder = tmp_path / "wallclock_ur3"
    folder.mkdir()
    saved_run(folder, "imle", 10.0, 0, 0.64)  # UR3's score: one goal reached at least
    record = json.loads((folder / "imle_10min_seed0.json").read_text())
    record.update(success_rate=0.34, mean_return=0.98)
    wallclock.write_json(folder / "imle_10min_seed0.json", record)
    wallclock.summarise(folder, "ur3", ["imle"])
    table = (tmp_path / "wallclock_ur3.md").read_text()
    assert "34% (0.98 goals, 100 steps)" in table and "both-blocks success" in table
    assert "0.640" not in table


def test_a_users_demo_file_trains_into_its_own_folder(tmp_path, monkeypatch):
    from imle_gym import demos
    from imle_gym.experts.collect import run_episode

    episode = run_episode("imle/UR3BlockPush-v0", 100000, {"obs_type": "state"})
    mine = demos.save(tmp_path / "ur3_dart.hdf5", [episode], "imle/UR3BlockPush-v0",
                      {"obs_type": "state"})
    trained = []

    def fake_run(name, kind, config, ds, minutes, seed, *rest):
        trained.append((name, ds.env_id, len(ds)))
        return {"method": name, "agent": kind, "config": {}, "minutes": minutes,
                "seed": seed, "train_seconds": 1.0, "gradient_steps": 7, "score": 0.5,
                "success_rate": 0.25, "mean_return": 1.5, "episodes": 4,
                "machine": {"cpu": "test"}}

    monkeypatch.setattr(wallclock, "run_once", fake_run)
    argv = ["wallclock", "--task", "ur3", "--demos", str(mine), "--minutes", "1",
            "--seeds", "0", "--methods", "imle", "--out", str(tmp_path / "out")]
    monkeypatch.setattr(sys, "argv", argv)
    wallclock.main()
    assert trained == [("imle", "imle/UR3BlockPush-v0", 1)]
    table = (tmp_path / "out" / "wallclock_ur3_dart.md").read_text()
    assert "25% (1.50 goals, 7 steps)" in table and "trained on ur3_dart.hdf5" in table
    assert (tmp_path / "out" / "wallclock_ur3_dart" / "imle_1min_seed0.json").exists()
    # A file of another env is refused before anything trains.
    monkeypatch.setattr(sys, "argv", [*argv[:2], "pusht", *argv[3:]])
    with pytest.raises(SystemExit, match="recorded in 'imle/UR3BlockPush-v0'"):
        wallclock.main()
