"""How much latent steering can buy a trained agent, measured before any RL is run.

    imle bench steering-headroom CKPT [--episodes 10] [--n-latents 32]

A latent-steering RL policy can only choose among the chunks the frozen generator makes
for each observation. Two figures bound what it can gain:

- **spread**: at each re-plan along uniform-index rollouts, the standard deviation over
  the ``n`` codebook latents of the executed actions (mean over steps and action
  dimensions), in action units and as a share of the action half-range: how far the
  latent can move the arm at all;
- **choice**: on the test seeds (100000...), the task figure of each fixed codebook
  index held for a whole episode, of a uniform index per chunk (behaviour cloning's own
  distribution), and of the zero latent; the best fixed index on average
  and the per-episode oracle over fixed indices are what a choice among them buys
  without further skill. The task figure is what fine-tuning ranks its evaluations by
  (``tracked_metric``): the score (maximum reward) on Push-T, the return on envs that
  pay each event once (UR3's goals per episode, robomimic's success).

Episodes run one at a time in the agent's env (``agent.env_id``, ``agent.env_kwargs``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

import imle_gym
from imle_agents.bench.common import markdown_table, write_measured
from imle_agents.common.checkpoint import read_meta
from imle_agents.common.context import executed_part
from imle_agents.common.registry import checkpoint_agent_class
from imle_agents.finetune.latent import CodebookSteeringEnv, tracked_metric
from imle_agents.finetune.residual import half_range
from imle_gym.errors import InvalidInput

SEED0 = 100_000


def rollout(env: CodebookSteeringEnv, seed: int, pick, spreads: list | None = None,
            by_return: bool | None = None) -> float:
    """One episode where ``pick(t)`` gives the codebook index of re-plan t (None: the
    zero latent); returns its task figure (``tracked_metric``: the score, or the return).
    ``spreads`` collects the per-re-plan spread; ``by_return`` (default: from the env's
    metadata) says which figure, so a caller of many rollouts decides it once."""
    env.reset(seed=seed)
    if by_return is None:
        by_return = tracked_metric(env.metadata) == "mean_return"
    best, total, done, t = -np.inf, 0.0, False, 0
    while not done:
        if spreads is not None:
            spreads.append(chunk_spread(env))
        k = pick(t)
        z = np.zeros(env.codebook.shape[1], np.float32) if k is None else env.codebook[k]
        _, _, terminated, truncated, info = env.step_latent(z)
        best, done, t = max(best, *info["step_rewards"]), terminated or truncated, t + 1
        total += sum(info["step_rewards"])
    return float(total if by_return else best)


@torch.no_grad()
def chunk_spread(env: CodebookSteeringEnv) -> np.ndarray:
    """Std over the codebook of the executed actions, per action dimension."""
    runner = env.runner
    n = len(env.codebook)
    window = {k: v.expand(n, *v.shape[1:]) for k, v in runner.window().items()}
    chunks = runner.policy(window, torch.as_tensor(env.codebook).view(n, *runner.chunk_shape))
    executed = executed_part(chunks.numpy(), runner.t_o, runner.t_a, runner.low, runner.high)
    return executed.std(axis=0).mean(axis=0)


def headroom(checkpoint: str, episodes: int = 10, n_latents: int = 32,
             codebook_seed: int = 0) -> dict:
    agent_class = read_meta(checkpoint)["agent_class"]
    if agent_class == "SteeredAgent":
        raise InvalidInput(f"{checkpoint} is a fine-tuned SteeredAgent: measure the agent it "
                           "steers (the checkpoint given to imle finetune)")
    agent = checkpoint_agent_class(read_meta(checkpoint)).load(checkpoint, device="cpu")
    env = CodebookSteeringEnv(imle_gym.make(agent.env_id, **agent.env_kwargs), agent,
                              n_latents=n_latents, codebook_seed=codebook_seed)
    figure = tracked_metric(env.metadata)
    by_return = figure == "mean_return"
    rng = np.random.default_rng(codebook_seed)
    seeds = [SEED0 + e for e in range(episodes)]
    spreads: list[np.ndarray] = []
    uniform = [rollout(env, s, lambda t: int(rng.integers(n_latents)), spreads, by_return)
               for s in seeds]
    zero = [rollout(env, s, lambda t: None, by_return=by_return) for s in seeds]
    # Every codebook latent held for a whole episode: the long part, so it shows progress.
    held = tqdm([(s, k) for s in seeds for k in range(n_latents)], unit="episode",
                desc=f"{Path(checkpoint).name}: each of {n_latents} latents held")
    fixed = np.array([rollout(env, s, lambda t, k=k: k, by_return=by_return)
                      for s, k in held]).reshape(len(seeds), n_latents)  # (episodes, latents)
    spread = np.mean(spreads, axis=0)
    half = half_range(agent.action_space.low, agent.action_space.high)
    return {"checkpoint": checkpoint, "env_id": agent.env_id, "episodes": episodes,
            "n_latents": n_latents, "figure": figure,
            "spread": float(spread.mean()),
            "spread_share_of_half_range": float((spread / half).mean()),
            "uniform_index": float(np.mean(uniform)), "zero_latent": float(np.mean(zero)),
            "mean_fixed_index": float(fixed.mean()),
            "best_fixed_index": float(fixed.mean(axis=0).max()),
            "oracle_fixed_index_per_episode": float(fixed.max(axis=1).mean())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", help="agent checkpoints (agent.zip)")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--n-latents", type=int, default=32)
    parser.add_argument("--codebook-seed", type=int, default=0)
    parser.add_argument("--out", default="results/bench")
    args = parser.parse_args()
    results = [headroom(c, args.episodes, args.n_latents, args.codebook_seed)
               for c in args.checkpoints]
    rows = [[r["checkpoint"], r["figure"],
             f"{r['spread']:.3g} ({r['spread_share_of_half_range']:.1%})",
             f"{r['uniform_index']:.3f}", f"{r['zero_latent']:.3f}",
             f"{r['mean_fixed_index']:.3f}", f"{r['best_fixed_index']:.3f}",
             f"{r['oracle_fixed_index_per_episode']:.3f}"] for r in results]
    table = markdown_table(["checkpoint", "task figure", "spread (share of half-range)",
                            "uniform index", "zero latent", "mean fixed index", "best fixed index",
                            "per-episode best fixed index"], rows)
    write_measured(Path(args.out), "steering_headroom", table,
                   f"{args.episodes} test episodes from seed {SEED0}, {args.n_latents} latents",
                   results)


if __name__ == "__main__":
    main()
