"""The paper's Table II from one resumable command: eight tasks, four policies, all demos
and 20 demos, each of our cells beside the paper's.

    imle bench paper --tasks pusht --regimes 20 --methods imle --minutes 0.2 --evals 2 --episodes 4
    imle bench paper --resume                    # the whole grid, one run at a time
    .venv-robomimic/bin/imle bench paper --tasks lift,can,square --resume
    imle bench paper --steps 20000 --device cuda --seeds 0,1,2 --resume   # on a GPU

A run is one (task, regime, method, training seed): the method trains on the task's
demos (``full``: the shipped file; ``20``: 20 of its demos drawn with a fixed seed, the
same for every method and seed) for the task's budget, and is scored on the 50 test
seeds (100000 on) every budget / ``--evals`` of training (evaluation time is left out of
the budget). IMLE is scored twice at each evaluation from the one trained agent, with
and without temporal consistency, so its two rows of the table are paired. A cell is
the paper's "max success over evaluations / mean of the last 3", averaged over seeds.

Every run is written to ``OUT/paper/<task>_<regime>_<method>_seed<S>.json`` as it
finishes, its trained agent beside it (``.zip``, for ``imle eval`` or ``imle finetune``);
a run in progress saves itself at every evaluation (``OUT/paper/partial/``),
so ``--resume`` continues a grid cut anywhere, a killed run from its last evaluation.
``OUT/paper/grid.json`` records the budgets; ``--resume`` with another budget, number of
evaluations, episodes or demo file for a task already run is refused. Tasks whose
package is missing here (robosuite lives in ``.venv-robomimic``) are named with the
install line and left for that venv. The table (``OUT/paper.md``), the consistency
comparison and a plot of success against training time (``OUT/paper.png``) are
rebuilt from every saved run (:mod:`imle_agents.bench.paper_table`).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import sys
from pathlib import Path

from tqdm.auto import tqdm

from imle_agents import AGENTS
from imle_agents.bench.common import add_device_argument, machine
from imle_agents.bench.paper_table import PAPER, SHIPPED_FOR, summarise
from imle_agents.bench.wallclock import make_agent, train, write_json
from imle_agents.common.callbacks import TimedEvalCallback
from imle_agents.evaluation import evaluate
from imle_agents.train_cli import terminate_as_interrupt
from imle_gym import demos as demo_store
from imle_gym.demos.dataset import DemoDataset
from imle_gym.demos.shipped import DATASETS, NOT_SHIPPED, SHIPPED, shipped_demos
from imle_gym.errors import InputError

TASKS = tuple(PAPER["tasks"])
METHODS = ("imle", "diffusion", "flow")
REGIMES = ("full", "20")
#: Training minutes per task on a 2-core CPU (about 3.7 hours a method and regime):
#: Kitchen, the longest task, gets an hour (15 minutes completed all four tasks in at most
#: 2% of episodes, docs/envs/kitchen.md).
DEFAULT_MINUTES = {"pusht": 20, "ur3": 20, "kitchen": 60, "lift": 10, "can": 20,
                   "square": 30, "toolhang": 30, "transport": 30}
#: The Gymnasium id of every task (the shipped demos' env, or the env a user's file needs).
ENV_IDS = {**{name: env for name, (_, env, _) in SHIPPED.items()}, **NOT_SHIPPED}
ROBOMIMIC_VENV = ("robosuite, which lives in a venv of its own (README.md: python3 -m venv "
                  ".venv-robomimic && ...); run this command there with --resume")
#: What each task imports, and how to install it where it is missing.
REQUIRES = {"pusht": ("pymunk", 'pip install -e ".[pusht]" -c constraints.txt'),
            "ur3": ("mujoco", 'pip install -e ".[mujoco]" -c constraints.txt'),
            "kitchen": ("gymnasium_robotics", 'pip install -e ".[kitchen]" -c constraints.txt'),
            **{t: ("robosuite", ROBOMIMIC_VENV)
               for t in ("lift", "can", "square", "toolhang", "transport")}}
SMALL, SUBSET_SEED = 20, 0  # the 20-demo regime: the same draw for every method and seed
QUICK = {"minutes": 2.0, "evals": 3, "episodes": 20}


def run_name(task: str, regime: str, method: str, seed: int) -> str:
    return f"{task}_{regime}_{method}_seed{seed}"


def policies(method: str) -> list[tuple[str, bool | None]]:
    """The table rows one trained agent of ``method`` fills: (row, consistency)."""
    if method == "imle":
        return [("imle", True), ("imle_no_consistency", False)]
    return [(method, None)]


#: Tasks whose env steps cost more than the policy (robosuite runs its controller at each
#: of 25 substeps a step: about 45 Lift steps a second on one AMD EPYC core; one Square
#: evaluation took 17 minutes in process, docs/benchmarks.md): their evaluations step
#: the envs in worker processes, the same episodes, on the cores the trainer leaves idle.
SLOW_ENVS = ("kitchen", "lift", "can", "square", "toolhang", "transport")


def scorer(method: str, episodes: int, async_envs: bool = False):
    """``agent -> {row: figures}`` on the test seeds, for every row of ``method``.

    Envs stepped in this process are all rolled out at once, so the policy runs on one
    batch of ``episodes`` observations (a DDPM chunk of 100 denoising passes costs half
    as much per episode at 50 as at 10); envs in worker processes stay 10 workers. The
    seeds are the same either way."""
    n_envs = 10 if async_envs else episodes

    def score(agent) -> dict:
        rows = {}
        for row, consistency in policies(method):
            if consistency is not None:
                agent.config.consistency = consistency
            result = evaluate(agent, n_episodes=episodes, n_envs=n_envs,
                              progress_bar=False, async_envs=async_envs)
            rows[row] = {"success": result.success_rate, "score": result.score,
                         "mean_return": float(result.returns.mean()),
                         **result.tasks_reached()}
        if method == "imle":
            agent.config.consistency = False  # the agent's own default again
        return {"rows": rows}

    return score


def regime_demos(demos: DemoDataset, regime: str) -> DemoDataset:
    """All the demos, or the fixed draw of 20, every one of them trained on (the file's
    train/valid masks are dropped: the paper trains on the whole set it names)."""
    picked = demos if regime == "full" else demos.subset(min(SMALL, len(demos)), SUBSET_SEED)
    return DemoDataset(picked.episodes, picked.env_meta, {}, picked.path)


class Grid:
    """The settings a folder of runs was made with (``grid.json``), checked on resume."""

    def __init__(self, folder: Path, settings: dict) -> None:
        self.path = folder / "grid.json"
        self.settings = settings  # episodes, evals, subset
        self.tasks: dict[str, dict] = {}

    def open(self, resume: bool) -> None:
        saved = list(self.path.parent.glob("*_seed*.json"))
        partial = list((self.path.parent / "partial").glob("*.json"))
        if (saved or partial) and not resume:
            raise SystemExit(f"{self.path.parent} holds {len(saved)} finished runs: pass "
                             "--resume to keep them and run the rest, or choose another --out")
        if not self.path.exists():
            return
        recorded = json.loads(self.path.read_text())
        for key, value in self.settings.items():
            if recorded["settings"].get(key) != value:
                raise SystemExit(f"--resume: {self.path.parent} was run with {key} = "
                                 f"{recorded['settings'].get(key)}, not {value}: pass the "
                                 "same settings, or choose another --out for a new grid")
        self.tasks = recorded["tasks"]

    def refuse_mismatch(self, task: str, entry: dict) -> dict:
        """Refuse a task whose budget, demos or CPU differ from its earlier runs here;
        returns the entry to record (without a CPU where the old runs kept none)."""
        old = self.tasks.get(task)
        if old is not None and "cpu" not in old:  # recorded before grids kept their CPU
            entry = {k: v for k, v in entry.items() if k != "cpu"}
        if old is not None and old != entry:
            diff = ", ".join(f"{k} {old.get(k)} (asked: {entry.get(k)})" for k in entry
                             if old.get(k) != entry.get(k))
            raise SystemExit(f"--resume: {task} was run in {self.path.parent} with {diff}; "
                             "pass the same budget and demos, or choose another --out"
                             + (" (wall-clock budgets compare on one CPU only; --steps "
                                "budgets do not depend on it)" if "cpu" in diff else ""))
        return entry

    def record(self, task: str, entry: dict) -> None:
        """Keep a task's budget, demos and CPU in ``grid.json`` (checked on resume)."""
        self.tasks[task] = entry
        write_json(self.path, {"settings": self.settings, "tasks": self.tasks})

    def check_task(self, task: str, entry: dict) -> None:
        """Refuse a mismatched task (:meth:`refuse_mismatch`), else record it."""
        self.record(task, self.refuse_mismatch(task, entry))


