"""Table II of the paper from the runs of ``imle bench paper``, each cell beside the
paper's figure; the consistency comparison; the runs behind the cells; success against
training time.

The paper's figures are in ``paper_table2.json`` beside this module (its source and
metric are named in the file). A cell is "max / last-3": per run, the best value over
its evaluations and the mean of its last three, each averaged over training seeds. The
value is the success rate, except on Push-T (:data:`METRIC`): there it is the episode
score (the best coverage / 0.95, clipped at 1), Diffusion Policy's Push-T metric, which
the paper's evaluation code reports as its "success" (``test/mean_score``: the mean of
each episode's best reward, which on the 0/1-reward tasks is the success rate); the
runs keep Push-T's success (coverage above 95%) too.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from imle_agents.bench.common import markdown_table
from imle_gym.demos.shipped import SHIPPED
from imle_gym.files import write_text_atomically, written_atomically

PAPER = json.loads((Path(__file__).with_name("paper_table2.json")).read_text())
TASK_LABELS = {"pusht": "Push-T", "ur3": "UR3 Block Push", "kitchen": "Kitchen",
               "lift": "Lift", "can": "Can", "square": "Square", "toolhang": "Tool Hang",
               "transport": "Transport"}
ROW_LABELS = {"imle": "IMLE Policy", "imle_no_consistency": "IMLE Policy (w/out consistency)",
              "diffusion": "Diffusion Policy (DDPM 100)", "flow": "Flow Matching (1 step)"}
REGIME_LABELS = {"full": "100% dataset", "20": "20 demos"}
#: The shipped file each task trains on, where it is not the task's own name: demos
#: recorded with action noise (DART). UR3: 68-72% against 18-34% for the clean ones at 20
#: minutes (docs/datasets.md); Kitchen: p2/p3 higher, p4 level at equal gradient steps
#: (docs/envs/kitchen.md).
SHIPPED_FOR = {"ur3": "ur3_dart", "kitchen": "kitchen_dart"}
#: How the shipped files (:data:`SHIPPED`'s names) differ from the paper's data: the notes.
OUR_DATA = {"pusht": "200 scripted-expert demos", "ur3": "200 scripted-expert demos",
            "ur3_dart": "200 scripted-expert demos recorded with 1 cm action noise (DART)",
            "kitchen": "200 scripted-expert demos (four tasks each)",
            "kitchen_dart": "200 scripted-expert demos (four tasks each) recorded with 0.1 "
                            "action noise (DART)",
            "lift": "200 scripted-expert demos", "can": "200 scripted-expert demos",
            "square": "100 scripted-expert demos", "toolhang": "100 scripted-expert demos",
            "transport": "70 scripted-expert demos"}
#: A run's ``demos`` (as ``shown_path`` writes it) -> the shipped file's name.
SHIPPED_PATHS = {f"datasets/{relative}": name for name, (relative, _, _) in SHIPPED.items()}


def our_data(task: str, runs: list[dict]) -> str:
    """What the task's runs trained on (the task's shipped file where none ran): a shipped
    file's note, or a user's file by its path."""
    used: dict[str, int] = {}  # file -> its size (the largest regime trained on it)
    for r in runs:
        if r["task"] == task:
            used[r["demos"]] = max(used.get(r["demos"], 0), r["n_demos"])
    if not used:
        return OUR_DATA[SHIPPED_FOR.get(task, task)]
    return ", ".join(OUR_DATA[SHIPPED_PATHS[path]] if path in SHIPPED_PATHS
                     else f"{n} demos of {path}" for path, n in sorted(used.items()))


#: The value a task's cells report, where it is not the success rate.
METRIC = {"pusht": "score"}


def metric(task: str) -> str:
    return METRIC.get(task, "success")


def max_last3(history: list[dict], row: str, task: str = "") -> tuple[float, float]:
    """One run's best value (:func:`metric`) over its evaluations, and the mean of the
    last three."""
    rates = [entry["rows"][row][metric(task)] for entry in history]
    return max(rates), float(np.mean(rates[-3:]))


def load_runs(folder: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(folder.glob("*_seed*.json"))]


def cells(runs: list[dict]) -> dict[tuple[str, str, str], dict]:
    """(regime, row, task) -> mean max, mean last-3 and the seeds, over its runs."""
    grouped: dict[tuple[str, str, str], list[tuple[float, float, int]]] = {}
    for r in runs:
        for row in r["evaluations"][0]["rows"] if r["evaluations"] else []:
            grouped.setdefault((r["regime"], row, r["task"]), []).append(
                (*max_last3(r["evaluations"], row, r["task"]), r["seed"]))
    return {key: {"max": float(np.mean([m for m, _, _ in v])),
                  "last3": float(np.mean([last for _, last, _ in v])),
                  "seeds": sorted(s for _, _, s in v)} for key, v in grouped.items()}


def cpu_of(run: dict) -> str:
    """The CPU a run trained on: family and model where recorded, else the name alone."""
    return run["machine"].get("cpu_id", run["machine"]["cpu"])


def paper_cell(regime: str, row: str, task: str) -> str:
    figure = PAPER[regime][row].get(task)
    return "-" if figure is None else f"{figure[0]:.2f}/{figure[1]:.2f}"


def table(runs: list[dict], skipped: list[str]) -> str:
    """Table II's layout: one column a task, a block a regime, a row a policy."""
    measured = cells(runs)
    tasks = PAPER["tasks"]
    header = ["policy: ours (paper)", *[TASK_LABELS[t] for t in tasks]]
    rows = []
    for regime in ("full", "20"):
        rows.append([f"**{REGIME_LABELS[regime]}**", *[""] * len(tasks)])
        for row in ROW_LABELS:
            line = [ROW_LABELS[row]]
            for task in tasks:
                cell = measured.get((regime, row, task))
                paper_has = PAPER[regime][row].get(task) is not None
                ours = ("not run" if paper_has else "-") if cell is None else (
                    f"{cell['max']:.2f}/{cell['last3']:.2f}")  # "-": a cell of neither
                line.append(f"{ours} ({paper_cell(regime, row, task)})")
            rows.append(line)
    text = markdown_table(header, rows)
    budgets = {}
    for r in runs:
        budgets.setdefault(r["task"], r["budget"])
    seeds = sorted({r["seed"] for r in runs})
    machines = sorted({cpu_of(r) for r in runs})
    first = runs[0] if runs else {"evals": "-", "episodes": "-"}
    text += (
        "\n\nOurs: success rate (Push-T: the episode score, Diffusion Policy's Push-T metric, "
        "which the paper's evaluation reports as its success), max over evaluations / mean "
        "of the last 3, averaged over "
        f"training seeds {seeds}; each run evaluated {first['evals']} times on "
        f"{first['episodes']} test episodes (seeds 100000+), evaluation time left out of "
        "the budget. Budgets: " + (", ".join(
            f"{t} {_budget(b)}" for t, b in budgets.items()) or "none run") + ". Machine: "
        + (", ".join(machines) or "-") + f". In brackets: {PAPER['source']} ({PAPER['metric']}).")
    text += "\n\nData: " + "; ".join(
        f"{TASK_LABELS[t]}: ours {our_data(t, runs)}, the paper's {PAPER['data'][t]}"
        for t in tasks)
    text += ". The 20-demo block trains every method on the same 20 demos (a fixed draw)."
    if skipped:
        text += "\n\nNot run here: " + "; ".join(skipped) + "."
    return text


