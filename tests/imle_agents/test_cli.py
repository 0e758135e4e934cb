import importlib.util
import json
import re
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
    with pytest.raises(SystemExit):
        main(["collect", "-n", "2", "-o", str(demos), "--workers", "1"])
    assert "exists; pass --overwrite" in capsys.readouterr().err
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
    assert result["deterministic"] is False and "(stochastic actions" in capsys.readouterr().out
    main(["eval", str(out / "agent.zip"), "--episodes", "2", "--deterministic",
          "--json", str(tmp_path / "det.json")])
    assert "(deterministic actions" in capsys.readouterr().out
    assert json.loads((tmp_path / "det.json").read_text())["deterministic"] is True
    assert (tmp_path / "eval.mp4").stat().st_size > 1000
    with pytest.raises(SystemExit):
        main(["train", "--demos", str(demos), "--steps", "1", "--out", str(out)])
    assert "exists; pass --overwrite" in capsys.readouterr().err  # the one refusal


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
                             "export-demos", "render-obs", "curve-keys"}
    help_text = "".join(commands["bench"].format_help().split())  # wrapped at hyphens
    for script in Path(bench.__path__[0]).glob("*.py"):
        if script.stem not in {*bench.HELPERS, "__init__"}:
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
    # A format the name does not say, or an existing file, is refused before any work.
    with pytest.raises(SystemExit, match="a torchscript file ends in .pt"):
        main(["export", str(ckpt), "-o", str(tmp_path / "x.onnx"), "--format", "torchscript"])
    before = (tmp_path / "policy.onnx").stat().st_mtime_ns
    with pytest.raises(SystemExit):
        main(["export", str(ckpt), "-o", str(tmp_path / "policy.onnx")])
    assert "exists; pass --overwrite" in capsys.readouterr().err
    assert (tmp_path / "policy.onnx").stat().st_mtime_ns == before
    main(["export", str(ckpt), "-o", str(tmp_path / "policy.onnx"), "--overwrite"])


TINY = ["--config", "down_dims=[16,32]", "--config", "n_groups=4", "--config", "n_samples=4"]


def test_an_interrupted_train_keeps_its_steps_and_resumes_to_the_same_total(
        tmp_path, capsys, monkeypatch, five_demos):
    from imle_agents import train_cli

    out = tmp_path / "run"
    argv = ["train", "--demos", str(five_demos), "--steps", "12", "--out", str(out), *TINY]

    def interrupt_at_step_5(checkpoint, minutes):
        def stop(agent):
            if agent.num_steps == 5:
                raise KeyboardInterrupt
        return stop

    with monkeypatch.context() as patched:
        patched.setattr(train_cli, "periodic_saver", interrupt_at_step_5)
        with pytest.raises(SystemExit) as stop:
            main(argv)
    assert stop.value.code == 130
    err = capsys.readouterr().err
    assert "interrupted at step 5" in err and "Traceback" not in err
    again = err.split("go on with: imle ", 1)[1].split()
    assert again[-2:] == ["--resume", str(out / "agent.zip")]
    main(again)  # the printed command, as a user would paste it
    assert "resuming at step 5: 7 more, to 12" in capsys.readouterr().out
    from imle_agents import IMLEAgent

    assert IMLEAgent.load(out / "agent.zip").num_steps == 12  # as if never interrupted
    with pytest.raises(SystemExit, match="trained 12 steps already"):
        main(again)


def test_resume_alone_continues_the_runs_own_checkpoint(tmp_path, capsys, five_demos):
    """``--resume`` is a flag as in imle finetune (a path still works)."""
    from imle_agents import IMLEAgent

    out = tmp_path / "run"
    main(["train", "--demos", str(five_demos), "--steps", "3", "--out", str(out), *TINY])
    main(["train", "--demos", str(five_demos), "--steps", "5", "--out", str(out), "--resume"])
    assert "resuming at step 3: 2 more, to 5" in capsys.readouterr().out
    assert IMLEAgent.load(out / "agent.zip").num_steps == 5


def test_sigterm_is_handled_as_ctrl_c():
    import os
    import signal
    import time

    from imle_agents.train_cli import terminate_as_interrupt

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt), terminate_as_interrupt():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
    assert signal.getsignal(signal.SIGTERM) is before  # put back afterwards


@pytest.mark.parametrize("argv, named", [
    (["--steps", "-5"], "--steps must be positive, got -5"),
    (["--minutes", "0"], "--minutes must be positive, got 0"),
    (["--minutes", "-1"], "--minutes must be positive, got -1"),
    ([], "give a training budget"),
    (["--steps", "3", "--agent", "steered"], "fine-tuned checkpoint's class"),
    (["--steps", "3", "--agent", "gan"], "'gan' is not an agent; choose one of diffusion"),
])
def test_train_refuses_what_would_train_nothing(tmp_path, argv, named, five_demos):
    import imle_agents.finetune.steered  # noqa: F401  - registers the steered class

    with pytest.raises(SystemExit, match=named):
        main(["train", "--demos", str(five_demos), "--out", str(tmp_path / "r"), *argv])
    assert not (tmp_path / "r" / "agent.zip").exists()


