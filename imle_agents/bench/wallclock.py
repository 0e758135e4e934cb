"""Score against training wall clock: IMLE, Diffusion and Flow with the same minutes.

    imle bench wallclock --quick [--task pusht|ur3] [--resume]
    imle bench wallclock --task pusht --minutes 5,10,20,40,80 --seeds 0,1 --resume
    imle bench wallclock --task ur3 --demos MY_DEMOS.hdf5 --minutes 20 --seeds 0

What a user with a laptop and a time budget gets from each method: every (method,
minutes, seed) is its own run, trained with ``learn(max_minutes=M)`` so that its LR
schedule is sized to that budget, then scored on the same test episodes (seeds 100000
on; evaluation time not counted). Methods run one after another, never side by side
(two torch jobs on 2 cores slow each other about 8x). Every run's result is written to
``OUT/wallclock_<task>/<method>_<M>min_seed<S>.json`` as it finishes, so ``--resume``
continues a suite cut into parts; the table and plot are rebuilt from all saved runs.
``--demos FILE`` trains on another demo file of the task's env (runs go to
``OUT/wallclock_<file name>``).

``--methods`` takes ``imle``, ``diffusion``, ``flow`` (each with the CPU preset of
imle_agents/report.py), and variants written ``name=kind:key=value+key=value`` (for
example ``reuse1=imle:candidate_reuse=1``), which train with those config keys over the
CPU preset. Each saved run records the whole config it trained with.

Presets: ``--quick``: 1 seed, 10 and 20 minutes (Push-T: about 95 minutes in all).
Full: 5, 10, 20, 40, 80 minutes, seeds 0 and 1 (many hours: run it in parts).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import imle_gym
from imle_agents import AGENTS
from imle_agents.bench.common import (
    add_device_argument,
    finish_plot,
    machine,
    markdown_table,
    parse_methods,
)
from imle_agents.bench.sample_efficiency import METHODS
from imle_agents.common.presets import cpu_preset
from imle_agents.evaluation import evaluate
from imle_agents.finetune.latent import tracked_metric
from imle_gym import demos as demo_store
from imle_gym.demos.shipped import shipped_demos
from imle_gym.demos.store import read_meta
from imle_gym.files import write_text_atomically

QUICK = {"minutes": [10.0, 20.0], "seeds": [0]}
FULL = {"minutes": [5.0, 10.0, 20.0, 40.0, 80.0], "seeds": [0, 1]}
LABELS = {kind: label for label, kind in METHODS.items()}  # the suites' one naming
TASKS = ("pusht", "ur3")
#: How the tables name an event task's success and its events (counts_events).
SUCCESS = {"ur3": "both-blocks success"}
EVENTS = {"ur3": "goals"}


def make_agent(kind: str, config: dict, demos, seed: int, device: str):
    """The suites' agent: ``kind`` with the CPU preset under ``config``, in the demos' env.
    Returns the agent and the whole config (recorded with each run: the preset may
    change)."""
    env = imle_gym.make(demos.env_id, **demos.env_kwargs)
    cls = AGENTS[kind]
    config = {**cpu_preset(cls), **config}
    return cls("MlpPolicy", env, seed=seed, device=device, **config), config


def train(agent, demos, minutes: float | None = None, steps: int | None = None,
          callback=None) -> float:
    """Train for ``minutes`` of wall clock (LR schedule sized to it) or ``steps``
    gradient steps; returns the seconds it took."""
    start = time.perf_counter()
    agent.learn(demos, n_steps=steps, max_minutes=minutes, callback=callback,
                progress_bar=True, log_interval=500)
    return time.perf_counter() - start


def run_once(name: str, kind: str, config: dict, demos, minutes: float, seed: int,
             episodes: int, device: str, save_to: Path | None = None) -> dict:
    """Train one agent for ``minutes`` of wall clock, then score it (not timed).

    ``save_to``: also save the trained agent there (a zip ``imle eval`` and
    ``imle finetune`` take), so that a long run is not trained twice.
    """
    agent, config = make_agent(kind, config, demos, seed, device)
    print(f"\n{name}: {minutes:g} min, seed {seed}")
    trained = train(agent, demos, minutes=minutes)
    if save_to is not None:
        agent.save(save_to)
    result = evaluate(agent, n_episodes=episodes)
    return {"method": name, "agent": kind, "config": config, "minutes": minutes, "seed": seed,
            "train_seconds": trained, "gradient_steps": agent.num_steps,
            "score": result.score, "success_rate": result.success_rate,
            "mean_return": float(result.returns.mean()), "episodes": episodes,
            "machine": machine()}


def write_json(path: Path, data: dict) -> None:
    """``path`` holding ``data``, renamed into place whole (imle_gym/files.py)."""
    write_text_atomically(path, json.dumps(data, indent=2, default=str))


def counts_events(demo_file: Path) -> bool:
    """Whether the demo file's env pays each event once (``metadata["reward_kind"]``
    "events", as UR3 does per goal): its score (the maximum reward) then only says whether
    one event happened, so the suite reads it by success and by return (events per episode)."""
    env_id = read_meta(demo_file)["env_name"]
    env = imle_gym.make(env_id)
    try:
        return tracked_metric(env.metadata) == "mean_return"
    finally:
        env.close()


def summarise(folder: Path, task: str, methods: list[str],
              demo_file: Path | None = None) -> None:
    """Table and plot of every saved run in ``folder`` (mean over seeds), written beside
    it as ``<folder name>.md`` and ``.png``; ``demo_file``: what the runs trained on (by
    default the task's shipped demos)."""
    events = counts_events(demo_file or shipped_demos(task))
    success_name, event_name = SUCCESS.get(task, "success"), EVENTS.get(task, "events")
    runs = [json.loads(p.read_text()) for p in sorted(folder.glob("*min_seed*.json"))]
    minutes = sorted({r["minutes"] for r in runs})
    names = [m for m in methods if any(r["method"] == m for r in runs)]
    names += sorted({r["method"] for r in runs} - set(names))
    rows, curves = [], {}
    for name in names:
        row, curve = [LABELS.get(name, name)], []
        for m in minutes:
            here = [r for r in runs if r["method"] == name and r["minutes"] == m]
            if not here:
                row.append("-")
                continue
            score = sum(r["score"] for r in here) / len(here)
            success = sum(r["success_rate"] for r in here) / len(here)
            steps = sum(r["gradient_steps"] for r in here) / len(here)
            if events:
                goals = sum(r.get("mean_return", float("nan")) for r in here) / len(here)
                row.append(f"{success:.0%} ({goals:.2f} {event_name}, {steps:,.0f} steps)")
            else:
                row.append(f"{score:.3f} ({success:.0%}, {steps:,.0f} steps)")
            curve.append((m, success if events else score))
        rows.append(row)
        curves[name] = curve
    header = ["method", *[f"{m:g} min" for m in minutes]]
    table = markdown_table(header, rows)
    seeds = sorted({r["seed"] for r in runs})
    what = f"{success_name} ({event_name} per episode" if events else "score (success"
    trained_on = "" if demo_file is None else f" (trained on {demo_file.name})"
    episodes = runs[0]["episodes"] if runs else 0
    table += (f"\n\n{task}{trained_on}: {what}, gradient steps) on {episodes} "
              f"test episodes, mean over seeds {seeds}; "
              f"{runs[0]['machine']['cpu'] if runs else ''}")
    (folder.parent / f"{folder.name}.md").write_text(table + "\n")
    print(table)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name, curve in curves.items():
        if curve:
            ax.plot(*zip(*curve), marker="o", label=LABELS.get(name, name))
    figure = success_name if events else "test score"
    ax.set_title(f"{task}: {figure} after a training time budget")
    finish_plot(fig, ax, folder.parent / f"{folder.name}.png", "training minutes",
                figure, (0, 1), 8, 120)
    print(f"\nwritten: {folder.parent / folder.name}.md, .png; one JSON per run in {folder}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1 seed, 10 and 20 minutes")
    parser.add_argument("--task", choices=TASKS, default="pusht")
    parser.add_argument("--demos", default=None, help="train on this demo file of the "
                        "task's env instead of its shipped demos (for example demos "
                        "recorded with `imle collect --action-noise`); results go to "
                        "OUT/wallclock_<file name>")
    parser.add_argument("--methods", default="imle,diffusion,flow")
    parser.add_argument("--minutes", help="comma-separated training budgets")
    parser.add_argument("--seeds", help="comma-separated training seeds")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--resume", action="store_true",
                        help="keep the runs already saved in the output folder")
    parser.add_argument("--out", default="results/bench")
    parser.add_argument("--save-agents", action="store_true",
                        help="also save each trained agent as a zip beside its JSON")
    add_device_argument(parser)
    args = parser.parse_args()
    cfg = dict(QUICK if args.quick else FULL)
    if args.minutes:
        cfg["minutes"] = [float(v) for v in args.minutes.split(",")]
    if args.seeds:
        cfg["seeds"] = [int(v) for v in args.seeds.split(",")]
    methods = parse_methods(args.methods)
    demo_file = Path(args.demos) if args.demos else None
    shipped = shipped_demos(args.task)
    if demo_file is not None:
        env_id, expected = read_meta(demo_file)["env_name"], read_meta(shipped)["env_name"]
        if env_id != expected:
            raise SystemExit(f"{demo_file} was recorded in {env_id!r}, not in --task "
                             f"{args.task}'s env {expected!r}: pass the matching --task")
    folder = Path(args.out) / f"wallclock_{args.task if demo_file is None else demo_file.stem}"
    folder.mkdir(parents=True, exist_ok=True)
    saved = list(folder.glob("*min_seed*.json"))
    if saved and not args.resume:
        raise SystemExit(f"{folder} holds {len(saved)} saved runs: pass --resume to keep "
                         "them and run the rest, or choose another --out")
    demos = demo_store.load(demo_file or shipped)
    for minutes in cfg["minutes"]:
        for name, (kind, config) in methods.items():
            for seed in cfg["seeds"]:
                path = folder / f"{name}_{minutes:g}min_seed{seed}.json"
                if path.exists():
                    continue
                agent_zip = path.with_suffix(".zip") if args.save_agents else None
                write_json(path, run_once(name, kind, config, demos, minutes, seed,
                                          args.episodes, args.device, agent_zip))
    summarise(folder, args.task, list(methods), demo_file)


if __name__ == "__main__":
    main()