def parse_choice(text: str, valid: tuple[str, ...], flag: str) -> list[str]:
    chosen = [v.strip() for v in text.split(",") if v.strip()]
    wrong = [v for v in chosen if v not in valid]
    if wrong or not chosen:
        raise SystemExit(f"{flag}: {', '.join(wrong) or 'nothing chosen'} is not one of "
                         f"{', '.join(valid)}")
    return chosen


def parse_per_task(text: str | None, flag: str, cast) -> dict[str, float]:
    """``"20"`` (every task) or ``"pusht=20,kitchen=60"`` -> {task: value}."""
    if not text:
        return {}
    values: dict[str, float] = {}
    for item in text.split(","):
        task, sep, value = item.rpartition("=")
        tasks = [task] if sep else list(TASKS)
        if sep and task not in TASKS:
            raise SystemExit(f"{flag}: {task!r} is not one of {', '.join(TASKS)}")
        try:
            number = cast(value)
        except ValueError:
            raise SystemExit(f"{flag}: {value!r} is not a number") from None
        if not number > 0:
            raise SystemExit(f"{flag}: the budget must be positive, got {value}")
        values.update({t: number for t in tasks})
    return values


def missing_package(task: str) -> str | None:
    module, how = REQUIRES[task]
    if importlib.util.find_spec(module) is None:
        return f"{task} needs {module}: {how}"
    return None