@pytest.mark.parametrize("argv, named", [
    (["demo", "--minutes", "0"], "--minutes must be positive"),
    (["eval", str(Path(__file__).resolve().parent.parent / "data/pusht_imle_format1.zip"),
      "--episodes", "0"], "--episodes must be at least 1"),
])
def test_demo_and_eval_refuse_empty_budgets(argv, named):
    with pytest.raises(SystemExit, match=named):
        main(argv)


@pytest.mark.parametrize("checkpoint, steps, sampling", [
    ("pusht_flow_format1.zip", 3, "(Euler sampling, 3 steps per chunk"),
    ("pusht_diffusion_format1.zip", 2, "(DDIM sampling, 2 steps per chunk"),
])
def test_eval_samples_each_chunk_in_the_steps_asked(checkpoint, steps, sampling, tmp_path,
                                                    capsys):
    ckpt = Path(__file__).resolve().parent.parent / "data" / checkpoint
    main(["eval", str(ckpt), "--episodes", "1", "--n-envs", "1",
          "--inference-steps", str(steps), "--json", str(tmp_path / "eval.json")])
    assert sampling in capsys.readouterr().out
    assert json.loads((tmp_path / "eval.json").read_text())["inference_steps"] == steps


@pytest.mark.parametrize("checkpoint, steps, named", [
    ("pusht_imle_format1.zip", "10", "pusht_imle_format1.zip (IMLEAgent, one pass a chunk)"),
    ("pusht_flow_format1.zip", "0", "--inference-steps must be at least 1, got 0"),
    ("pusht_diffusion_format1.zip", "101", "n_inference_steps must be in 1..n_train_steps"),
])
def test_eval_refuses_inference_steps_it_cannot_use(checkpoint, steps, named, capsys):
    ckpt = Path(__file__).resolve().parent.parent / "data" / checkpoint
    with pytest.raises(SystemExit) as stop:
        main(["eval", str(ckpt), "--episodes", "1", "--inference-steps", steps])
    assert named in str(stop.value.code) + capsys.readouterr().err


def test_a_file_or_checkpoint_of_another_env_is_refused_by_name(tmp_path, five_demos):
    with pytest.raises(SystemExit, match="holds demos of imle/PushT-v0, not of "
                                         "imle/UR3BlockPush-v0"):
        main(["train", "--demos", str(five_demos), "--env", "imle/UR3BlockPush-v0",
              "--steps", "1", "--out", str(tmp_path / "r")])
    ckpt = Path(__file__).resolve().parent.parent / "data/pusht_imle_format1.zip"
    with pytest.raises(SystemExit, match="trained in imle/PushT-v0"):
        main(["eval", str(ckpt), "--env", "imle/UR3BlockPush-v0", "--episodes", "1"])


@pytest.mark.parametrize("argv, named", [
    (["collect", "-n", "-2", "-o", "never.hdf5"], "-n must be at least 1"),
    (["replay", str(SHIPPED_PUSHT), "--demo", "300"], "holds demos 0..199"),
    (["train", "--demos", str(SHIPPED_PUSHT), "--steps", "1", "--out", "never",
      "--config", "down_dims=32,64"], "down_dims takes a list, like down_dims=\\[256, 512"),
])
def test_bad_numbers_get_one_line_naming_the_fix(argv, named, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as stop:
        main(argv)
    message = str(stop.value.code) + capsys.readouterr().err
    assert re.search(named, message), message
    assert not list(tmp_path.iterdir())  # nothing written


@pytest.mark.skipif(importlib.util.find_spec("robosuite") is not None,
                    reason="robosuite is installed here: the robomimic venv collects for real")
@pytest.mark.parametrize("argv", [
    ["collect", "--env", "imle/Lift-v0", "-n", "1", "-o", "never.hdf5", "--workers", "2"],
    ["serve", "--driver", "my_robot.driver:MyArm", "--token", "a-long-enough-token"],
    ["collect", "--env", "imle/PushT-v1", "-n", "1", "-o", "never.hdf5"],
])
def test_a_missing_package_module_or_env_is_one_line(argv, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as stop:
        main(argv)
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "Traceback" not in err and len(err.splitlines()) == 1, err
    assert "collect imle" not in err  # no progress bar before the error
    assert not list(tmp_path.iterdir())
