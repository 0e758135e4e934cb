"""The ``imle`` command: ``imle demo | collect | info | replay | train | eval``.

Each subcommand is a thin shell over a library function, so everything it does is also
available from Python.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

DEFAULT_DEMOS = Path(__file__).resolve().parent.parent / "datasets/pusht/pusht_expert_200.hdf5"


def _parse_kwargs(pairs: list[str]) -> dict:
    """``key=value`` pairs (values parsed as JSON where they parse) for env kwargs."""
    out = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise SystemExit(f"--env-kwarg expects key=value, got {pair!r}")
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

    env_kwargs = {"obs_type": args.obs_type, **_parse_kwargs(args.env_kwarg)}
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise SystemExit(f"{out} exists; pass --overwrite to replace it")
    episodes = list(collect(args.env, args.n, seed=args.seed, env_kwargs=env_kwargs,
                            only_success=not args.keep_failures, workers=args.workers))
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
    report = replay(ds, args.demo, render=bool(args.video))
    print(f"{report.demo}: {report.steps} steps, max state error {report.max_state_error:.3g}, "
          f"recorded success {report.recorded_success}, replayed success "
          f"{report.replayed_success}")
    if args.video:
        import imageio

        imageio.mimsave(args.video, report.frames, fps=ds.make_env().metadata["render_fps"])
        print(f"video: {args.video}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="imle", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("collect", help="record scripted-expert demos into an HDF5 file")
    p.add_argument("--env", default="imle/PushT-v0")
    p.add_argument("-n", type=int, default=200, help="episodes to keep")
    p.add_argument("-o", "--out", required=True, help="HDF5 file to write")
    p.add_argument("--seed", type=int, default=0, help="first episode seed")
    p.add_argument("--obs-type", default="state")
    p.add_argument("--env-kwarg", action="append", help="extra env kwarg key=value")
    p.add_argument("--workers", type=int, default=None, help="processes (default: cores)")
    p.add_argument("--keep-failures", action="store_true", help="also record failed episodes")
    p.add_argument("--valid-fraction", type=float, default=0.1)
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("info", help="summarise a demo file")
    p.add_argument("file")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("replay", help="replay a demo from its states and check it reproduces")
    p.add_argument("file")
    p.add_argument("--demo", type=int, default=0, help="index of the demo to replay")
    p.add_argument("--video", help="write an mp4 of the replay here")
    p.set_defaults(func=cmd_replay)
    return parser


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except (FileNotFoundError, FileExistsError, KeyError, ValueError) as err:
        print(f"imle {args.command}: error: {err}", file=sys.stderr)
        raise SystemExit(2) from err


if __name__ == "__main__":
    main()
