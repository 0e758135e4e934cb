"""Every command and Python snippet of the docs runs as written, with its budgets
shrunk by rule: README.md, docs/quickstart.md, docs/agents.md, docs/datasets.md and the
env pages (:data:`PAGES`). Not yet covered: docs/finetune.md and docs/benchmarks.md,
whose commands are the recipes of hour-long measurements on checkpoints other suites
make; docs/envs/lerobot.md runs in the LeRobot venv
(plugins/lerobot_policy_imle/tests/test_plugin.py).

Each page's blocks run in order in one scratch folder that sees the checkout's
``datasets/`` (so a command may use what an earlier one wrote, as a reader would). What
cannot run here is in :data:`SKIPPED` / :data:`SKIPPED_PY`, each with its reason; a
command that matches no rule and fails, fails the test. A block tagged ```` ```bash
robomimic ```` needs robosuite: it runs in the robomimic venv (README.md's second test
command), and only those blocks run there.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = ["README.md", "docs/quickstart.md", "docs/agents.md", "docs/datasets.md",
         "docs/envs/pusht.md", "docs/envs/ur3_block_push.md", "docs/envs/kitchen.md",
         "docs/envs/real_robot.md", "docs/envs/robomimic.md", "docs/scaling.md"]
#: Flag -> the value a test run uses (wall-clock and step budgets, episodes, demos).
SHRINK = {"--minutes": "0.05", "--steps": "3", "--episodes": "2", "-n": "2",
          "--epochs": "1"}
#: Python keyword -> value, for the snippets.
SHRINK_PY = {"n_steps": "3", "n_episodes": "2"}
#: Commands that do not run in the test, by how they start, and why.
SKIPPED = {
    "python3 -m venv": "the install commands: CI runs them, each in a venv of its own",
    "python3.12 -m venv": "the LeRobot venv's install and tests: CI runs it as written",
    "pip install": "installs: CI's venvs have every extra the tests need",
    "export ": "shell state for the robot commands below, which are skipped",
    "imle serve": "a server left running in the background (tests/imle_gym/"
                  "test_real_robot.py serves and records through it)",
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
    text = (ROOT / page).read_text()
    return [(lang, tags.strip(), code)
            for lang, tags, code in re.findall(r"```(\w*)([^\n]*)\n(.*?)```", text, re.S)]


def commands(code: str) -> list[str]:
    """A shell block's commands: continuation lines joined, comments dropped."""
    joined = re.sub(r"\\\n\s*", " ", code)
    return [line.split(" #", 1)[0].strip() for line in joined.splitlines()
            if line.strip() and not line.lstrip().startswith("#")]


def skip_reason(command: str) -> str | None:
    for start, reason in SKIPPED.items():
        if command.startswith(start) or (start.endswith("--nproc") and "--nproc" in command):
            return reason
    return None


def shrunk(argv: list[str]) -> list[str]:
    out = list(argv)
    for i, arg in enumerate(out[:-1]):
        if arg in SHRINK:
            out[i + 1] = SHRINK[arg]
    if out[:2] == ["imle", "demo"] and "--minutes" not in out:  # the main job's 11 minutes
        out += ["--minutes", SHRINK["--minutes"], "--episodes", SHRINK["--episodes"]]
    return out


def shrunk_python(code: str) -> str:
    for key, value in SHRINK_PY.items():
        code = re.sub(rf"\b{key}=[\d_]+", f"{key}={value}", code)
    return code


def steps(page: str, robomimic: bool | None = None) -> list[tuple[str, list[str] | str]]:
    """What the page asks a reader to run: ("sh", argv), ("py", code), ("skip", why).
    ``robomimic``: whether this venv has robosuite (default: look); with it, only the
    blocks tagged ``robomimic`` run, without it those are skipped."""
    robomimic = has_robosuite() if robomimic is None else robomimic
    out = []
    session = ""  # a page's Python blocks continue one another, as in one interpreter
    for language, tags, code in blocks(page):
        if ("robomimic" in tags.split()) != robomimic:
            why = ("robosuite's tasks run in the robomimic venv" if not robomimic else
                   "the main venv runs it")
            out.append(("skip", f"{code.strip()[:60]}: {why}"))
        elif language == "python":
            why = next((r for line, r in SKIPPED_PY.items() if line in code), None)
            out.append(("skip", f"a Python block: {why}") if why else
                       ("py", shrunk_python(session + code)))
            if not why:
                session += code + "\n"
        elif language in ("bash", "sh", ""):
            for command in commands(code):
                why = skip_reason(command)
                out.append(("skip", f"{command}: {why}") if why else
                           ("sh", shrunk(shlex.split(command))))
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


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES)
def test_every_command_of_the_page_runs(page, tmp_path, small_datasets):
    (tmp_path / "datasets").symlink_to(small_datasets)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    ran = 0
    for kind, what in steps(page):
        if kind == "skip":
            continue
        if kind == "py":
            argv = [sys.executable, "-c", what]
        else:
            assert what[0] == "imle", f"{page}: not an imle command: {what}"
            argv = [sys.executable, "-m", "imle_agents.cli", *what[1:]]
        result = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True,
                                timeout=600)
        shown = " ".join(what) if kind == "sh" else "a Python block"
        assert result.returncode == 0, (f"{page}: `{shown}` failed:\n"
                                        f"{result.stdout[-1500:]}\n{result.stderr[-3000:]}")
        ran += 1
    if not ran:
        pytest.skip(f"{page}: every block of it is for the other venv or skipped by rule")


def test_the_rules_cover_every_page_command_and_skip_for_a_reason():
    """Each command is run (shrunk), or skipped with its reason; a budget flag found in a
    command is always shrunk."""
    for page in PAGES:
        for kind, what in steps(page):
            if kind == "sh":
                for flag, value in SHRINK.items():
                    if flag in what:
                        assert what[what.index(flag) + 1] == value, (page, what)
            elif kind == "skip":
                assert ": " in what
    assert shrunk(["imle", "demo", "--out", "d"])[-4:] == ["--minutes", "0.05",
                                                           "--episodes", "2"]
    assert shrunk_python("agent.learn(f, n_steps=5_000)") == "agent.learn(f, n_steps=3)"
