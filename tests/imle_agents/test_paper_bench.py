"""``imle bench paper``: the paper's Table II grid runs end to end, resumes (a finished run
is skipped, a cut run goes on from its last evaluation), refuses bad input by name, and
its table puts the paper's figure beside each of ours."""

import json
import re
import sys
import time
from pathlib import Path

import pytest

from imle_agents.bench import paper, paper_table
from imle_agents.common.callbacks import TimedEvalCallback


def bench(monkeypatch, *argv):
    monkeypatch.setattr(sys, "argv", ["paper", *argv])
    paper.main()


@pytest.mark.slow
def test_the_documented_command_runs_end_to_end_and_resume_skips_it(tmp_path, monkeypatch,
                                                                    fake_clock):
    fake_clock.tick = 0.05  # 0.2 minutes: about 120 steps, however busy the CPU is
    out = tmp_path / "out"
    args = ["--tasks", "pusht", "--regimes", "20", "--methods", "imle", "--minutes", "0.2",
            "--episodes", "4", "--evals", "2", "--out", str(out)]
    bench(monkeypatch, *args)
    saved = json.loads((out / "paper" / "pusht_20_imle_seed0.json").read_text())
    assert saved["n_demos"] == 20 and saved["budget"] == {"minutes": 0.2}
    assert saved["demos"] == "datasets/pusht/pusht_expert_200.hdf5"  # the same on any checkout
    assert len(saved["evaluations"]) == 2
    first = saved["evaluations"][0]
    assert set(first["rows"]) == {"imle", "imle_no_consistency"}  # one agent, both rows
    assert 0 < first["train_minutes"] < saved["evaluations"][1]["train_minutes"]
    assert not list((out / "paper" / "partial").iterdir())  # the finished run's part is gone
    from imle_agents import IMLEAgent

    kept = IMLEAgent.load(out / "paper" / "pusht_20_imle_seed0.zip")  # its agent stays
    assert kept.num_steps == saved["gradient_steps"]
    text = (out / "paper.md").read_text()
    assert "(0.10/0.07)" in text and "not run (0.59/0.54)" in text  # the paper's beside
    assert (out / "paper.png").exists()
    with pytest.raises(SystemExit, match="--resume"):
        bench(monkeypatch, *args)
    monkeypatch.setattr(paper, "run", lambda *a, **k: pytest.fail("trained again"))
    bench(monkeypatch, *args, "--resume")
    # Another budget for a task already run here would mix results: refused by name.
    with pytest.raises(SystemExit, match="pusht was run .* minutes 0.2 \\(asked: 0.3\\)"):
        bench(monkeypatch, *args[:7], "0.3", *args[8:], "--resume")
    with pytest.raises(SystemExit, match="episodes = 4, not 5"):
        bench(monkeypatch, *args[:9], "5", *args[10:], "--resume")


@pytest.mark.slow
def test_a_cut_run_resumes_from_its_last_evaluation(tmp_path, monkeypatch):
    out = tmp_path / "out"
    args = ["--tasks", "pusht", "--regimes", "20", "--methods", "flow", "--steps", "6",
            "--evals", "2", "--episodes", "2", "--seeds", "0,1", "--out", str(out)]
    real_scorer, cuts = paper.scorer, []
    first_done = out / "paper" / "pusht_20_flow_seed0.json"

    def cut_in_the_second_run(method, episodes, async_envs):
        score = real_scorer(method, episodes, async_envs)

        def scored(agent):
            if first_done.exists() and agent.num_steps == 6 and not cuts:  # seed 1's last
                cuts.append(agent.num_steps)
                raise KeyboardInterrupt
            return score(agent)
        return scored

    monkeypatch.setattr(paper, "scorer", cut_in_the_second_run)
    with pytest.raises(SystemExit) as stop:
        bench(monkeypatch, *args)
    assert stop.value.code == 130
    part = json.loads((out / "paper" / "partial" / "pusht_20_flow_seed1.json").read_text())
    assert [e["step"] for e in part["evaluations"]] == [3]
    # The table written at the cut already holds the run that finished before it.
    assert "| Push-T | 20 demos | Flow Matching (1 step) | 0 |" in (out / "paper.md").read_text()
    bench(monkeypatch, *args, "--resume")
    saved = json.loads((out / "paper" / "pusht_20_flow_seed1.json").read_text())
    assert [e["step"] for e in saved["evaluations"]] == [3, 6]  # 3 steps more, not 6
    assert saved["evaluations"][0] == part["evaluations"][0]
    assert saved["gradient_steps"] == 6


@pytest.mark.parametrize("flag, value, named", [
    ("--tasks", "pusht,mars", "mars is not one of pusht, ur3, kitchen"),
    ("--methods", "gan", "gan is not one of imle, diffusion, flow"),
    ("--regimes", "50", "50 is not one of full, 20"),
    ("--minutes", "-1", "must be positive"),
    ("--minutes", "mars=3", "'mars' is not one of"),
    ("--demos", "pusht", "task=FILE"),
])
def test_bad_choices_are_refused_with_the_valid_ones(tmp_path, monkeypatch, flag, value, named):
    with pytest.raises(SystemExit, match=named):
        bench(monkeypatch, flag, value, "--out", str(tmp_path))


