"""Shared helpers of the benchmark scripts: machine facts, tables, result files."""

from __future__ import annotations

import json
import platform
import re
import subprocess
import sys
import time
from pathlib import Path


def machine() -> dict:
    """Where a figure was measured. ``cpu_id`` tells apart CPUs that share a model name
    ("AMD EPYC" names a 2017 Zen 1 and a 2019 Zen 2 alike, about 2x apart in training
    speed here): family, model and the widest vector units."""
    import numpy
    import torch

    cpu, info = platform.processor() or "unknown", {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            info.setdefault(key.strip(), value.strip())
            if not line.strip():
                break  # the first processor says it for all
    except OSError:
        pass
    cpu = info.get("model name", cpu)
    flags = set(info.get("flags", "").split())
    units = [f for f in ("amx_bf16", "avx512_bf16", "avx512f", "avx2") if f in flags][:1]
    cpu_id = cpu
    if "cpu family" in info:
        cpu_id += (f" (family {info['cpu family']} model {info.get('model', '?')}"
                   + "".join(f", {u}" for u in units) + ")")
    return {"date": time.strftime("%Y-%m-%d"), "cpu": cpu, "cpu_id": cpu_id,
            "python": platform.python_version(), "numpy": numpy.__version__,
            "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "platform": platform.platform()}


def add_device_argument(parser) -> None:
    """``--device``: where the suite's agents train and run (default: the CPU)."""
    parser.add_argument("--device", default="cpu", help="torch device: cpu, cuda, cuda:1, ...")


def load_state_agent(checkpoint: str, env_id: str, what: str):
    """The agent of ``checkpoint`` on CPU, refused by name unless it was trained on
    ``env_id``'s state observations (``what``: the suite's agents, e.g. "UR3 state
    agents")."""
    from imle_agents.common.checkpoint import read_meta
    from imle_agents.common.registry import checkpoint_agent_class
    from imle_gym.errors import InvalidInput

    agent = checkpoint_agent_class(read_meta(checkpoint)).load(checkpoint, device="cpu")
    if agent.env_id != env_id or agent.env_kwargs.get("obs_type", "state") != "state":
        raise InvalidInput(f"{checkpoint} was trained on {agent.env_id} "
                           f"{agent.env_kwargs}; this suite reads {what}")
    return agent


def play_episodes(play, n: int, desc: str) -> tuple[list, bool]:
    """``play(i)`` for i in 0..n-1 under a progress bar; on Ctrl-C, the episodes that
    finished and True (interrupted), so that a suite can still write them."""
    from tqdm import tqdm

    done = []
    try:
        for i in tqdm(range(n), desc=desc, unit="ep"):
            done.append(play(i))
    except KeyboardInterrupt:
        return done, True
    return done, False


#: What an interrupted suite says once it has written the episodes that finished.
INTERRUPTED = ("interrupted: the table holds the episodes that finished; run the command "
               "again for all of them")
NOTHING_WRITTEN = "interrupted before an episode finished: nothing written; run the command again"


def play_each(actors: list[tuple[str, object]], play, n: int, suite: str):
    """``play(actor, i)`` for episodes 0..n-1 of each ``(name, actor)`` in turn, each under
    its progress bar: ``([(name, actor, outcomes)], interrupted)``. Ctrl-C stops it with
    the episodes that finished; none finished exits (status 130, as for Ctrl-C) saying
    nothing was written."""
    played, interrupted = [], False
    for name, actor in actors:
        outcomes, interrupted = play_episodes(lambda i, a=actor: play(a, i), n,
                                              f"{suite}: {name}")
        if outcomes:
            played.append((name, actor, outcomes))
        if interrupted:
            break
    if not played:
        print(NOTHING_WRITTEN, file=sys.stderr)
        raise SystemExit(130)
    return played, interrupted


def write_episodes_measured(out: Path, name: str, table: str, results: list, episodes: int,
                            interrupted: bool, seed0: int, detail: str = "") -> None:
    """:func:`write_measured` for a suite of ``episodes`` test episodes per result (each
    result's ``"episodes"``: how many finished) from ``seed0``; an interrupted run's
    footer says how many of them finished, and the suite says how to go on and exits
    with status 130 (a shell's Ctrl-C), so a script running it sees it did not finish."""
    done = "/".join(str(r["episodes"]) for r in results)
    what = f"interrupted: {done} of {episodes}" if interrupted else str(episodes)
    write_measured(out, name, table, f"{what} test episodes from seed {seed0}{detail}", results)
    if interrupted:
        print(INTERRUPTED, file=sys.stderr)
        raise SystemExit(130)


def markdown_table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def write_results(out: Path, name: str, table: str, data: dict) -> None:
    """``out/name.md`` (the table) and ``out/name.json`` (the data), each written to a
    temporary name and renamed, so an interrupted suite never leaves half a file."""
    from imle_gym.files import write_text_atomically

    out.mkdir(parents=True, exist_ok=True)
    write_text_atomically(out / f"{name}.md", table + "\n")
    write_text_atomically(out / f"{name}.json", json.dumps(data, indent=2, default=str))
    print(table)
    print(f"\nwritten: {out / (name + '.md')}, {out / (name + '.json')}")


def write_measured(out: Path, name: str, table: str, what: str, results: list) -> None:
    """:func:`write_results` for a suite's per-checkpoint ``results``: the table ends with
    ``what`` was measured and where (CPU, date), and the JSON holds the machine too."""
    where = machine()
    table += f"\n\n{what}; {where['cpu']}, {where['date']}."
    write_results(out, name, table, {"machine": where, "results": results})


def parse_methods(text: str) -> dict[str, tuple[str, dict]]:
    """``"imle,diffusion,reuse4=imle:candidate_reuse=4+n_samples=10"`` ->
    {name: (agent kind, config)}: methods split at commas, a variant's keys at ``+``, each
    value read as JSON where it parses (``4``, ``0.1``, ``true``, ``[256,256]``), else
    as a string.
    The suites that compare methods (``wallclock``, ``modes``) take their ``--methods``
    this way."""
    from imle_agents import AGENTS

    methods: dict[str, tuple[str, dict]] = {}
    for item in filter(None, re.split(r",(?![^\[]*\])", text)):  # not inside [..]
        name, sep, spec = item.partition("=")
        if not sep:
            name, spec = item, item
        kind, _, settings = spec.partition(":")
        if kind not in AGENTS:
            raise SystemExit(f"--methods: {kind!r} is no agent; agents: {sorted(AGENTS)}")
        config = {}
        for pair in filter(None, settings.split("+")):
            key, sep, value = pair.partition("=")
            if not sep:
                raise SystemExit(f"--methods: write a variant's config as key=value, got {pair!r}")
            try:
                config[key] = json.loads(value)
            except json.JSONDecodeError:
                config[key] = value
        methods[name] = (kind, config)
    return methods


def run_python(code: str, env: dict | None = None) -> str:
    """Run code in a fresh interpreter (isolates installs and memory high-water marks)."""
    return subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                          text=True, env=env).stdout


def finish_plot(fig, ax, path: Path, xlabel: str, ylabel: str, ylim: tuple[float, float],
                legend_size: int, dpi: int) -> None:
    """Label, grid and legend the summary axis, then save and close the figure."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(*ylim)
    ax.legend(fontsize=legend_size)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    import matplotlib.pyplot as plt

    plt.close(fig)
