"""The imle command: train, evaluate, fine-tune, export and benchmark policies, collect,
inspect, replay, import, export and render demos, and serve or record from robots.

Each subcommand is a thin shell over a library function, so everything it does is also
available from Python.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from imle_gym.demos.shipped import shipped_demos
from imle_gym.errors import refuse_to_overwrite

DEFAULT_DEMOS = shipped_demos("pusht", must_exist=False)  # main_job generates it if absent


def _parse_kwargs(pairs: list[str], flag: str = "--env-kwarg") -> dict:
    """``key=value`` pairs (values parsed as JSON where they parse) for env kwargs."""
    out = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise SystemExit(f"error: {flag} expects key=value, got {pair!r}")
        key, value = pair.split("=", 1)
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def cmd_collect(args: argparse.Namespace) -> None:
    from imle_gym import demos
    from imle_gym.demos.dataset import random_valid_indices
    from imle_gym.experts.collect import collect

    if args.n < 1:
        raise SystemExit(f"-n must be at least 1 episode, got {args.n}")
    env_kwargs = {"obs_type": args.obs_type, **_parse_kwargs(args.env_kwarg)}
    out = Path(args.out)
    refuse_to_overwrite(out, args.overwrite)
    episodes = list(collect(args.env, args.n, seed=args.seed, env_kwargs=env_kwargs,
                            only_success=not args.keep_failures, workers=args.workers,
                            action_noise=args.action_noise))
    valid = random_valid_indices(len(episodes), args.valid_fraction, seed=args.seed)
    names = [f"demo_{i}" for i in range(len(episodes))]
    masks = {"train": [n for i, n in enumerate(names) if i not in valid],
             "valid": [names[i] for i in valid]}
    path = demos.save(out, episodes, env_id=args.env, env_kwargs=env_kwargs,
                      masks=masks if valid else None, overwrite=args.overwrite)
    _print_summary(demos.load(path))


def _print_summary(ds) -> None:
    summary = ds.summary()
    strategies = [e.attrs.get("strategy") for e in ds.episodes]
    if any(strategies):
        summary["strategies"] = {s: strategies.count(s) for s in sorted(set(map(str, strategies)))}
    width = max(len(k) for k in summary)
    for key, value in summary.items():
        print(f"{key:<{width}}  {value}")


def cmd_info(args: argparse.Namespace) -> None:
    from imle_gym import demos

    _print_summary(demos.load(args.file))


def cmd_replay(args: argparse.Namespace) -> None:
    from imle_gym import demos
    from imle_gym.demos.replay import replay

    ds = demos.load(args.file)
    if not 0 <= args.demo < len(ds):
        raise SystemExit(f"--demo {args.demo}: {args.file} holds demos 0..{len(ds) - 1}")
    if args.render and not args.video:
        args.video = f"replay_demo{args.demo}.mp4"
    report = replay(ds, args.demo, render=bool(args.video))
    print(f"{report.demo}: {report.steps} steps, max state error {report.max_state_error:.3g}, "
          f"recorded success {report.recorded_success}, replayed success "
          f"{report.replayed_success}")
    if args.video:
        import imageio

        imageio.mimsave(args.video, report.frames, fps=ds.make_env().metadata["render_fps"])
        print(f"video: {args.video}")


def cmd_demo(args: argparse.Namespace) -> None:
    from imle_agents.report import main_job

    if not args.minutes > 0 or args.episodes < 1:
        raise SystemExit("--minutes must be positive and --episodes at least 1, got "
                         f"{args.minutes:g} and {args.episodes}")
    try:
        main_job(args.out, args.demos, minutes=args.minutes, episodes=args.episodes,
                 seed=args.seed, resume=args.resume, overwrite=args.overwrite)
    except KeyboardInterrupt:
        checkpoint = Path(args.out) / "agent.zip"
        if (Path(args.out) / "training.json").exists() and checkpoint.exists():
            again = [a for a in args.argv if a not in ("--overwrite", "--resume")]
            print(f"\ninterrupted: {checkpoint} keeps the training done; go on (train the "
                  f"minutes left, then evaluate and report) with: imle {' '.join(again)} "
                  "--resume", file=sys.stderr)
        else:
            print("\ninterrupted before the first training step: nothing saved; run the "
                  "command again", file=sys.stderr)
        raise SystemExit(130) from None


def _checkpoint_class(path: str):
    """The agent class a checkpoint holds."""
    from imle_agents.common.checkpoint import read_meta
    from imle_agents.common.registry import checkpoint_agent_class

    meta = read_meta(path)
    name = meta.get("agent_class")
    cls = checkpoint_agent_class(meta)
    if cls is None:
        raise SystemExit(f"{path} holds an unknown agent {name!r}")
    return cls


#: The file endings each export format is written under.
EXPORT_SUFFIXES = {"onnx": (".onnx",), "torchscript": (".pt", ".pth", ".ts")}


def cmd_export(args: argparse.Namespace) -> None:
    out = Path(args.out)
    if out.suffix.lower() not in EXPORT_SUFFIXES[args.format]:
        raise SystemExit(f"-o {out}: a {args.format} file ends in "
                         f"{' or '.join(EXPORT_SUFFIXES[args.format])}: rename it, or pass "
                         "the --format it ends in")
    refuse_to_overwrite(out, args.overwrite)
    cls = _checkpoint_class(args.checkpoint)
    if not hasattr(cls, "export"):
        raise SystemExit(f"{args.checkpoint} holds a {cls.__name__}, which has no single-graph "
                         "export: export the agent it was fine-tuned from instead")
    agent = cls.load(args.checkpoint, device="cpu")
    path = agent.export(args.out, format=args.format, candidates=args.candidates)
    print(f"{args.format} policy: {path} (inputs and outputs: docs/agents.md, Export)")


def cmd_eval(args: argparse.Namespace) -> None:
    from imle_agents.evaluation import evaluate
    from imle_agents.report import print_table, write_video

    cls = _checkpoint_class(args.checkpoint)
    overrides = {} if args.consistency is None else {"consistency": args.consistency == "on"}
    if overrides and cls.__name__ != "IMLEAgent":
        raise SystemExit("--consistency applies to IMLE checkpoints only")
    if args.inference_steps is not None:
        if not hasattr(cls, "sampling_overrides"):
            raise SystemExit(f"--inference-steps applies to Diffusion and Flow Matching "
                             f"checkpoints, not to {args.checkpoint} ({cls.__name__}, "
                             "one pass a chunk): drop --inference-steps")
        if args.inference_steps < 1:
            raise SystemExit(f"--inference-steps must be at least 1, got {args.inference_steps}")
        overrides.update(cls.sampling_overrides(args.inference_steps))
    if args.episodes < 1:
        raise SystemExit(f"--episodes must be at least 1, got {args.episodes}")
    agent = cls.load(args.checkpoint, **overrides)
    if args.env and agent.env_id and args.env != agent.env_id:
        import imle_gym

        try:
            space = imle_gym.make(args.env, **agent.env_kwargs).observation_space
        except (TypeError, ValueError):  # the checkpoint's env options are not this env's
            space = None
        if space != agent.observation_space:
            raise SystemExit(f"{args.checkpoint} was trained in {agent.env_id}, whose "
                             f"observations {args.env}'s do not match: evaluate it in "
                             f"{agent.env_id} (drop --env)")
    result = evaluate(agent, args.env, args.episodes, seed=args.seed, n_envs=args.n_envs,
                      deterministic=args.deterministic,
                      record_episodes=4 if args.video else 0, async_envs=args.async_envs)
    print_table({Path(args.checkpoint).name: result})
    # None: IMLE's one pass, or a fine-tuned agent (its RL policy steers its base's)
    steps = getattr(getattr(agent, "config", None), "n_inference_steps", None)
    if steps is not None:
        sampler = getattr(agent.config, "sampler", "euler")  # Flow has only Euler's
        print(f"({'Euler' if sampler == 'euler' else sampler.upper()} sampling, {steps} "
              f"step{'s' * (steps != 1)} per chunk; --inference-steps N changes it)")
    how = "deterministic" if args.deterministic else "stochastic"
    print(f"({how} actions, seeds {args.seed}..{args.seed + args.episodes - 1}; "
          f"{'drop' if args.deterministic else 'pass'} --deterministic for "
          f"{'stochastic' if args.deterministic else 'deterministic'} ones, as imle "
          "finetune scores by default)")
    if args.video:
        write_video(Path(args.video), result.frames)
        print(f"video: {args.video}")
    if args.json:
        from imle_gym.files import write_text_atomically

        write_text_atomically(args.json, json.dumps({**result.as_dict(),
                                                     "deterministic": args.deterministic,
                                                     "inference_steps": steps}, indent=2))


def cmd_bench(args: argparse.Namespace, extra: list[str]) -> None:
    import runpy

    if args.suite not in bench_suites():
        raise SystemExit(f"no benchmark suite {args.suite!r}; suites: {bench_suites()}")
    module = f"imle_agents.bench.{args.suite.replace('-', '_')}"
    sys.argv = [module, *extra]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


def bench_suites() -> list[str]:
    """The suite names ``imle bench`` takes (the modules of imle_agents/bench/)."""
    import pkgutil

    from imle_agents import bench

    return sorted(m.name.replace("_", "-") for m in pkgutil.iter_modules(bench.__path__)
                  if m.name not in bench.HELPERS)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="imle", description=" ".join(
        __doc__.split("\n\n")[0].split()))
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("demo", help="the main job: train IMLE on Push-T demos, evaluate, report")
    p.add_argument("--out", default="results/demo", help="report folder")
    p.add_argument("--demos", default=str(DEFAULT_DEMOS),
                   help="demo file (default: the shipped Push-T expert demos)")
    p.add_argument("--minutes", type=float, default=11.0,
                   help="training wall-clock budget (with --resume, the total to reach)")
    p.add_argument("--episodes", type=int, default=50, help="evaluation episodes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true",
                   help="go on from OUT/agent.zip (an interrupted run): train the minutes "
                   "left, then evaluate and report")
    p.add_argument("--overwrite", action="store_true", help="train again over OUT/agent.zip")
    p.set_defaults(func=cmd_demo)

    from imle_agents.train_cli import add_parser as add_train

    add_train(sub, _parse_kwargs)

    p = sub.add_parser("eval", help="evaluate a checkpoint on seeded episodes")
    p.add_argument("checkpoint")
    p.add_argument("--env", default=None, help="env id (default: the training env)")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=100000, help="first test seed")
    p.add_argument("--n-envs", type=int, default=10)
    p.add_argument("--async-envs", action="store_true",
                   help="step the envs in worker processes (pixel observations: faster)")
    p.add_argument("--consistency", choices=["on", "off"], default=None)
    p.add_argument("--inference-steps", type=int, default=None, metavar="N",
                   help="sample each chunk in N steps: Flow Matching, N Euler steps; "
                   "Diffusion, DDIM in N steps (default: as the checkpoint was trained)")
    p.add_argument("--deterministic", action="store_true",
                   help="act deterministically (IMLE: latents seeded per env, so the same "
                   "observations give the same actions; a fine-tuned agent: "
                   "its RL policy's mean action); default: sampled, as the policy is meant")
    p.add_argument("--video", default=None, help="mp4 of the first four episodes")
    p.add_argument("--json", default=None, help="write the result as JSON here")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("export", help="export a checkpoint's policy to ONNX or TorchScript")
    p.add_argument("checkpoint")
    p.add_argument("-o", "--out", required=True, help="file to write (policy.onnx, policy.pt)")
    p.add_argument("--format", choices=["onnx", "torchscript"], default="onnx")
    p.add_argument("--candidates", action="store_true",
                   help="export the batched candidate pass (consistency; IMLE and Flow)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing file")
    p.set_defaults(func=cmd_export)

    from imle_agents.finetune.cli import add_parser as add_finetune

    add_finetune(sub)

    p = sub.add_parser("bench", help="run a benchmark suite ("
                       + ", ".join(bench_suites()) + "); its own flags follow")
    p.add_argument("suite", help=" | ".join(bench_suites()))
    p.add_argument("suite_args", nargs=argparse.REMAINDER,
                   help="the suite's own flags (imle bench SUITE --help lists them)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("collect", help="record scripted-expert demos into an HDF5 file")
    p.add_argument("--env", default="imle/PushT-v0")
    p.add_argument("-n", type=int, default=200, help="episodes to keep")
    p.add_argument("-o", "--out", required=True, help="HDF5 file to write")
    p.add_argument("--seed", type=int, default=0, help="first episode seed")
    p.add_argument("--obs-type", default="state")
    p.add_argument("--env-kwarg", action="append", help="extra env kwarg key=value")
    p.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    p.add_argument("--keep-failures", action="store_true", help="also record failed episodes")
    p.add_argument("--action-noise", type=float, default=0.0, metavar="STD",
                   help="DART: execute the expert's action plus Gaussian noise of this std "
                   "(action units: metres on UR3), label with the clean action, so the "
                   "demos show recoveries (UR3: 0.01 lifted IMLE's success; docs/datasets.md)")
    p.add_argument("--valid-fraction", type=float, default=0.1)
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=cmd_collect)

    from imle_agents.robot_cli import add_parsers as add_robot_commands

    add_robot_commands(sub, _parse_kwargs)

    from imle_agents.demo_files_cli import add_parsers as add_demo_file_commands

    add_demo_file_commands(sub, _parse_kwargs)

    p = sub.add_parser("info", help="summarise a demo file")
    p.add_argument("file")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("replay", help="replay a demo from its states and check it reproduces")
    p.add_argument("file")
    p.add_argument("--demo", type=int, default=0, help="index of the demo to replay")
    p.add_argument("--video", help="write an mp4 of the replay here")
    p.add_argument("--render", action="store_true",
                   help="render the replay to --video (default replay_demo<N>.mp4)")
    p.set_defaults(func=cmd_replay)
    return parser


def _user_errors() -> tuple[type[BaseException], ...]:
    """The exceptions that mean the user's input is wrong (printed as one line); any other
    exception is a bug and keeps its traceback."""
    import gymnasium

    from imle_gym.errors import InputError

    link = sys.modules.get("imle_gym.real.client")  # loaded only by the robot commands
    robot = (link.RobotConnectionError, link.RobotRefused) if link else ()
    return (InputError, FileNotFoundError, FileExistsError, IsADirectoryError,
            gymnasium.error.Error, *robot)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv  # ``imle train --nproc`` relaunches itself with them
    try:
        if args.command == "bench":
            args.func(args, args.suite_args)
        else:
            args.func(args)
    except Exception as err:
        if not isinstance(err, _user_errors()):
            raise
        print(f"imle {args.command}: error: {err}", file=sys.stderr)
        raise SystemExit(2) from err


if __name__ == "__main__":
    main()
