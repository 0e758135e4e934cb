"""``imle serve``, ``imle curve-keys`` and ``imle record``: a robot (or a sim standing in
for one) on the network, and teleoperated demos recorded from it.

- ``serve --driver sim:ENV_ID|lerobot:TYPE|module:Class``: serve the robot to
  ``imle/RealRobot-v0`` clients (:mod:`imle_gym.real`), holding it when commands stop.
- ``curve-keys FOLDER``: the CURVE key pair that ``serve --curve`` encrypts the link with.
- ``record --robot HOST:PORT --teleop mouse|expert|lerobot:TYPE -o FILE``: episodes from
  a person, the sim's expert or a leader arm, each kept or dropped, written as they finish.
"""

from __future__ import annotations

import argparse
import json

from imle_gym.errors import refuse_to_overwrite


def cmd_serve(args: argparse.Namespace, parse_kwargs) -> None:
    import logging

    from imle_gym.real import RobotServer, load_driver

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    kwargs = json.loads(args.driver_kwargs) if args.driver_kwargs else {}
    kwargs.update(parse_kwargs(args.options, "imle serve --driver D"))
    server = RobotServer(load_driver(args.driver, **kwargs), bind=args.bind, token=args.token,
                         lockstep=args.lockstep, watchdog_s=args.watchdog,
                         lease_s=args.lease, max_relative_target=args.max_relative_target,
                         curve=args.curve)
    link = "encrypted (CURVE)" if server.encrypted else "authenticated, not encrypted"
    print(f"imle serve: {args.driver} on {server.endpoint} "
          f"({'lockstep' if args.lockstep else f'{server.driver.control_hz:g} Hz'}; {link}); "
          "Ctrl-C stops")
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print("stopped; the robot was told to hold")


def cmd_curve_keys(args: argparse.Namespace) -> None:
    from imle_gym.real.curve import make_keys

    public, secret = make_keys(args.folder, args.overwrite)
    print(f"{secret}: the server's (keep it on the robot machine: imle serve --curve "
          f"{args.folder}); {public}: give it to every client (--server-key {public})")


def _teleop(args: argparse.Namespace, env, info: dict, parse_kwargs):
    """The demo source ``--teleop`` names."""
    from imle_gym.errors import InvalidInput
    from imle_gym.real.record import ExpertTeleop, MouseTeleop

    kind, _, type_name = args.teleop.partition(":")
    if kind == "expert":
        if not info.get("env_id"):
            raise InvalidInput("--teleop expert needs a sim driver (the server names no env)")
        return ExpertTeleop(info["env_id"])
    if kind == "mouse":
        return MouseTeleop(env)
    if kind == "lerobot" and type_name:
        from imle_gym.real.lerobot_link import LeRobotTeleop

        if not info.get("action_names"):
            raise InvalidInput("--teleop lerobot:TYPE needs a server that names its actions "
                               "(imle serve --driver lerobot:TYPE)")
        return LeRobotTeleop(type_name, info["action_names"], args.episode_steps,
                             **parse_kwargs(args.teleop_option, "--teleop-option"))
    raise InvalidInput(f"--teleop {args.teleop!r}: use mouse, expert or lerobot:TYPE")


def cmd_record(args: argparse.Namespace, parse_kwargs) -> None:
    from imle_gym.demos.store import DemoWriter
    from imle_gym.envs.real_robot import RealRobotEnv
    from imle_gym.real.record import record

    refuse_to_overwrite(args.out, args.overwrite)
    env = RealRobotEnv(args.robot, token=args.token, render_mode="rgb_array",
                       server_key=args.server_key)
    teleop = None
    try:
        info = env.server_info
        teleop = _teleop(args, env, info, parse_kwargs)
        # A sim's demos name the sim, so they train and evaluate without the server.
        env_id = info.get("env_id") or "imle/RealRobot-v0"
        env_kwargs = info.get("env_kwargs") if info.get("env_id") else {"address": args.robot}

        def keep(attempt: int, summary: dict) -> bool:
            text = (f"episode {attempt}: {summary['steps']} steps, max reward "
                    f"{summary['max_reward']:.2f}, success {summary['success']}")
            if args.yes:
                print(text + ": kept")
                return True
            return input(text + ". Keep it? [y/N] ").strip().lower().startswith("y")

        writer = DemoWriter(args.out, env_id, env_kwargs, overwrite=args.overwrite,
                            attrs={"recorded_with": "imle record", "teleop": args.teleop})
        try:
            summaries = record(env, teleop, writer, args.n, keep, seed=args.seed,
                               obs_type=info.get("obs_key", "obs"))
        except KeyboardInterrupt:
            writer.abort()
            print(f"\ninterrupted: kept episodes are in {writer.partial}; it loads as it is")
            raise SystemExit(130) from None
        writer.close()
    finally:
        if hasattr(teleop, "close"):  # a leader arm is released
            teleop.close()
        env.close()
    kept = sum(s["kept"] for s in summaries)
    print(f"kept {kept} of {len(summaries)} episodes -> {args.out}")


