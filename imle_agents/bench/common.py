"""Shared helpers of the benchmark scripts: machine facts, tables, result files."""

from __future__ import annotations

import json
import platform
import subprocess
import sys
import time
from pathlib import Path


def machine() -> dict:
    import numpy
    import torch

    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"date": time.strftime("%Y-%m-%d"), "cpu": cpu, "python": platform.python_version(),
            "numpy": numpy.__version__, "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(), "platform": platform.platform()}


def add_device_argument(parser) -> None:
    """``--device``: where the suite's agents train and run (default: the CPU)."""
    parser.add_argument("--device", default="cpu", help="torch device: cpu, cuda, cuda:1, ...")


def markdown_table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def write_results(out: Path, name: str, table: str, data: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.md").write_text(table + "\n")
    (out / f"{name}.json").write_text(json.dumps(data, indent=2, default=str))
    print(table)
    print(f"\nwritten: {out / (name + '.md')}, {out / (name + '.json')}")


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
