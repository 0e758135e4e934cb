"""Every command and Python snippet of the docs runs as written, with its budgets
shrunk by rule: README.md and every page of docs/ (:data:`PAGES`); docs/envs/lerobot.md
runs in the LeRobot venv (plugins/lerobot_policy_imle/tests/test_plugin.py).

Each page's blocks run in order in one scratch folder that sees the checkout's
``datasets/`` (so a command may use what an earlier one wrote, as a reader would); its
Python blocks share one interpreter (:class:`PythonSession`), as a reader's do. What
cannot run here is in :data:`SKIPPED` / :data:`SKIPPED_PY`, each with its reason; a
command that matches no rule and fails, fails the test. A block tagged ```` ```bash
robomimic ```` needs robosuite, as does a line that starts with ``.venv-robomimic/bin/``:
they run in the robomimic venv (README.md's second test command), and only they run
there. Checkpoints that hour-long suites write and a page then reads
(:data:`MADE_ELSEWHERE`) are stood in for by a 3-step agent of the same task; a line
that repeats an earlier one of its page with other methods, seeds, budget or folder runs
once (a line reading that folder is left out with it), and a suite's list of tasks or
methods runs its first. Evaluations play one episode.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import zlib
from pathlib import Path

import pytest

from tests.docs_sessions import CliSession, PythonSession

ROOT = Path(__file__).resolve().parents[1]
PAGES = ["README.md", "docs/quickstart.md", "docs/agents.md", "docs/datasets.md",
         "docs/envs/pusht.md", "docs/envs/ur3_block_push.md", "docs/envs/kitchen.md",
         "docs/envs/real_robot.md", "docs/envs/robomimic.md", "docs/scaling.md",
         "docs/finetune.md", "docs/benchmarks.md"]
#: Pages with blocks that run elsewhere, and where.
ELSEWHERE = {"docs/envs/lerobot.md": "plugins/lerobot_policy_imle/tests/test_plugin.py, "
                                     "in the LeRobot venv"}
#: Flag -> the value a test run uses (wall-clock, step and env-step budgets, episodes,
#: demos, evaluations, training seeds).
SHRINK = {"--minutes": "0.05", "--steps": "3", "--episodes": "1", "-n": "2",
          "--epochs": "1", "--env-steps": "800", "--eval-freq": "800",
          "--eval-episodes": "2", "--evals": "2", "--seeds": "0", "--n-latents": "4"}
#: Flags whose value is a list of tasks or of a suite's methods keep its first (each is
#: a run of the same machinery; the baselines train and act in tests of their own).
FIRST_ITEM = ("--tasks", "--methods")
#: Flags a command gets where it has no budget, by how it starts: the main job's 11
#: minutes, the Table II grid's per-task budgets, fine-tuning's 2,000-step warm start
#: (one wrapper step: an episode for ``--method episode``), 50-episode evaluations and
#: the steering headroom's 10 episodes of each of 32 codebook latents, the DSRL
#: settings' minutes of learning each.
EPISODES = SHRINK["--episodes"]
ADDED = {("imle", "demo"): {"--minutes": SHRINK["--minutes"], "--episodes": EPISODES},
         ("imle", "bench", "paper"): {"--minutes": SHRINK["--minutes"], "--evals": "2",
                                      "--episodes": EPISODES},
         ("imle", "bench", "wallclock"): {"--episodes": EPISODES},  # 50 test episodes a method
         # The smallest batch over the baseline's 10, episodes of 2 steps.
         ("imle", "bench", "eval-batch"): {"--episodes": "11", "--steps": "2"},
         ("imle", "bench", "steering-headroom"): {"--episodes": EPISODES, "--n-latents": "4"},
         ("imle", "finetune"): {"--warm-start": "1", "--eval-episodes": "2"},
         # Two of the five settings (the others build 3x2048 networks: minutes a run).
         ("imle", "bench", "dsrl-settings"): {"--settings": "default,sac-na",
                                              "--toy-steps": "40", "--toy-seconds": "10",
                                              "--pusht-seconds": "3"}}
BUDGETS = ("--minutes", "--steps")  # a line with one of these keeps its own
#: Flag of a line -> flags it gets where it does not set them: a fine-tuning preset's 20
#: critic updates per vector step become 2 (the preset's networks and critic still run).
ADDED_WITH = {"--preset": {"--gradient-steps": "2"}}
#: A placeholder value the docs write for the reader to choose -> the one a test uses
#: (``DIR``: a folder of the line's own, so two lines with it do not share one).
PLACEHOLDERS = {"S": "0", "DIR": "runs/dir_{line}"}
#: Python keyword -> value, for the snippets; and SB3's positional ``learn(N)``.
#: One gradient step: the snippets build the paper-size UNet (about 7 s a step here).
SHRINK_PY = {"n_steps": "1", "n_episodes": "2", "total_timesteps": "64"}
SB3_LEARN = (r"\.learn\([\d_]+\)", ".learn(64)")
#: Checkpoints a page reads that an hour-long suite writes -> the demos of their task:
#: ``imle bench finetune-pusht`` (bc_20, bc_200) and ``imle bench wallclock --task ur3
#: --save-agents`` at 20 and 60 minutes; the Can agent of docs/agents.md's robomimic run;
#: the Kitchen agent of ``imle bench paper`` that docs/envs/kitchen.md reads.
MADE_ELSEWHERE = {
    "results/finetune_pusht/bc_20.zip": "datasets/pusht/pusht_expert_200.hdf5",
    "results/finetune_pusht/bc_200.zip": "datasets/pusht/pusht_expert_200.hdf5",
    **{f"results/bench_amd/wallclock_ur3{dart}/imle_{m}min_seed0.zip":
       "datasets/ur3_block_push/ur3_dart_200.hdf5" for dart in ("", "_dart") for m in (20, 60)},
    "results/can_imle/agent.zip": "datasets/robomimic/can_expert_200.hdf5",
    # The grid's Kitchen hour (its agent is not committed: 68 MB).
    "benchmarks/paper/kitchen_full_imle_seed0.zip": "datasets/kitchen/kitchen_dart_200.hdf5",
    # The grid's UR3 agents (60-70 MB each, not committed either).
    **{f"benchmarks/paper/ur3_full_{m}_seed0.zip": "datasets/ur3_block_push/ur3_dart_200.hdf5"
       for m in ("imle", "flow")},
    "benchmarks/paper/toolhang_full_imle_seed0.zip": "datasets/robomimic/toolhang_expert_100.hdf5",
    "benchmarks/paper/square_full_flow_seed0.zip": "datasets/robomimic/square_expert_100.hdf5",
}
#: Flags whose values a repeated line may change and still be the same line to test (a
#: budget too: the same training for longer). A later line that reads what a repeat
#: would have written in its ``--out`` folder is left out with it.
REPEAT_FLAGS = ("--methods", "--seeds", "--out", "--regimes", "--minutes", "--steps")
#: Commands that do not run in the test, by how they start, and why.
SKIPPED = {
    "python3 -m venv": "the install commands: CI runs them, each in a venv of its own",
    "python3.12 -m venv": "the LeRobot venv's install and tests: CI runs it as written",
    "pip install": "installs: CI's venvs have every extra the tests need",
    "export ": "shell state for the robot commands below, which are skipped",
    "imle serve": "a server left running in the background (tests/imle_gym/"
                  "test_real_robot*.py serve and record through it)",
    "imle record": "mouse teleop needs a person at a window (the expert teleop is tested)",
    "python -c": "connects to the server above",
    "imle train ... --nproc": "a placeholder line (`...`); torchrun: test_distributed.py",
    "torchrun": "two machines; tests/imle_agents/test_distributed.py runs torchrun on one",
    "python -m venv": "the robomimic venv's install: README.md's second test command",
    "python -m pytest": "the robomimic venv's tests: README.md's second test command",
    "imle import-demos kitchen_complete-v0.hdf5": "D4RL's file is a download (no network "
        "here); tests/imle_gym/test_offline_rl_formats.py imports one in its layout",
    "imle import-demos D4RL/": "a Minari hub dataset (no network here); "
        "tests/imle_gym/test_offline_rl_formats.py imports a local Minari dataset",
    "imle bench paper --resume": "the whole Table II grid (days on a CPU); its parts, "
        "lines of the same command, run",
    "imle bench paper --steps": "a GPU (--device cuda); the same grid runs on the CPU",
    "imle finetune results/can_imle/": "robosuite's Can: the same methods as the Push-T "
        "and UR3 lines, which run; a Can episode that the 3-step stand-in fails costs 9 s, "
        "over a minute a line",
    ".venv-robomimic/bin/imle bench paper": "the grid's robosuite part: the same command "
        "as its Push-T and Kitchen lines, which run; a robosuite policy that fails costs "
        "9 s a test episode (400 steps), some minutes for the six runs of one task",
}
#: Python blocks that do not run in the test, by a line they hold, and why.
SKIPPED_PY = {
    'address="127.0.0.1:5555"': "connects to a server left running (tests/imle_gym/"
                                "test_real_robot.py evaluates through the proxy)",
    "lift/ph/low_dim_v141.hdf5": "robomimic's own download (no network here); "
                                 "tests/imle_gym/test_robomimic_files.py loads its layout",
}


def has_robosuite() -> bool:
    import importlib.util

    return importlib.util.find_spec("robosuite") is not None


def blocks(page: str) -> list[tuple[str, str, str]]:
    """(language, tags, code) of every fenced block of ``page`` (```` ```bash robomimic ````:
    language bash, tags robomimic)."""
    return blocks_of_text((ROOT / page).read_text())


def blocks_of_text(text: str) -> list[tuple[str, str, str]]:
    return [(lang, tags.strip(), code)
            for lang, tags, code in re.findall(r"```(\w*)([^\n]*)\n(.*?)```", text, re.S)]


def commands(code: str) -> list[str]:
    """A shell block's commands: continuation lines joined, comments dropped."""
    joined = re.sub(r"\\\n\s*", " ", code)
    return [line.split(" #", 1)[0].strip() for line in joined.splitlines()
            if line.strip() and not line.lstrip().startswith("#")]


ROBOMIMIC_VENV_BIN = ".venv-robomimic/bin/"


def skip_reason(command: str) -> str | None:
    for start, reason in SKIPPED.items():
        if command.startswith(start) or command.removeprefix(ROBOMIMIC_VENV_BIN).startswith(
                start) or (start.endswith("--nproc") and "--nproc" in command):
            return reason
    return None


def added_flags(argv: list[str]) -> dict[str, str]:
    """The flags :data:`ADDED` gives a command by how it starts (where it lacks them)."""
    return {flag: value for start, flags in ADDED.items()
            if tuple(argv[:len(start)]) == start for flag, value in flags.items()}


def shrunk(argv: list[str]) -> list[str]:
    line = f"{zlib.crc32(' '.join(argv).encode()):08x}"
    out = [PLACEHOLDERS.get(arg, arg).format(line=line) for arg in argv]
    for i, arg in enumerate(out[:-1]):
        if arg in SHRINK:
            out[i + 1] = SHRINK[arg]
        elif arg in FIRST_ITEM:
            out[i + 1] = out[i + 1].split(",")[0]
    has_budget = any(flag in out for flag in BUDGETS)
    out += [part for flag, value in added_flags(out).items() if flag not in out and not (
        flag in BUDGETS and has_budget) for part in (flag, value)]
    for present, flags in ADDED_WITH.items():
        if present in out:
            out += [part for flag, value in flags.items() if flag not in out
                    for part in (flag, value)]
    return out


def repeat_key(argv: list[str]) -> tuple[str, ...]:
    """What a line is, for telling repeats apart: its words without the values of
    :data:`REPEAT_FLAGS` (a suite rerun with other methods, seeds or folder) and without
    ``--resume``/``--save-agents``."""
    key, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg in REPEAT_FLAGS:
            skip = True
        elif arg not in ("--resume", "--save-agents"):
            key.append(arg)
    return tuple(key)


def shrunk_python(code: str) -> str:
    for key, value in SHRINK_PY.items():
        code = re.sub(rf"\b{key}=[\d_]+", f"{key}={value}", code)
    return re.sub(*SB3_LEARN, code)


def steps(page: str, robomimic: bool | None = None) -> list[tuple[str, list[str] | str]]:
    """What the page asks a reader to run: ("sh", argv), ("py", code), ("skip", why).
    ``robomimic``: whether this venv has robosuite (default: look); with it, only the
    blocks tagged ``robomimic`` run, without it those are skipped."""
    return steps_of_text((ROOT / page).read_text(), robomimic)


def steps_of_text(text: str, robomimic: bool | None = None) -> list[tuple[str, list[str] | str]]:
    """:func:`steps` of a page's text."""
    robomimic = has_robosuite() if robomimic is None else robomimic
    other_venv = ("robosuite's tasks run in the robomimic venv" if not robomimic else
                  "the main venv runs it")
    out, seen, left_out, written = [], set(), [], set()
    for language, tags, code in blocks_of_text(text):
        tagged = "robomimic" in tags.split()
        if language == "python":
            why = next((r for line, r in SKIPPED_PY.items() if line in code), None)
            if tagged != robomimic:
                why = other_venv
            out.append(("skip", f"a Python block: {why}") if why else
                       ("py", shrunk_python(code)))
        elif language in ("bash", "sh", ""):
            for command in commands(code):
                needs_robosuite = tagged or command.startswith(ROBOMIMIC_VENV_BIN)
                why = other_venv if needs_robosuite != robomimic else skip_reason(command)
                argv = shrunk(shlex.split(command.removeprefix(ROBOMIMIC_VENV_BIN)))
                if not why and repeat_key(argv) in seen:
                    why = ("an earlier line of the page with other methods, seeds, budget "
                           "or folder")
                    if "--out" in argv[:-1]:
                        left_out.append(argv[argv.index("--out") + 1].rstrip("/") + "/")
                if not why and any(arg.startswith(folder) for arg in argv[1:]
                                   for folder in set(left_out) - written):
                    why = "reads what a line left out as a repeat would have written"
                if why:
                    out.append(("skip", f"{command}: {why}"))
                else:
                    seen.add(repeat_key(argv))
                    out.append(("sh", argv))
                    if "--out" in argv[:-1]:
                        written.add(argv[argv.index("--out") + 1].rstrip("/") + "/")
    return out


#: Demos per shipped file in the scratch folder's ``datasets/`` (a shrink rule too: a
#: command that renders, trains on or exports a shipped file takes this many).
SMALL_DEMOS = 25


def small_copy(src: Path, dst: Path, n: int) -> None:
    """The first ``n`` demos of ``src``, its attributes, layout and masks, at ``dst``."""
    import h5py
    import numpy as np

    with h5py.File(src, "r") as f, h5py.File(dst, "w") as g:
        for key, value in f.attrs.items():
            g.attrs[key] = value
        data = g.create_group("data")
        for key, value in f["data"].attrs.items():
            data.attrs[key] = value
        names = sorted(f["data"], key=lambda name: int(name.split("_")[-1]))[:n]
        for name in names:
            f.copy(f["data"][name], data, name)
        data.attrs["total"] = sum(int(f["data"][name].attrs["num_samples"]) for name in names)
        if "mask" in f:
            mask = g.create_group("mask")
            for key in f["mask"]:
                kept = [m for m in f["mask"][key][()] if m.decode() in names]
                mask.create_dataset(key, data=np.array(kept, dtype="S"))


@pytest.fixture(scope="module")
def small_datasets(tmp_path_factory) -> Path:
    """``datasets/`` with :data:`SMALL_DEMOS` demos of every shipped file."""
    out = tmp_path_factory.mktemp("datasets")
    for src in (ROOT / "datasets").rglob("*.hdf5"):
        dst = out / src.relative_to(ROOT / "datasets")
        dst.parent.mkdir(parents=True, exist_ok=True)
        small_copy(src, dst, SMALL_DEMOS)
    return out


#: The stand-ins' UNet: a quarter of the default's width, so that every command reading one
#: (fine-tuning, evaluation, headroom) runs its policy at a fraction of the cost; what
#: the page's command does with a checkpoint does not depend on its width.
STAND_IN_CONFIG = "down_dims=[16,32,64]"


def stand_in(folder: Path, path: str, env: dict) -> None:
    """A 3-step agent of the task of :data:`MADE_ELSEWHERE`'s ``path``, where the page
    reads that checkpoint and nothing of the page has written it; of the method the grid's
    name for it says (``{task}_{regime}_{method}_seed{S}.zip``), IMLE otherwise."""
    target = folder / path
    if target.exists():
        return
    out = folder / "stand_ins" / target.stem
    method = re.search(r"_(imle|diffusion|flow)_seed\d+\.zip$", path)
    subprocess.run([sys.executable, "-m", "imle_agents.cli", "train", "--demos",
                    MADE_ELSEWHERE[path], "--agent", method[1] if method else "imle",
                    "--steps", "3", "--config", STAND_IN_CONFIG,
                    "--out", str(out), "--overwrite"],
                   cwd=folder, env=env, check=True, capture_output=True, timeout=300)
    target.parent.mkdir(parents=True, exist_ok=True)
    (out / "agent.zip").rename(target)


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES)
def test_every_command_of_the_page_runs(page, tmp_path, small_datasets):
    (tmp_path / "datasets").symlink_to(small_datasets)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    ran, python, cli = 0, None, None
    try:
        for kind, what in steps(page):
            if kind == "skip":
                continue
            if kind == "py":
                python = python or PythonSession(tmp_path, env)
                ok, output = python.run(what)
                assert ok, f"{page}: a Python block failed:\n{what}\n{output[-3000:]}"
            else:
                assert what[0] == "imle", f"{page}: not an imle command: {what}"
                for path in set(what) & set(MADE_ELSEWHERE):
                    stand_in(tmp_path, path, env)
                cli = cli or CliSession(tmp_path, env)
                code, output = cli.run(what[1:], tmp_path)
                assert code == 0, f"{page}: `{' '.join(what)}` failed:\n{output[-4000:]}"
            ran += 1
    finally:
        for session in (python, cli):
            if session is not None:
                session.close()
    if not ran:
        pytest.skip(f"{page}: every block of it is for the other venv or skipped by rule")


def test_the_rules_cover_every_page_command_and_skip_for_a_reason():
    """Each command is run (shrunk), or skipped with its reason; a budget flag found in a
    command is always shrunk."""
    for page in PAGES:
        for kind, what in steps(page):
            if kind == "sh":
                added = added_flags(what)
                for flag, value in SHRINK.items():
                    if flag in what:  # the shrunk value, or the one a suite gets added
                        assert what[what.index(flag) + 1] in (value, added.get(flag)), \
                            (page, what)
            elif kind == "skip":
                assert ": " in what
    assert shrunk(["imle", "demo", "--out", "d"])[-4:] == ["--minutes", "0.05",
                                                           "--episodes", "1"]
    assert shrunk(["imle", "finetune", "a.zip", "--seed", "S"])[3:5] == ["--seed", "0"]
    assert shrunk_python("agent.learn(f, n_steps=5_000)") == "agent.learn(f, n_steps=1)"
    assert shrunk(["imle", "finetune", "a.zip", "--preset", "dsrl"])[-2:] == [
        "--gradient-steps", "2"]
    assert shrunk_python("SAC(p, env).learn(25_000)") == "SAC(p, env).learn(64)"
    # A suite rerun with other methods and seeds is one line to test; another task is not.
    lines = [shlex.split(f"imle bench wallclock --task {task} --methods {m} --seeds {s}")
             for task, m, s in (("ur3", "imle", "0"), ("ur3", "flow", "1"), ("pusht", "imle", "0"))]
    assert len({repeat_key(shrunk(line)) for line in lines}) == 2
    # The same training for longer is a repeat, and so is the evaluation of its folder.
    page = ("```bash\nimle train --demos d.hdf5 --steps 3000 --out a\nimle eval a/agent.zip\n"
            "imle train --demos d.hdf5 --minutes 20 --out b\nimle eval b/agent.zip\n```\n")
    ran = [what for kind, what in steps_of_text(page, robomimic=False) if kind == "sh"]
    assert [argv[:3] for argv in ran] == [["imle", "train", "--demos"],
                                          ["imle", "eval", "a/agent.zip"]]


