"""``imle import-demos`` and ``imle export-demos``: demo files to and from other layouts.

- ``import-demos DIR --format lerobot -o FILE``: a LeRobot v3.0 dataset folder to a demo
  file (:mod:`imle_gym.demos.lerobot_format`).
- ``import-demos SRC --format d4rl|minari -o FILE``: a D4RL HDF5 file or a local Minari
  dataset (folder or id) (:mod:`imle_gym.demos.offline_rl_formats`).
- ``export-demos FILE --format lerobot -o DIR``: a demo file to a LeRobot v3.0 folder.
- ``export-demos FILE --format robomimic -o FILE2``: a robomimic-task file of this
  package's earlier form (flat ``obs/state``) in robomimic's own form
  (:mod:`imle_gym.demos.robomimic_layout`).
- ``render-obs FILE --obs-type pixels_agent_pos [--size N] [--cameras A,B] [-o FILE2]``:
  camera images re-rendered from ``states`` and stored in the file
  (:mod:`imle_gym.demos.rendering`).
"""

from __future__ import annotations

import argparse


def add_parsers(sub, parse_kwargs) -> None:
    p = sub.add_parser("import-demos", help="convert a dataset of another layout (LeRobot, "
                       "D4RL, Minari) to a demo file")
    p.add_argument("source", help="a LeRobot dataset folder, a D4RL .hdf5 file, or a Minari "
                   "dataset folder or id (under $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    p.add_argument("-o", "--out", required=True, help="HDF5 demo file to write")
    p.add_argument("--format", choices=["lerobot", "d4rl", "minari"], required=True)
    p.add_argument("--env", default=None, help="the env id the demos belong to, for evaluation")
    p.add_argument("--env-kwarg", action="append", help="env kwarg key=value (obs_type=...)")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=lambda args: cmd_import(args, parse_kwargs(args.env_kwarg)))

    p = sub.add_parser("export-demos", help="write a demo file in another layout "
                       "(LeRobot, or robomimic's own)")
    p.add_argument("file")
    p.add_argument("-o", "--out", required=True, help="folder (lerobot) or file (robomimic)")
    p.add_argument("--format", choices=["lerobot", "robomimic"], required=True)
    p.add_argument("--fps", type=float, default=None,
                   help="frames per second (default: the file's, else its env's)")
    p.add_argument("--obs-keys", nargs="+", default=None,
                   help="observation keys to export (default: images and state)")
    p.add_argument("--task", default=None, help="LeRobot task string (default: the env id)")
    p.add_argument("--codec", default="libsvtav1", help="video encoder (libsvtav1, libx264)")
    p.add_argument("--no-replay", action="store_true",
                   help="robomimic: skip the replay that adds model_file and final observations")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=cmd_export)
    add_render_parser(sub)


def add_render_parser(sub) -> None:
    p = sub.add_parser("render-obs", help="re-render image observations from a demo file's "
                       "states and store them in it")
    p.add_argument("file")
    p.add_argument("--obs-type", default="pixels_agent_pos",
                   help="the env's obs_type to render (pixels, pixels_agent_pos)")
    p.add_argument("--size", type=int, default=None,
                   help="image side in pixels (default the env's: 96 Push-T/UR3, 84 robomimic)")
    p.add_argument("--cameras", default=None,
                   help="comma-separated cameras, for envs that offer a choice (UR3: "
                        "top,angled; the first is 'pixels', the others 'pixels_<name>')")
    p.add_argument("-o", "--out", default=None, help="write a new file (default: in place)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace stored images of these keys (and an existing --out file)")
    p.set_defaults(func=cmd_render)


def cmd_render(args: argparse.Namespace) -> None:
    from imle_gym import demos
    from imle_gym.demos.rendering import render_into_file

    cameras = [c.strip() for c in args.cameras.split(",")] if args.cameras else None  # env checks
    path = render_into_file(args.file, args.obs_type, size=args.size, out=args.out,
                            overwrite=args.overwrite, cameras=cameras)
    ds = demos.load(path)
    print(f"{len(ds)} episodes, obs {ds.summary()['obs']} -> {path}")


def cmd_import(args: argparse.Namespace, env_kwargs: dict) -> None:
    from imle_gym import demos

    if args.format == "lerobot":
        from imle_gym.demos.lerobot_format import import_lerobot

        path = import_lerobot(args.source, args.out, env_id=args.env, env_kwargs=env_kwargs,
                              overwrite=args.overwrite)
    else:
        from imle_gym.demos.offline_rl_formats import import_offline

        path = import_offline(args.source, args.out, args.format, env_id=args.env,
                              env_kwargs=env_kwargs or None, overwrite=args.overwrite)
    ds = demos.load(path)
    print(f"{len(ds)} episodes, {ds.num_steps} steps, obs {ds.obs_keys}, env {ds.env_id} "
          f"{ds.env_kwargs} -> {path}")


def cmd_export(args: argparse.Namespace) -> None:
    if args.format == "robomimic":
        from imle_gym.demos.convert import convert

        path = convert(args.file, args.out, overwrite=args.overwrite,
                       model_files=not args.no_replay)
    else:
        from imle_gym.demos.lerobot_writer import export_lerobot

        path = export_lerobot(args.file, args.out, fps=args.fps, obs_keys=args.obs_keys,
                              task=args.task, codec=args.codec, overwrite=args.overwrite)
    print(f"{args.file} -> {path}")