def task_demos(task: str, user_files: dict[str, str]) -> Path:
    """The task's demo file: the user's (``--demos task=FILE``, of the task's env) or
    the shipped one."""
    if task not in user_files:
        return shipped_demos(SHIPPED_FOR.get(task, task))
    path = Path(user_files[task])
    if not path.exists():
        raise SystemExit(f"--demos: {path} does not exist")
    env_id = demo_store.load(path).env_id
    if env_id != ENV_IDS[task]:
        raise SystemExit(f"--demos: {path} holds demos of {env_id!r}, not of {task}'s env "
                         f"{ENV_IDS[task]!r}: pass a file of that task")
    return path


def shown_path(path) -> str:
    """A shipped file as ``datasets/...`` (the same on every checkout), another as given."""
    resolved = Path(path).resolve()
    if resolved.is_relative_to(DATASETS):
        return str(Path("datasets") / resolved.relative_to(DATASETS))
    return str(path)


def run(task: str, regime: str, method: str, seed: int, demos: DemoDataset, budget: dict,
        settings: dict, folder: Path, device: str) -> dict:
    """Train and evaluate one run, saving it at every evaluation so that it resumes."""
    name = run_name(task, regime, method, seed)
    partial = folder / "partial" / name
    partial.parent.mkdir(exist_ok=True)
    minutes, steps = budget.get("minutes"), budget.get("steps")
    kind, done, history = method, 0.0, []
    record = {"task": task, "regime": regime, "method": method, "agent": kind, "seed": seed,
              "n_demos": len(demos), "demos": shown_path(demos.path), "budget": budget, **settings}
    if partial.with_suffix(".json").exists():  # a cut run: go on from its last evaluation
        saved = json.loads(partial.with_suffix(".json").read_text())
        agent = AGENTS[kind].load(partial.with_suffix(".zip"), device=device)
        config, done, history = saved["config"], saved["train_minutes"], saved["evaluations"]
        print(f"\n{name}: resuming after {done:.1f} min ({agent.num_steps} steps)")
    else:
        agent, config = make_agent(kind, {"valid_fraction": 0.0}, demos, seed, device)
        print(f"\n{name}: {len(demos)} demos, {budget}")
    record["config"] = config
    every = {"every_minutes": minutes / settings["evals"]} if minutes else {
        "every_steps": max(1, steps // settings["evals"])}

    def save_part(callback: TimedEvalCallback) -> None:
        last = callback.history[-1]
        tqdm.write(f"  {last['train_minutes']:.1f} min, step {last['step']}: " + ", ".join(
            f"{row} {figures['success']:.0%}" for row, figures in last["rows"].items()))
        agent.save(partial.with_suffix(".zip"))
        write_json(partial.with_suffix(".json"), {**record, "train_minutes":
                   last["train_minutes"], "evaluations": callback.history})

    callback = TimedEvalCallback(scorer(method, settings["episodes"], task in SLOW_ENVS), **every,
                                 done_minutes=done, history=history, after_each=save_part)
    left_minutes = None if minutes is None else minutes - done
    left_steps = None if steps is None else steps - agent.num_steps
    if (left_minutes or 0) > 1e-3 or (left_steps or 0) > 0:
        train(agent, demos, minutes=left_minutes, steps=left_steps, callback=callback)
    trained = callback.history[-1]["train_minutes"] if callback.history else done
    record.update({"train_seconds": 60.0 * trained, "gradient_steps": agent.num_steps,
                   "evaluations": callback.history, "machine": machine()})
    return record


def run_grid(tasks, regimes, methods, seeds, steps, minutes, user_files, grid: Grid,
             settings: dict, folder: Path, device: str, skipped: list[str]) -> None:
    """Every run of the chosen part of the grid not saved yet, one after another; a task
    that cannot run here is added to ``skipped`` with why."""
    # Every task is checked before any trains, so a refusal comes at once, not hours in.
    ready = []
    # Minutes on one CPU are not minutes on another: a wall-clock grid keeps its CPU.
    cpu = {} if steps else {"cpu": machine()["cpu_id"]}
    for task in tasks:
        why = missing_package(task)
        try:
            path = None if why else task_demos(task, user_files)
        except InputError as err:
            why = f"{task}: {err}"
        if why:
            print(f"skipping {why}")
            skipped.append(why)
            continue
        todo = [(regime, method, seed) for regime in regimes for method in methods
                for seed in seeds
                if not (folder / f"{run_name(task, regime, method, seed)}.json").exists()]
        budget = {"steps": steps[task]} if steps else {"minutes": minutes[task]}
        entry = grid.refuse_mismatch(task, {**budget, "demos": path.name, **cpu})
        ready.append((task, path, budget, entry, todo))
    for task, path, budget, entry, todo in ready:
        grid.record(task, entry)
        if not todo:
            continue
        demos = demo_store.load(path)
        subsets = {regime: regime_demos(demos, regime) for regime, _, _ in todo}
        for regime, method, seed in todo:
            out = folder / f"{run_name(task, regime, method, seed)}.json"
            write_json(out, run(task, regime, method, seed, subsets[regime], budget,
                                settings, folder, device))
            # The trained agent stays beside its run (imle eval, imle finetune).
            part = folder / "partial" / out.stem
            part.with_suffix(".zip").replace(out.with_suffix(".zip"))
            part.with_suffix(".json").unlink()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default=",".join(TASKS), help=", ".join(TASKS))
    parser.add_argument("--methods", default=",".join(METHODS), help=", ".join(METHODS))
    parser.add_argument("--regimes", default=",".join(REGIMES),
                        help="full (the whole demo file), 20 (20 demos, a fixed draw)")
    parser.add_argument("--seeds", default="0", help="training seeds (the paper: 0,1,2)")
    parser.add_argument("--minutes", help="training minutes: one number for every task, or "
                        "task=M pairs (defaults: " + ", ".join(
                            f"{t} {m}" for t, m in DEFAULT_MINUTES.items()) + ")")
    parser.add_argument("--steps", help="gradient steps instead of minutes (for a GPU): one "
                        "number or task=N pairs")
    parser.add_argument("--evals", type=int, default=5, help="evaluations per run")
    parser.add_argument("--episodes", type=int, default=50, help="test episodes per evaluation")
    parser.add_argument("--demos", default="", help="task=FILE pairs: train on these files "
                        "(for example robomimic's own ToolHang and Transport datasets)")
    parser.add_argument("--quick", action="store_true", help="a smoke run of the grid: "
                        "2 minutes a run, 3 evaluations of 20 episodes")
    parser.add_argument("--resume", action="store_true",
                        help="keep the runs saved in the output folder and run the rest")
    parser.add_argument("--out", default="results/bench")
    add_device_argument(parser)
    args = parser.parse_args()
    tasks = parse_choice(args.tasks, TASKS, "--tasks")
    methods = parse_choice(args.methods, METHODS, "--methods")
    regimes = parse_choice(args.regimes, REGIMES, "--regimes")
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        raise SystemExit(f"--seeds: write training seeds as 0,1,2, got {args.seeds!r}") from None
    if args.minutes and args.steps:
        raise SystemExit("give --minutes or --steps, not both")
    if args.quick:
        args.evals, args.episodes = QUICK["evals"], QUICK["episodes"]
    if args.evals < 1 or args.episodes < 1:
        raise SystemExit("--evals and --episodes must be at least 1")
    steps = parse_per_task(args.steps, "--steps", int)
    minutes = {**DEFAULT_MINUTES, **({t: QUICK["minutes"] for t in TASKS} if args.quick
                                     else {}), **parse_per_task(args.minutes, "--minutes",
                                                                float)}
    pairs = [item.split("=", 1) for item in filter(None, args.demos.split(","))]
    if any(len(p) != 2 for p in pairs):
        raise SystemExit(f"--demos: write task=FILE pairs, got {args.demos!r}")
    user_files = dict(pairs)
    if unknown := sorted(set(user_files) - set(TASKS)):
        raise SystemExit(f"--demos: {', '.join(unknown)} is not one of {', '.join(TASKS)}")
    folder = Path(args.out) / "paper"
    settings = {"evals": args.evals, "episodes": args.episodes, "small": SMALL,
                "subset_seed": SUBSET_SEED}
    grid = Grid(folder, settings)
    folder.mkdir(parents=True, exist_ok=True)
    grid.open(args.resume)
    skipped = []
    try:
        with terminate_as_interrupt():  # kill keeps what Ctrl-C keeps
            run_grid(tasks, regimes, methods, seeds, steps, minutes, user_files, grid,
                     settings, folder, args.device, skipped)
    except KeyboardInterrupt:
        with contextlib.suppress(KeyboardInterrupt):  # a second Ctrl-C skips the table
            summarise(folder, skipped, quiet=True)  # it holds every finished run
        print(f"\ninterrupted: finished runs are kept in {folder} (and in its table "
              f"{folder.parent / (folder.name + '.md')}); the run in progress goes on "
              "from its last evaluation when you run the same command with --resume",
              file=sys.stderr)
        raise SystemExit(130) from None
    summarise(folder, skipped)


if __name__ == "__main__":
    main()