def _budget(budget: dict) -> str:
    if "minutes" in budget:
        return f"{budget['minutes']:g} min"
    return f"{budget['steps']:,} steps"


def consistency_table(runs: list[dict]) -> str:
    """IMLE with and without temporal consistency, paired (one agent, both inferences)."""
    measured = cells(runs)
    rows = []
    for (regime, row, task), cell in sorted(measured.items()):
        other = measured.get((regime, "imle_no_consistency", task))
        if row != "imle" or other is None:
            continue
        rows.append([TASK_LABELS[task], REGIME_LABELS[regime],
                     f"{cell['max']:.2f}/{cell['last3']:.2f}",
                     f"{other['max']:.2f}/{other['last3']:.2f}",
                     f"{cell['last3'] - other['last3']:+.2f}",
                     f"{_paper_gain(regime, task)}", len(cell["seeds"])])
    if not rows:
        return ""
    return markdown_table(["task", "demos", "with consistency", "without", "gain (last-3)",
                           "paper's gain (last-3)", "seeds"], rows)


def _paper_gain(regime: str, task: str) -> str:
    on, off = PAPER[regime]["imle"].get(task), PAPER[regime]["imle_no_consistency"].get(task)
    return "-" if on is None or off is None else f"{on[1] - off[1]:+.2f}"


