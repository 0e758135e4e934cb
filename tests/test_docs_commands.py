"""Every command and Python snippet of the newcomer's pages runs as written, with its
budgets shrunk by rule (README.md and docs/quickstart.md; the other pages are not
covered yet).

Each page's blocks run in order in one scratch folder that sees the checkout's
``datasets/`` (so a command may use what an earlier one wrote, as a reader would). What
cannot run here is in :data:`SKIPPED`, each with its reason; a command that matches no
rule and fails, fails the test.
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
PAGES = ["README.md", "docs/quickstart.md"]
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
}


def blocks(page: str) -> list[tuple[str, str]]:
    """(language, code) of every fenced block of ``page``."""
    text = (ROOT / page).read_text()
    return re.findall(r"```(\w*)\n(.*?)```", text, re.S)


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


def steps(page: str) -> list[tuple[str, list[str] | str]]:
    """What the page asks a reader to run: ("sh", argv), ("py", code), ("skip", why)."""
    out = []
    for language, code in blocks(page):
        if language == "python":
            out.append(("py", shrunk_python(code)))
        elif language in ("bash", "sh", ""):
            for command in commands(code):
                why = skip_reason(command)
                out.append(("skip", f"{command}: {why}") if why else
                           ("sh", shrunk(shlex.split(command))))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES)
def test_every_command_of_the_page_runs(page, tmp_path):
    (tmp_path / "datasets").symlink_to(ROOT / "datasets")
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
    assert ran >= 1  # something of the page ran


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
