"""``imle train``: train an agent on a demo file, on one process or several.

- ``--obs-type pixels_agent_pos`` trains on images: those the file stores
  (``imle render-obs``), else rendered from its ``states`` in memory.
- ``--nproc N`` relaunches the command under ``torchrun`` with N processes on this
  machine, data-parallel (:mod:`imle_agents.common.distributed`); for several machines
  run ``torchrun ... -m imle_agents.cli train ...`` yourself on each.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path


def add_parser(sub, parse_kwargs) -> None:
    p = sub.add_parser("train", help="train an agent on a demo file",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--env", default=None, help="env id (None: the one the demos name)")
    p.add_argument("--demos", required=True)
    p.add_argument("--agent", default="imle", help="imle, diffusion or flow")
    p.add_argument("--policy", default=None, help="MlpPolicy | CnnPolicy | MultiInputPolicy")
    p.add_argument("--obs-type", default=None, help="train on these observations "
                   "(pixels, pixels_agent_pos): stored ones (imle render-obs), else "
                   "re-rendered from the file's states (None: the file's own)")
    p.add_argument("--steps", type=int, default=None, help="gradient steps")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--minutes", type=float, default=None, help="wall-clock budget")
    p.add_argument("--preset", choices=["cpu", "paper"], default="cpu",
                   help="cpu: small UNet (64/128/256), half-width image encoder, bf16 "
                   "where the CPU computes it natively; "
                   "paper: UNet 256/512/1024, ResNet-18-GN")
    p.add_argument("--config", action="append", help="agent config key=value")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="folder for agent.zip and logs")
    p.add_argument("--resume", nargs="?", const=True, default=None, metavar="CHECKPOINT",
                   help="continue training OUT/agent.zip (as imle finetune --resume "
                   "continues OUT), or the CHECKPOINT named; --steps is then the total to "
                   "reach (the checkpoint's steps count)")
    p.add_argument("--save-every", type=float, default=10.0, metavar="MINUTES",
                   help="also save OUT/agent.zip every MINUTES of training, so that a "
                   "killed run loses at most that (0: only at the end)")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--log-interval", type=int, default=100)
    p.add_argument("--nproc", type=int, default=1,
                   help="training processes on this machine (torchrun; batch_size per process)")
    p.add_argument("--device", default="auto", help="auto (CUDA if present), cpu, cuda, cuda:1")
    p.add_argument("--verbose", type=int, default=0)
    p.set_defaults(func=lambda args: cmd_train(args, parse_kwargs))


def agent_class(name: str):
    """The trainable agent class ``name``; a checkpoint-only class (``steered``, an agent
    fine-tuned by ``imle finetune``) is refused: it has no training config."""
    from imle_agents import AGENTS

    trainable = sorted(n for n, c in AGENTS.items() if hasattr(c, "config_class"))
    if name not in trainable:
        what = ("is a fine-tuned checkpoint's class, made by imle finetune, not an agent "
                "to train" if name in AGENTS else "is not an agent")
        raise SystemExit(f"--agent {name!r} {what}; choose one of {', '.join(trainable)}")
    return AGENTS[name]


def check_budget(args: argparse.Namespace) -> None:
    """One line for a budget that would train nothing (or never end)."""
    given = {"--steps": args.steps, "--epochs": args.epochs, "--minutes": args.minutes}
    for flag, value in given.items():
        if value is not None and not value > 0:
            raise SystemExit(f"{flag} must be positive, got {value:g}")
    if all(v is None for v in given.values()):
        raise SystemExit("give a training budget: --steps N, --minutes M or --epochs E")


def torchrun_command(argv: list[str], nproc: int) -> list[str]:
    """The command that runs ``imle <argv>`` (without ``--nproc``) under torchrun."""
    return [sys.executable, "-m", "torch.distributed.run", "--standalone",
            f"--nproc_per_node={nproc}", "-m", "imle_agents.cli",
            *without_flag(argv, "--nproc")]


def pixel_demos(ds, path, obs_type: str):
    """(demos with ``obs_type`` observations, the env kwargs to train with): the images
    the file stores, at the size they were stored at, else rendered in memory."""
    from imle_gym.demos.rendering import rendered_kwargs

    extra = rendered_kwargs(path, obs_type)
    if extra is None:
        extra = {}
        print(f"rendering {obs_type} from the file's states in memory (store them once "
              f"with: imle render-obs {path} --obs-type {obs_type})")
    return ds.render_obs(obs_type, **extra), {**ds.env_kwargs, "obs_type": obs_type, **extra}


def cmd_train(args: argparse.Namespace, parse_kwargs) -> None:
    from imle_agents.common.distributed import is_main_process, launched_by_torchrun

    if args.nproc < 1:
        raise SystemExit(f"--nproc must be at least 1, got {args.nproc}")
    if args.nproc > 1 and not launched_by_torchrun():
        raise SystemExit(subprocess.call(torchrun_command(args.argv, args.nproc)))

    import imle_gym
    from imle_agents.common.observations import default_policy
    from imle_agents.common.presets import cpu_preset
    from imle_gym import demos as demo_store
    from imle_gym.errors import InvalidInput, refuse_to_overwrite

    cls = agent_class(args.agent)
    check_budget(args)
    ds = demo_store.load(args.demos)
    if args.env and ds.env_id and args.env != ds.env_id:
        raise SystemExit(f"{args.demos} holds demos of {ds.env_id}, not of {args.env}: drop "
                         f"--env to train in the file's own env, or pass a file of {args.env}")
    env_id = args.env or ds.env_id
    if env_id is None:
        raise InvalidInput(f"{args.demos} names no env (data from elsewhere, such as a "
                           "LeRobot import, may not): pass --env ID, the env its demos "
                           "were recorded in")
    env_kwargs = ds.env_kwargs
    if args.obs_type and args.obs_type != env_kwargs.get("obs_type"):
        ds, env_kwargs = pixel_demos(ds, args.demos, args.obs_type)
    out = Path(args.out)
    checkpoint = out / "agent.zip"
    if args.resume is True:  # the flag alone: this run's own checkpoint
        args.resume = str(checkpoint)
    if not args.resume:
        refuse_to_overwrite(checkpoint, args.overwrite, f", or --resume {checkpoint} to "
                            "continue it")
    if args.resume:
        agent = cls.load(args.resume, device=args.device)
    else:
        preset = cpu_preset(cls) if args.preset == "cpu" else {}
        config = {**preset, **parse_kwargs(args.config)}
        env = imle_gym.make(env_id, **env_kwargs)
        policy = args.policy or default_policy(env.observation_space)
        agent = cls(policy, env, seed=args.seed, device=args.device, verbose=args.verbose,
                    **config)
    steps = args.steps
    if args.resume and steps is not None:
        if agent.num_steps >= steps:
            raise SystemExit(f"{args.resume} has trained {agent.num_steps} steps already: "
                             f"pass a --steps above that (it is the total to reach)")
        print(f"resuming at step {agent.num_steps}: {steps - agent.num_steps} more, to {steps}")
        steps -= agent.num_steps
    out.mkdir(parents=True, exist_ok=True)
    saver = periodic_saver(checkpoint, args.save_every)
    began = time.perf_counter()
    try:
        with terminate_as_interrupt():
            agent.learn(ds, n_steps=steps, n_epochs=args.epochs, max_minutes=args.minutes,
                        progress_bar=True, log_interval=args.log_interval, callback=saver)
    except KeyboardInterrupt:
        if not is_main_process():
            raise SystemExit(130) from None
        finish(agent, out, checkpoint)
        again = with_flag([a for a in args.argv if a != "--overwrite"], "--resume",
                          str(checkpoint))
        if args.minutes is not None:  # the time that was left
            left = args.minutes - (time.perf_counter() - began) / 60
            again = with_flag(again, "--minutes", f"{max(left, 0.1):.1f}")
        print(f"\ninterrupted at step {agent.num_steps}: saved {checkpoint}; go on with: "
              f"imle {' '.join(again)}", file=sys.stderr)
        raise SystemExit(130) from None
    if not is_main_process():  # every rank holds the same weights; rank 0 writes
        return
    finish(agent, out, checkpoint)
    print(f"{agent.num_steps} steps; checkpoint {checkpoint}")


def finish(agent, out: Path, checkpoint: Path) -> None:
    """Write the checkpoint (atomically), the training log and its curve."""
    from imle_agents.report import plot_training

    if agent.num_steps == 0:
        return
    agent.save(checkpoint)
    (out / "train_log.json").write_text(json.dumps(agent.logs, indent=2))
    if agent.logs:
        plot_training(out / "training_curve.png", agent.logs, agent.loss_name)


def without_flag(argv: list[str], flag: str) -> list[str]:
    """``argv`` without ``flag`` and its value (``--flag V`` or ``--flag=V``)."""
    rest, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg == flag:
            skip = True
        elif not arg.startswith(flag + "="):
            rest.append(arg)
    return rest


def with_flag(argv: list[str], flag: str, value: str) -> list[str]:
    """``argv`` with ``flag value`` in place of any earlier value of that flag."""
    return [*without_flag(argv, flag), flag, value]


def periodic_saver(checkpoint: Path, minutes: float):
    """A training callback that saves the agent every ``minutes`` (None for 0)."""
    from imle_agents.common.distributed import is_main_process

    if minutes < 0:
        raise SystemExit(f"--save-every must be 0 or more minutes, got {minutes:g}")
    if minutes == 0:
        return None
    last = [time.perf_counter()]

    def save(agent) -> None:
        if time.perf_counter() - last[0] >= 60.0 * minutes and is_main_process():
            agent.save(checkpoint)
            last[0] = time.perf_counter()

    return save


@contextlib.contextmanager
def terminate_as_interrupt():
    """SIGTERM (``kill``) handled as Ctrl-C is, so that either one keeps the run."""
    def interrupt(signum, frame):
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, interrupt)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