def test_a_pages_python_blocks_share_one_interpreter_and_a_failure_is_shown(tmp_path):
    python = PythonSession(tmp_path, dict(os.environ))
    try:
        assert python.run("x = 41\nprint('made x')") == (True, "made x\n")
        ok, output = python.run("print(x + 1)\nraise ValueError('boom')")
        assert not ok and "42" in output and "ValueError: boom" in output
        assert python.run("import sys; sys.exit(3)")[0] is False  # exit is a failure too
        assert python.run("print(x)") == (True, "41\n")  # the session goes on
    finally:
        python.close()


def test_every_page_with_a_block_is_run():
    """A new docs page with a command or snippet joins :data:`PAGES` (or says where it
    runs), so nothing a reader is told to type goes untested."""
    pages = {str(path.relative_to(ROOT)) for path in [ROOT / "README.md",
                                                       *(ROOT / "docs").rglob("*.md")]
             if blocks(str(path.relative_to(ROOT)))}
    assert pages == set(PAGES) | set(ELSEWHERE)


def test_a_pages_commands_run_in_forked_children_that_report_exit_code_and_output(tmp_path):
    cli = CliSession(tmp_path, dict(os.environ))
    try:
        assert cli.run(["--help"], tmp_path)[0] == 0
        code, output = cli.run(["info", "no_such_file.hdf5"], tmp_path)
        assert code == 2 and "imle info: error" in output and "no_such_file.hdf5" in output
        code, output = cli.run(["bench", "no-such-suite"], tmp_path)
        assert code == 1 and "no benchmark suite 'no-such-suite'" in output
        (tmp_path / "sub").mkdir()
        assert cli.run(["--help"], tmp_path / "sub")[0] == 0  # each in its own folder
    finally:
        cli.close()
