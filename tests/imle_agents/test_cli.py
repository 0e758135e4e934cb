import json

import pytest

from imle_agents.cli import main
from tests.conftest import SHIPPED_PUSHT


def test_info_summarises_a_file(capsys):
    main(["info", str(SHIPPED_PUSHT)])
    out = capsys.readouterr().out
    assert "episodes" in out and "200" in out and "imle/PushT-v0" in out and "left" in out


def test_info_on_a_bad_file_explains(tmp_path, capsys):
    bad = tmp_path / "bad.hdf5"
    bad.write_text("hello")
    with pytest.raises(SystemExit) as exit_info:
        main(["info", str(bad)])
    assert exit_info.value.code == 2
    assert "not a readable HDF5" in capsys.readouterr().err


def test_collect_train_eval_replay(tmp_path, capsys):
    demos = tmp_path / "d.hdf5"
    main(["collect", "-n", "2", "-o", str(demos), "--workers", "1", "--seed", "3"])
    with pytest.raises(SystemExit, match="--overwrite"):
        main(["collect", "-n", "2", "-o", str(demos), "--workers", "1"])
    main(["replay", str(demos), "--demo", "1"])
    assert "max state error 0" in capsys.readouterr().out
    out = tmp_path / "run"
    main(["train", "--demos", str(demos), "--steps", "3", "--out", str(out),
          "--config", "down_dims=[16,32]", "--config", "n_groups=4", "--config", "n_samples=4"])
    assert (out / "agent.zip").exists() and (out / "training_curve.png").exists()
    main(["eval", str(out / "agent.zip"), "--episodes", "2", "--n-envs", "2",
          "--json", str(tmp_path / "eval.json"), "--video", str(tmp_path / "eval.mp4")])
    result = json.loads((tmp_path / "eval.json").read_text())
    assert result["n_episodes"] == 2 and 0 <= result["score"] <= 1
    assert (tmp_path / "eval.mp4").stat().st_size > 1000
    with pytest.raises(SystemExit, match="exists"):
        main(["train", "--demos", str(demos), "--steps", "1", "--out", str(out)])