def runs_table(runs: list[dict]) -> str:
    """Every run behind the cells, a line per policy: its budget, the gradient steps it
    made in it, the value at each evaluation, and the CPU and day it ran on (minutes on
    one CPU are not minutes on another, so this is how cells of one column compare)."""
    task_order = {t: i for i, t in enumerate(PAPER["tasks"])}
    row_order = {row: i for i, row in enumerate(ROW_LABELS)}
    rows = []
    for r in sorted(runs, key=lambda r: (task_order.get(r["task"], len(task_order)),
                                         r["regime"] != "full",
                                         row_order.get(r["method"], len(row_order)),
                                         r["seed"])):
        if not r["evaluations"]:
            continue
        steps = r.get("gradient_steps")
        for row in r["evaluations"][0]["rows"]:
            curve = ", ".join(f"{e['rows'][row][metric(r['task'])]:.2f}"
                              for e in r["evaluations"])
            rows.append([TASK_LABELS.get(r["task"], r["task"]), REGIME_LABELS[r["regime"]],
                         ROW_LABELS.get(row, row), r["seed"], _budget(r["budget"]),
                         "-" if steps is None else f"{steps:,}", curve,
                         cpu_of(r), r["machine"].get("date", "-")])
    if not rows:
        return ""
    return markdown_table(["task", "demos", "policy", "seed", "budget", "gradient steps",
                           "at each evaluation", "CPU", "date"], rows)


def plot(path: Path, runs: list[dict]) -> None:
    """Success against training minutes per task: a line per policy and regime, mean
    over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [t for t in PAPER["tasks"] if any(r["task"] == t for r in runs)]
    if not tasks:
        return
    cols = min(4, len(tasks))
    n_rows = -(-len(tasks) // cols)
    fig, axes = plt.subplots(n_rows, cols, figsize=(3.6 * cols, 3.0 * n_rows), squeeze=False)
    for ax, task in zip(axes.flat, tasks):
        for regime, style in (("full", "-"), ("20", "--")):
            for i, row in enumerate(ROW_LABELS):
                here = [r for r in runs if r["task"] == task and r["regime"] == regime
                        and r["evaluations"] and row in r["evaluations"][0]["rows"]]
                if not here:
                    continue
                curves = [[(e["train_minutes"], e["rows"][row][metric(task)])
                           for e in r["evaluations"]] for r in here]
                n = min(len(c) for c in curves)
                xs = np.mean([[p[0] for p in c[:n]] for c in curves], axis=0)
                ys = np.mean([[p[1] for p in c[:n]] for c in curves], axis=0)
                ax.plot(xs, ys, style, marker="o", ms=3, color=f"C{i}",
                        label=f"{ROW_LABELS[row]}, {REGIME_LABELS[regime]}")
        ax.set_title(TASK_LABELS[task])
        ax.set(xlabel="training minutes", ylabel=metric(task), ylim=(0, 1))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(tasks):]:
        ax.axis("off")
    fig.tight_layout()
    with written_atomically(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)


def report(runs: list[dict], skipped: list[str] | None = None) -> str:
    """The markdown of a folder of runs: Table II, the consistency comparison and the runs
    (what ``<folder>.md`` holds; a committed one must equal this of its committed runs)."""
    text = table(runs, skipped or [])
    pairs = consistency_table(runs)
    if pairs:
        text += "\n\nTemporal consistency, paired on each trained IMLE agent:\n\n" + pairs
    listed = runs_table(runs)
    if listed:
        text += ("\n\nThe runs (a row per policy; IMLE's two rows are one agent evaluated "
                 "both ways):\n\n" + listed)
    return text


def summarise(folder: Path, skipped: list[str] | None = None, quiet: bool = False) -> str:
    """Write ``<folder>.md`` (:func:`report`) and ``<folder>.png`` beside the folder of
    runs and print the table (unless ``quiet``); returns the markdown."""
    runs = load_runs(folder)
    text = report(runs, skipped)
    out = folder.parent / f"{folder.name}.md"
    write_text_atomically(out, text + "\n")
    plot(folder.parent / f"{folder.name}.png", runs)
    if not quiet:
        print(text)
        print(f"\nwritten: {out}, {out.with_suffix('.png')}")
    return text
