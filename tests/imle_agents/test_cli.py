import json
from pathlib import Path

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


def test_help_names_every_command_and_every_bench_suite(capsys):
    from imle_agents import bench
    from imle_agents.cli import build_parser

    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices
    description = parser.description
    for verb in ("train", "evaluate", "fine-tune", "export", "benchmark", "collect",
                 "inspect", "replay", "import", "render", "serve", "record"):
        assert verb in description
    assert set(commands) == {"demo", "train", "eval", "export", "finetune", "bench", "collect",
                             "serve", "record", "info", "replay", "import-demos",
                             "export-demos", "render-obs"}
    help_text = "".join(commands["bench"].format_help().split())  # wrapped at hyphens
    for script in Path(bench.__path__[0]).glob("*.py"):
        if script.stem not in ("common", "__init__"):
            assert script.stem.replace("_", "-") in help_text


def test_a_bad_config_value_is_one_line_but_a_bug_keeps_its_traceback(tmp_path, capsys,
                                                                       monkeypatch):
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--demos", str(SHIPPED_PUSHT), "--steps", "1", "--out",
              str(tmp_path / "a"), "--config", "no_such_key=1"])
    assert exit_info.value.code == 2 and "unknown config key" in capsys.readouterr().err

    def broken(*args, **kwargs):
        raise ValueError("an internal bug")

    monkeypatch.setattr("imle_gym.demos.load", broken)
    with pytest.raises(ValueError, match="an internal bug"):
        main(["info", str(SHIPPED_PUSHT)])


def test_export_command_writes_onnx_and_torchscript(tmp_path, capsys):
    ckpt = Path(__file__).resolve().parent.parent / "data/pusht_imle_format1.zip"
    main(["export", str(ckpt), "-o", str(tmp_path / "policy.onnx")])
    main(["export", str(ckpt), "-o", str(tmp_path / "policy.pt"), "--format", "torchscript"])
    assert (tmp_path / "policy.onnx").stat().st_size > 10_000
    assert (tmp_path / "policy.pt").stat().st_size > 10_000
    assert "onnx policy" in capsys.readouterr().out
