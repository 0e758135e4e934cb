"""``imle demo``, README's first command: an interrupted run keeps its training and the
command it prints goes on to the same report; an earlier run is never replaced silently."""

import json
from types import SimpleNamespace

import pytest

from imle_agents import IMLEAgent, report
from imle_agents.cli import main


def test_an_interrupted_demo_keeps_its_steps_and_the_printed_command_finishes_it(
        tmp_path, capsys, monkeypatch, five_demos):
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--demos", str(five_demos), "--minutes", "0.3",
            "--episodes", "1"]
    learn = IMLEAgent.learn

    def three_steps_then_ctrl_c(agent, demos, **kwargs):
        learn(agent, demos, n_steps=3)
        raise KeyboardInterrupt

    with monkeypatch.context() as patched:
        patched.setattr(IMLEAgent, "learn", three_steps_then_ctrl_c)
        # The main job's clock says those steps took 3 s (of the 18), whatever this CPU.
        patched.setattr(report, "time", SimpleNamespace(perf_counter=iter([0.0, 3.0]).__next__))
        with pytest.raises(SystemExit) as stop:
            main(argv)
    assert stop.value.code == 130
    err = capsys.readouterr().err
    assert "Traceback" not in err and "keeps the training done" in err
    assert IMLEAgent.load(out / "agent.zip").num_steps == 3
    assert json.loads((out / "training.json").read_text()) == {"train_minutes": 0.05,
                                                                "num_steps": 3}
    assert not (out / "metrics.json").exists()  # no report of a half-trained agent

    again = err.split("with: imle ", 1)[1].split()
    assert again[-1] == "--resume"
    main(again)  # as a user would paste it: the minutes left, then the report
    said = capsys.readouterr().out
    assert "for 0.25 min (of 0.3; 0.05 done, step 3)" in said
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["num_steps"] > 3 and set(metrics["evaluations"]) == {"plain", "consistency"}
    assert (out / "rollouts.mp4").exists() and (out / "summary.md").exists()

    with pytest.raises(SystemExit) as refused:  # a second plain run replaces nothing
        main(argv)
    assert refused.value.code == 2
    assert "--overwrite" in capsys.readouterr().err
    assert IMLEAgent.load(out / "agent.zip").num_steps == metrics["num_steps"]


def test_resume_without_a_run_is_refused_in_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as refused:
        main(["demo", "--out", str(tmp_path / "none"), "--resume"])
    assert refused.value.code == 2
    err = capsys.readouterr().err
    assert "is not there; run without --resume" in err and "Traceback" not in err


def test_resume_with_a_corrupt_training_record_is_refused_in_one_line(
        tmp_path, capsys, five_demos):
    out = tmp_path / "demo"
    main(["demo", "--out", str(out), "--demos", str(five_demos), "--minutes", "0.01",
          "--episodes", "1"])
    capsys.readouterr()
    (out / "training.json").write_text("{not json")
    with pytest.raises(SystemExit) as refused:
        main(["demo", "--out", str(out), "--demos", str(five_demos), "--resume"])
    assert refused.value.code == 2
    err = capsys.readouterr().err
    assert "is not a training record" in err and "Traceback" not in err