def add_parsers(sub, parse_kwargs) -> None:
    """The three robot subcommands on ``imle``'s parser; ``parse_kwargs`` reads their
    KEY=VALUE options as the other commands do."""
    p = sub.add_parser("serve", help="serve a robot (or a sim as one) to imle/RealRobot-v0")
    p.add_argument("--driver", default="sim:imle/PushT-v0",
                   help="sim:ENV_ID, lerobot:TYPE (a LeRobot robot; docs/envs/lerobot.md) "
                   "or package.module:DriverClass")
    p.add_argument("options", nargs="*", metavar="KEY=VALUE",
                   help="the driver's options (lerobot:TYPE: action_limits=FILE.json, "
                   "control_hz=30, max_episode_steps=N and the robot config's fields)")
    p.add_argument("--driver-kwargs", default=None, help="JSON kwargs for the driver")
    p.add_argument("--bind", default="127.0.0.1:5555",
                   help="host:port (loopback by default; 0.0.0.0:PORT serves the network)")
    p.add_argument("--token", default=None, help="shared secret (default $IMLE_ROBOT_TOKEN)")
    p.add_argument("--lockstep", action="store_true",
                   help="step once per request instead of at the control rate (sims)")
    p.add_argument("--watchdog", type=float, default=0.5,
                   help="hold the robot after this many seconds without a command")
    p.add_argument("--lease", type=float, default=10.0,
                   help="release control after this many silent seconds")
    p.add_argument("--max-relative-target", type=float, default=None,
                   help="cap on each action value's change per step")
    p.add_argument("--curve", default=None, metavar="KEYDIR",
                   help="encrypt the link with the key pair in KEYDIR (imle curve-keys); "
                   "clients then need KEYDIR/server.key")
    p.set_defaults(func=lambda args: cmd_serve(args, parse_kwargs))

    p = sub.add_parser("curve-keys", help="make the key pair that imle serve --curve uses")
    p.add_argument("folder", help="where to write server.key (public) and server.key_secret")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=cmd_curve_keys)

    p = sub.add_parser("record", help="record teleoperated demos from a served robot")
    p.add_argument("--robot", default="127.0.0.1:5555", help="server address host:port")
    p.add_argument("--token", default=None, help="shared secret (default $IMLE_ROBOT_TOKEN)")
    p.add_argument("--server-key", default=None, metavar="FILE",
                   help="the server's CURVE public key (server.key) where it serves --curve")
    p.add_argument("--teleop", default="mouse",
                   help="mouse: a person in a pygame window; expert: the sim's scripted "
                   "expert; lerobot:TYPE: a LeRobot teleoperator (a leader arm)")
    p.add_argument("--teleop-option", action="append", default=[], metavar="KEY=VALUE",
                   help="a field of the LeRobot teleoperator's config (repeat)")
    p.add_argument("--episode-steps", type=int, default=None,
                   help="end each episode after this many steps (a leader arm never ends one)")
    p.add_argument("-n", type=int, default=20, help="episodes to keep")
    p.add_argument("-o", "--out", required=True, help="HDF5 file to write")
    p.add_argument("--seed", type=int, default=None, help="first episode seed (sims)")
    p.add_argument("--yes", action="store_true", help="keep every episode without asking")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=lambda args: cmd_record(args, parse_kwargs))