def test_a_demo_file_of_another_task_is_refused(tmp_path, monkeypatch):
    from imle_gym.demos.shipped import shipped_demos

    with pytest.raises(SystemExit, match="not of ur3's env 'imle/UR3BlockPush-v0'"):
        bench(monkeypatch, "--tasks", "ur3", "--demos", f"ur3={shipped_demos('pusht')}",
              "--out", str(tmp_path))


def fake_run(task, regime, method, seed, successes, scores=None, demos=None):
    evaluations = [{"step": 10 * (i + 1), "train_minutes": float(i + 1),
                    "rows": {row: {"success": s[i],
                                   **({"score": scores[row][i]} if scores else {})}
                             for row, s in successes.items()}}
                   for i in range(len(next(iter(successes.values()))))]
    return {"task": task, "regime": regime, "method": method, "seed": seed,
            "demos": demos or f"datasets/{task}.hdf5", "n_demos": 20 if regime == "20" else 200,
            "budget": {"minutes": 4}, "evals": 4, "episodes": 50,
            "evaluations": evaluations, "machine": {"cpu": "test cpu"}}


def test_the_table_is_laid_out_as_table_ii_with_the_papers_figures(tmp_path):
    folder = tmp_path / "paper"
    folder.mkdir()
    runs = [fake_run("can", "20", "imle", 0, {"imle": [0.2, 0.6, 0.4, 0.5],
                                               "imle_no_consistency": [0.1, 0.3, 0.3, 0.3]}),
            fake_run("can", "20", "imle", 1, {"imle": [0.4, 0.4, 0.4, 0.4],
                                               "imle_no_consistency": [0.3, 0.3, 0.3, 0.3]}),
            fake_run("can", "full", "diffusion", 0, {"diffusion": [0.9, 1.0, 0.9, 0.8]}),
            fake_run("pusht", "full", "flow", 0, {"flow": [0.0, 0.02, 0.04, 0.0]},
                     scores={"flow": [0.3, 0.6, 0.5, 0.4]},
                     demos="datasets/pusht/pusht_expert_200.hdf5")]
    for r in runs:
        paper.write_json(folder / f"{r['task']}_{r['regime']}_{r['method']}_seed{r['seed']}.json",
                         r)
    text = paper_table.summarise(folder, ["lift needs robosuite: ..."])
    # max over evaluations / mean of the last 3, averaged over the two seeds
    assert "0.50/0.45 (0.50/0.41)" in text  # IMLE, Can, 20 demos: ours (paper)
    assert "0.30/0.30 (0.44/0.40)" in text
    assert "1.00/0.90 (0.99/0.98)" in text  # Diffusion, Can, all demos
    assert "0.60/0.50 (0.36/0.34)" in text  # Push-T: the episode score, as the paper's
    # Kitchen has no 20-demo block in the paper: neither side has a cell there
    assert "| - (-) |" in text and "not run (-)" not in text
    assert "training seeds [0, 1]" in text and "test cpu" in text and "can 4 min" in text
    assert "Not run here: lift needs robosuite" in text
    # The data notes name what each task's runs trained on: a shipped file by its note, a
    # user's file by its path and size, a task that did not run by the file it would use.
    assert "Push-T: ours 200 scripted-expert demos, the paper's" in text
    assert "Can: ours 200 demos of datasets/can.hdf5, the paper's" in text
    assert "UR3 Block Push: ours 200 scripted-expert demos recorded with 1 cm" in text
    assert "| Can | 20 demos | 0.50/0.45 | 0.30/0.30 | +0.15 | +0.01 | 2 |" in text
    # Every run is listed with its curve and CPU, tasks in the table's order, all demos first.
    listed = text.split("The runs")[1]
    assert ("| Can | 20 demos | IMLE Policy (w/out consistency) | 1 | 4 min | - | "
            "0.30, 0.30, 0.30, 0.30 | test cpu | - |") in listed
    assert "| Push-T | 100% dataset | Flow Matching (1 step) | 0 | 4 min | - | 0.30, 0.60" in listed
    assert listed.index("Push-T") < listed.index("| Can | 100% dataset") < listed.index(
        "| Can | 20 demos")
    assert (tmp_path / "paper.png").exists()


def test_evaluations_are_left_out_of_a_time_budget(pusht_demos, fake_clock):
    import imle_gym
    from imle_agents import FlowMatchingAgent

    agent = FlowMatchingAgent("MlpPolicy", imle_gym.make("imle/PushT-v0"), seed=0,
                              down_dims=(16, 32), valid_fraction=0.0)

    def slow_evaluation(agent):
        fake_clock.sleep(0.5)
        return {"steps": agent.num_steps}

    callback = TimedEvalCallback(slow_evaluation, every_minutes=0.01)
    start = time.perf_counter()
    agent.learn(pusht_demos.subset(5, seed=0), max_minutes=0.04, callback=callback)
    wall = time.perf_counter() - start
    evaluations = len(callback.history)
    assert evaluations >= 3
    assert wall >= 0.04 * 60 + 0.5 * evaluations - 0.1  # trained the whole budget anyway
    assert callback.history[-1]["train_minutes"] == pytest.approx(0.04, abs=0.01)
    assert callback.history[-1]["step"] == agent.num_steps


