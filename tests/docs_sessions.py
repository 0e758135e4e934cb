"""The interpreters the docs test (tests/test_docs_commands.py) runs a page in: one for
its Python blocks (:class:`PythonSession`), one for its ``imle`` commands
(:class:`CliSession`)."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
from pathlib import Path

#: The interpreter a page's Python blocks share: it runs each block file named on its
#: stdin in one namespace, its own output going to a log, and answers "ok" or "failed"
#: on the stdout it started with.
SESSION_DRIVER = r"""
import os, sys, traceback
answers = os.fdopen(os.dup(1), "w")
log = open(sys.argv[1], "a")
os.dup2(log.fileno(), 1)
os.dup2(log.fileno(), 2)
namespace = {"__name__": "__main__"}
for line in sys.stdin:
    try:
        path = line.strip()
        exec(compile(open(path).read(), path, "exec"), namespace)
        status = "ok"
    except BaseException:
        traceback.print_exc()
        status = "failed"
    sys.stdout.flush()
    sys.stderr.flush()
    answers.write(status + "\n")
    answers.flush()
"""


class DriverSession:
    """A driver interpreter fed requests on its stdin (``self.process``)."""

    process: subprocess.Popen

    def close(self) -> None:
        self.process.stdin.close()
        try:
            self.process.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.process.kill()


class PythonSession(DriverSession):
    """A page's Python blocks, run one after another in one interpreter, as a reader
    runs them (a later block uses what an earlier one made; each block runs once)."""

    def __init__(self, folder: Path, env: dict) -> None:
        self.folder = folder / ".python_session"
        self.folder.mkdir()
        self.log = self.folder / "output.log"
        self.log.touch()
        self.blocks = 0
        self.process = subprocess.Popen([sys.executable, "-c", SESSION_DRIVER, str(self.log)],
                                        cwd=folder, env=env, stdin=subprocess.PIPE,
                                        stdout=subprocess.PIPE, text=True)

    def run(self, code: str, timeout: float = 600) -> tuple[bool, str]:
        """(whether the block ran without an exception, its output)."""


        self.blocks += 1
        block = self.folder / f"block_{self.blocks}.py"
        block.write_text(code)
        start = self.log.stat().st_size
        self.process.stdin.write(f"{block}\n")
        self.process.stdin.flush()
        ready, _, _ = select.select([self.process.stdout], [], [], timeout)
        status = self.process.stdout.readline().strip() if ready else "timed out"
        with open(self.log) as f:
            f.seek(start)
            return status == "ok", f.read() + ("" if status in ("ok", "failed") else status)


#: The process a page's ``imle`` commands fork from: it imports the package (torch,
#: gymnasium, the envs; robosuite where this venv has it) once, then for each request on
#: its stdin forks a child that runs ``imle_agents.cli.main(argv)`` in the request's folder
#: with its output to the request's log, as ``imle ARGV`` would, and answers the child's
#: pid, then its exit code. Nothing has run a torch op before the fork, so each child
#: starts its own thread pool.
CLI_DRIVER = r"""
import importlib.util, json, os, sys, traceback
import imle_agents.cli, imle_agents.evaluation, imle_gym.demos
if importlib.util.find_spec("robosuite") is not None:
    import robosuite
answers = os.fdopen(os.dup(1), "w")
for line in sys.stdin:
    request = json.loads(line)
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            os.chdir(request["cwd"])
            log = os.open(request["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
            os.dup2(log, 1)
            os.dup2(log, 2)
            sys.argv = ["imle", *request["argv"]]
            try:
                imle_agents.cli.main(request["argv"])
                code = 0
            except SystemExit as exit:
                if isinstance(exit.code, str):
                    print(exit.code, file=sys.stderr)
                code = exit.code if isinstance(exit.code, int) else int(exit.code is not None)
            except BaseException:
                traceback.print_exc()
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    answers.write(f"{pid}\n")
    answers.flush()
    _, status = os.waitpid(pid, 0)
    answers.write(f"{os.waitstatus_to_exitcode(status)}\n")
    answers.flush()
"""


class CliSession(DriverSession):
    """A page's ``imle`` commands, each in a fresh child forked from one interpreter that
    has imported the package already (the import is about 2 s of every command here)."""

    def __init__(self, folder: Path, env: dict) -> None:
        self.folder = folder / ".cli_session"
        self.folder.mkdir()
        self.commands = 0
        self.process = subprocess.Popen([sys.executable, "-c", CLI_DRIVER], cwd=folder,
                                        env=env, stdin=subprocess.PIPE,
                                        stdout=subprocess.PIPE, text=True)

    def run(self, argv: list[str], cwd: Path, timeout: float = 600) -> tuple[int, str]:
        """(exit code of ``imle ARGV`` run in ``cwd``, its output); a command past
        ``timeout`` seconds is killed and answers -9."""
        self.commands += 1
        log = self.folder / f"command_{self.commands}.log"
        request = {"argv": argv, "cwd": str(cwd), "log": str(log)}
        self.process.stdin.write(json.dumps(request) + "\n")
        self.process.stdin.flush()
        pid = int(self.process.stdout.readline())
        ready, _, _ = select.select([self.process.stdout], [], [], timeout)
        if not ready:
            os.kill(pid, signal.SIGKILL)
        code = int(self.process.stdout.readline())
        output = log.read_text(errors="replace") if log.exists() else ""
        return code, output + ("" if ready else f"\n(killed after {timeout:.0f} s)")

