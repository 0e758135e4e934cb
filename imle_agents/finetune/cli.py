"""``imle finetune``: the command-line face of :func:`imle_agents.finetune.train.finetune`."""

from __future__ import annotations

import argparse
import sys


def add_parser(sub) -> None:
    p = sub.add_parser("finetune", help="RL fine-tuning of a checkpoint through "
                       "Stable-Baselines3 (latent steering, a latent codebook or a "
                       "residual)")
    p.add_argument("checkpoint")
    from imle_agents.finetune import methods

    specs = [methods.get(n) for n in methods.names()]
    p.add_argument("--method", choices=[s.name for s in specs], default=None,
                   help="default latent; " + "; ".join(f"{s.name}: {s.help}" for s in specs))
    from imle_agents.finetune.config import PRESETS

    p.add_argument("--preset", choices=sorted(PRESETS), default=None,
                   help="named settings, the flags given beside it win: dsrl (DSRL's SAC "
                   "in the latent: 3x2048 LayerNorm MLPs, 20 updates per chunk, target "
                   "entropy 0, 4 envs), dsrl-na (the same with DSRL-NA's critic on chunks)")
    algos = sorted({a for s in specs for a in s.algorithms})
    p.add_argument("--algo", choices=algos, default=None,
                   help="default: the method's first ("
                   + ", ".join(f"{s.name} {s.algorithms[0]}" for s in specs) + "); "
                   "sac-na: SAC whose latent critic is distilled from a critic on the "
                   "executed chunks (DSRL-NA; latent method, state observations)")
    p.add_argument("--env-steps", type=int, default=200_000,
                   help="budget in primitive env steps (a latent step is T_a of them)")
    p.add_argument("--out", required=True, help="folder for best.zip, last.zip, the curve")
    p.add_argument("--n-envs", type=int, default=None, help="envs stepped together (default 1)")
    p.add_argument("--eval-freq", type=int, default=20_000, help="env steps between evals")
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--latent-bound", type=float, default=None, help="|z| bound (default 1.5)")
    p.add_argument("--reward", choices=["auto", "progress", "events", "delta", "sum"],
                   default="auto",
                   help="auto: progress where the step reward measures the state (Push-T), "
                   "events where each event is paid once (UR3, Kitchen, robomimic); "
                   "progress: gain in the episode's best reward; events: the chunk's summed "
                   "rewards; delta: change of the reward over the chunk (these three x10); "
                   "sum: the chunk's summed rewards")
    p.add_argument("--gamma", type=float, default=None,
                   help="discount per wrapper step (default 0.97 latent, 0.99 residual)")
    p.add_argument("--gradient-steps", type=int, default=None,
                   help="SAC/TD3/DQN updates per wrapper step (default 2; 16 for episode)")
    p.add_argument("--warm-start", type=int, default=None,
                   help="wrapper steps of base-policy rollouts put in the replay buffer "
                   "first (default 2,000; for episode, 100 episodes)")
    p.add_argument("--scale", type=float, default=0.1, help="residual bound (x half-range)")
    p.add_argument("--n-latents", type=int, default=32, help="codebook size")
    p.add_argument("--n-step", type=int, default=1,
                   help="n-step returns of the off-policy critic (in wrapper steps)")
    p.add_argument("--codebook-seed", type=int, default=0)
    p.add_argument("--net-arch", default=None,
                   help="SAC/TD3 actor and critic widths, e.g. 2048,2048,2048 (default 256,256)")
    p.add_argument("--layer-norm", action="store_true", default=None,
                   help="LayerNorm in the SAC/TD3 hidden layers")
    p.add_argument("--learning-rate", type=float, default=None,
                   help="the SB3 model's (default: the algorithm's SB3 default)")
    p.add_argument("--target-entropy", type=float, default=None,
                   help="SAC's entropy target (default SB3's: minus the latent's size)")
    p.add_argument("--eval-stochastic", action="store_true",
                   help="score with the RL policy's sampling, not its deterministic action")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> None:
    from imle_agents.finetune.config import FinetuneConfig
    from imle_agents.finetune.train import finetune
    from imle_agents.train_cli import terminate_as_interrupt

    try:
        net_arch = None if args.net_arch is None else \
            tuple(int(n) for n in args.net_arch.split(","))
    except ValueError:
        raise SystemExit(f"--net-arch: write layer widths as 2048,2048,2048, got "
                         f"{args.net_arch!r}") from None
    settings = dict(
        method=args.method, algo=args.algo, env_steps=args.env_steps, n_envs=args.n_envs,
        eval_freq=args.eval_freq, eval_episodes=args.eval_episodes, seed=args.seed,
        latent_bound=args.latent_bound, reward=args.reward, gamma=args.gamma,
        gradient_steps=args.gradient_steps, warm_start_steps=args.warm_start,
        scale=args.scale, n_latents=args.n_latents, codebook_seed=args.codebook_seed,
        n_step=args.n_step, eval_deterministic=not args.eval_stochastic, net_arch=net_arch,
        layer_norm=args.layer_norm, target_entropy=args.target_entropy,
        learning_rate=args.learning_rate)
    # A flag left out is the preset's or the config's default (None: not given).
    settings = {k: v for k, v in settings.items() if v is not None}
    config = (FinetuneConfig.preset(args.preset, **settings) if args.preset
              else FinetuneConfig(**settings))
    try:
        with terminate_as_interrupt():  # kill (SIGTERM) keeps the run as Ctrl-C does
            log = finetune(args.checkpoint, args.out, config, resume=args.resume)
    except KeyboardInterrupt:
        again = " ".join(a for a in args.argv if a != "--resume")
        print(f"\ninterrupted: {args.out} keeps the run up to its last evaluation (model, "
              f"replay buffer, curve); go on with: imle {again} --resume", file=sys.stderr)
        raise SystemExit(130) from None
    report(args, log)


def report(args: argparse.Namespace, log: dict) -> None:
    """The run's last line: behaviour cloning against the chosen checkpoint."""
    from imle_agents.finetune.latent import metric_of
    from imle_agents.finetune.progress import chosen

    metric = metric_of(log)
    best = chosen(log)
    how = "deterministic" if log.get("eval_deterministic", True) else "stochastic"
    print(f"behaviour cloning {metric} {log[f'bc_{metric}']:.3f} on the test seeds; best.zip "
          f"(chosen on the validation seeds 200000+) after {best['env_steps']:,} env steps: "
          f"{metric} {best[metric]:.3f} on the test seeds 100000+ (success "
          f"{best['success_rate']:.0%}; {how} actions); {args.out}/best.zip, curve.png")
    if best[metric] <= log[f"bc_{metric}"]:  # best.zip: the best of the RL evaluations only
        print(f"no evaluation beat behaviour cloning: {args.checkpoint} stays the better "
              "policy (see docs/finetune.md for what limits the gain)")