def test_a_wall_clock_grid_keeps_its_cpu(tmp_path):
    """Minutes on one CPU are not minutes on another: resuming a task's wall-clock runs
    on a different CPU is refused by name; a step budget and a grid recorded before CPUs
    were kept are not."""
    grid = paper.Grid(tmp_path, {"evals": 5})
    grid.check_task("pusht", {"minutes": 20, "demos": "p.hdf5", "cpu": "AMD EPYC (family 23 "
                                                                      "model 1, avx2)"})
    grid.check_task("pusht", {"minutes": 20, "demos": "p.hdf5", "cpu": "AMD EPYC (family 23 "
                                                                      "model 1, avx2)"})
    with pytest.raises(SystemExit, match="cpu AMD EPYC \\(family 23 model 1, avx2\\) "
                                         "\\(asked: AMD EPYC \\(family 23 model 49.*one CPU"):
        grid.check_task("pusht", {"minutes": 20, "demos": "p.hdf5",
                                  "cpu": "AMD EPYC (family 23 model 49, avx2)"})
    grid.check_task("ur3", {"steps": 500, "demos": "u.hdf5"})
    grid.check_task("ur3", {"steps": 500, "demos": "u.hdf5"})
    grid.tasks["lift"] = {"minutes": 10, "demos": "l.hdf5"}  # written before CPUs were kept
    grid.check_task("lift", {"minutes": 10, "demos": "l.hdf5", "cpu": "anything"})
    assert "cpu" not in json.loads((tmp_path / "grid.json").read_text())["tasks"]["lift"]



def test_a_task_that_would_be_refused_stops_the_grid_before_anything_trains(tmp_path,
                                                                           monkeypatch):
    """A grid that reaches a task made on another CPU only after hours of other tasks is
    refused at once, by name, before the tasks ahead of it train."""
    folder = tmp_path / "paper"
    folder.mkdir()
    settings = {"evals": 5, "episodes": 50, "small": paper.SMALL,
                "subset_seed": paper.SUBSET_SEED}
    ur3 = {"minutes": 20, "demos": paper.task_demos("ur3", {}).name, "cpu": "another CPU"}
    (folder / "grid.json").write_text(json.dumps({"settings": settings,
                                                  "tasks": {"ur3": ur3}}))

    class Trained(Exception):
        pass

    def train(task, *args, **kwargs):
        raise Trained(task)

    monkeypatch.setattr(paper, "run", train)
    args = ["--tasks", "pusht,ur3", "--methods", "flow", "--regimes", "20", "--resume",
            "--out", str(tmp_path)]
    with pytest.raises(SystemExit, match="ur3 was run .* cpu another CPU .*one CPU"):
        bench(monkeypatch, *args)
    ur3["cpu"] = paper.machine()["cpu_id"]  # the same grid on its own CPU goes on
    (folder / "grid.json").write_text(json.dumps({"settings": settings,
                                                  "tasks": {"ur3": ur3}}))
    with pytest.raises(Trained, match="pusht"):
        bench(monkeypatch, *args)

ROOT = Path(__file__).resolve().parents[2]
#: The grids whose runs and tables are committed, each table beside its folder of runs.
COMMITTED_GRIDS = ["benchmarks/paper", "benchmarks/amd-epyc-zen1/paper"]


@pytest.mark.parametrize("folder", COMMITTED_GRIDS)
def test_a_committed_table_is_what_its_committed_runs_give(folder):
    """A reader checks a figure against its JSON: the committed ``paper.md`` must be the
    table its committed runs make now (regenerate it with ``paper_table.summarise``)."""
    runs = paper_table.load_runs(ROOT / folder)
    assert runs, f"no committed runs in {folder}"
    assert (ROOT / f"{folder}.md").read_text() == paper_table.report(runs) + "\n"


def test_the_docs_table_ii_is_the_committed_grid():
    """docs/benchmarks.md's Table II (bold aside) holds the committed grid's cells."""
    def rows(text: str) -> list[str]:
        start = text.index("| policy: ours (paper) |")
        block = text[start:text.index("\n\n", start)]
        return [re.sub(r"\s+", " ", line.replace("**", "")) for line in block.splitlines()]

    made = rows(paper_table.report(paper_table.load_runs(ROOT / "benchmarks" / "paper")))
    shown = rows((ROOT / "docs" / "benchmarks.md").read_text())
    assert len(shown) >= 10 and shown[0] == made[0]
    assert [row for row in shown if row not in made] == []
