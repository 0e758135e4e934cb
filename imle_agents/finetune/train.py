"""``finetune``: RL fine-tuning of a trained agent through Stable-Baselines3, as one
resumable run with periodic evaluation on the test seeds, the best checkpoint kept, and
a learning curve against env steps.

Env steps always count primitive steps of the underlying env. With latent steering an
SB3 timestep is one chunk (``T_a`` env steps, fewer where an episode ends inside it).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from gymnasium import spaces

import imle_gym
from imle_agents.finetune.episode import EpisodeCodebookEnv
from imle_agents.finetune.latent import (
    POINT_KEYS,
    CodebookSteeringEnv,
    LatentSteeringEnv,
    tracked_metric,
)
from imle_agents.finetune.residual import ChunkResidualEnv, ResidualEnv
from imle_agents.finetune.steered import (
    ALGORITHMS_FOR,
    CODEBOOK_METHODS,
    METHODS,
    sb3_algorithms,
)
from imle_gym.errors import InvalidInput

# DQN over a codebook: 256x256 Q-network, batch 256, Polyak target updates every step,
# exploration from 50% random indices (a uniform index is behaviour cloning) to 5%.
DQN_OPTIONS = {"learning_starts": 0, "batch_size": 256, "tau": 0.005,
               "target_update_interval": 1, "train_freq": 1, "learning_rate": 3e-4,
               "exploration_initial_eps": 0.5, "exploration_final_eps": 0.05,
               "exploration_fraction": 0.2, "policy_kwargs": {"net_arch": [256, 256]}}

# Method "episode" (one wrapper step is one whole episode, a contextual bandit): a
# warm start of this many episodes (uniform indices), this many updates per episode
# (an episode costs hundreds of env steps, an update a few ms), PPO rollouts of this
# many episodes per env (SB3's 2,048 would be the whole budget), and a replay buffer
# of this many episodes (SB3's million rows would be pickled whole at every save).
EPISODE_DEFAULTS = {"warm_start_steps": 100, "gradient_steps": 16, "ppo_n_steps": 64,
                    "buffer_size": 100_000}

# TD3's exploration: Gaussian noise of this std on its [-1, 1]-scaled actions (the
# TD3 paper's 0.1).
TD3_NOISE = 0.1


def make_env_fn(checkpoint: str, method: str, seed: int, worker: bool = False,
                **wrapper_kwargs):
    """A picklable factory: loads the agent where the env is made. ``worker``: it runs in
    a SubprocVecEnv process, which then uses one torch thread (the learner keeps its)."""

    def make():
        import torch

        from imle_agents.common.checkpoint import read_meta
        from imle_agents.common.registry import checkpoint_agent_class

        if worker:
            torch.set_num_threads(1)
        agent = checkpoint_agent_class(read_meta(checkpoint)).load(checkpoint,
                                                                              device="cpu")
        return wrap(imle_gym.make(agent.env_id, **agent.env_kwargs), agent, method,
                    **wrapper_kwargs)

    return make


def wrap(env, agent, method: str, latent_bound: float = 1.5, reward: str = "auto",
         scale: float = 0.1, ddim_steps: int = 10, n_latents: int = 32,
         codebook_seed: int = 0):
    if method == "latent":
        return LatentSteeringEnv(env, agent, latent_bound, reward, ddim_steps=ddim_steps)
    if method == "codebook":
        return CodebookSteeringEnv(env, agent, n_latents, codebook_seed, reward,
                                   ddim_steps=ddim_steps)
    if method == "episode":
        return EpisodeCodebookEnv(env, agent, n_latents, codebook_seed, reward,
                                  ddim_steps=ddim_steps)
    if method == "residual":
        return ResidualEnv(env, agent, scale)
    if method == "chunk-residual":
        return ChunkResidualEnv(env, agent, scale, reward, ddim_steps=ddim_steps)
    raise InvalidInput(f"method must be one of {METHODS}, got {method!r}")


def warm_start(model, vec_env, n_steps: int, method: str, latent_bound: float,
               seed: int) -> tuple[int, int]:
    """Fill an off-policy model's replay buffer with ``n_steps`` wrapper steps of the
    base policy (latents from N(0, I), clipped; codebook indices drawn uniformly; or a
    zero residual). Returns ``(env steps, wrapper steps)``."""
    rng = np.random.default_rng(seed)
    obs = vec_env.reset()
    env_steps = 0
    n = vec_env.num_envs
    for _ in range(max(1, n_steps // n)):
        shape = (n, *vec_env.action_space.shape)
        if method in CODEBOOK_METHODS:
            action = rng.integers(vec_env.action_space.n, size=n)
        elif method == "latent":
            action = np.clip(rng.standard_normal(shape), -latent_bound,
                             latent_bound).astype(np.float32)
        else:
            action = np.zeros(shape, np.float32)
        next_obs, reward, done, infos = vec_env.step(action)
        # SB3 rescales Box actions to [-1, 1] in its buffer for SAC/TD3.
        stored = action if method in CODEBOOK_METHODS else model.policy.scale_action(action)
        model.replay_buffer.add(obs, next_obs, stored, reward, done, infos)
        env_steps += sum(int(i.get("env_steps", 1)) for i in infos)
        obs = next_obs
    model._last_obs = obs
    return env_steps, max(1, n_steps // n) * n


def finetune(checkpoint: str | Path, out: str | Path, method: str = "latent",
             algo: str = "sac", env_steps: int = 200_000, n_envs: int = 1,
             eval_freq: int = 20_000, eval_episodes: int = 50, seed: int = 0,
             latent_bound: float = 1.5, reward: str = "auto", gamma: float | None = None,
             gradient_steps: int | None = None, warm_start_steps: int | None = None,
             scale: float = 0.1,
             n_latents: int = 32, codebook_seed: int = 0, n_step: int = 1,
             eval_deterministic: bool = True, resume: bool = False,
             progress_bar: bool = True) -> dict:
    """Fine-tune the agent in ``checkpoint`` with SB3's ``algo``; results in ``out``.

    ``eval_deterministic=False`` scores the steered agent with the RL policy's own
    sampling (SAC's Gaussian, PPO's categorical, DQN's final epsilon), which keeps the
    fresh-latent randomness behaviour cloning relies on (docs/finetune.md).

    ``gradient_steps`` (updates per wrapper step) and ``warm_start_steps`` (wrapper
    steps of the base policy put in the replay buffer first) default to 2 and 2,000,
    or for ``method="episode"``, whose wrapper step is an episode, to
    :data:`EPISODE_DEFAULTS`.

    Writes ``best.zip`` and ``last.zip`` (SteeredAgent checkpoints), ``curve.json`` and
    ``curve.png`` (test-seed score against env steps, the starting BC score as a line).
    """
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from imle_agents.common.checkpoint import read_meta
    from imle_agents.common.registry import checkpoint_agent_class
    from imle_agents.evaluation import evaluate
    from imle_agents.finetune.progress import (
        TEST_SEED,
        VALID_SEED,
        EvalEveryEnvSteps,
        save_training_state,
    )

    algorithms = sb3_algorithms()
    if algo not in algorithms:
        raise InvalidInput(f"algo must be one of {sorted(algorithms)}, got {algo!r}")
    if method not in ALGORITHMS_FOR:
        raise InvalidInput(f"method must be one of {sorted(ALGORITHMS_FOR)}, got {method!r}")
    if algo not in ALGORITHMS_FOR[method]:
        raise InvalidInput(f"--method {method} needs one of --algo "
                           f"{'/'.join(ALGORITHMS_FOR[method])}, got {algo!r} (a codebook "
                           "index is a discrete action; latents and residuals are boxes)")
    per_episode = method == "episode"
    if gradient_steps is None:
        gradient_steps = EPISODE_DEFAULTS["gradient_steps"] if per_episode else 2
    if warm_start_steps is None:
        warm_start_steps = EPISODE_DEFAULTS["warm_start_steps"] if per_episode else 2_000
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = str(checkpoint)
    agent = checkpoint_agent_class(read_meta(checkpoint)).load(checkpoint,
                                                                          device="cpu")
    kwargs = {"latent_bound": latent_bound, "reward": reward, "scale": scale,
              "n_latents": n_latents, "codebook_seed": codebook_seed}
    fns = [make_env_fn(checkpoint, method, seed + i, worker=n_envs > 1, **kwargs)
           for i in range(n_envs)]
    vec_env = DummyVecEnv(fns) if n_envs == 1 else SubprocVecEnv(fns)
    vec_env.seed(seed)
    # Env steps per wrapper step, to size SB3's total_timesteps (and with it DQN's
    # exploration schedule): a chunk, one step, or an episode (its length in the warm
    # start, else the env's time limit).
    time_limit = getattr(vec_env.get_attr("spec", [0])[0], "max_episode_steps", None)
    per_step = {"residual": 1, "episode": time_limit or 1}.get(method,
                                                             agent.config.action_horizon)
    warm_env_steps = warm_start_steps * per_step if algo in ("sac", "td3", "dqn") else 0
    if not resume and env_steps <= warm_env_steps:
        vec_env.close()
        raise InvalidInput(f"--env-steps {env_steps:,} would all go to the warm start "
                           f"({warm_start_steps:,} wrapper steps, up to {warm_env_steps:,} env "
                           "steps of the base policy): pass a larger --env-steps or a "
                           "smaller --warm-start")
    cls = algorithms[algo]
    gamma = gamma if gamma is not None else (0.99 if method == "residual" else 0.97)
    log = json.loads((out / "curve.json").read_text()) if resume and \
        (out / "curve.json").exists() else {"bc_score": None, "points": []}
    if resume and log["points"] and not (out / "last_model.zip").exists():
        raise InvalidInput(f"{out} holds evaluations but no saved model (last_model.zip) to "
                           "resume from: start the run again in a new --out folder")
    if resume and (out / "last_model.zip").exists():
        model = cls.load(out / "last_model.zip", env=vec_env, device="cpu")
        if hasattr(model, "replay_buffer") and (out / "replay_buffer.pkl").exists():
            model.load_replay_buffer(out / "replay_buffer.pkl")
        done_steps = log["points"][-1]["env_steps"] if log["points"] else 0
    else:
        options = {"gamma": gamma, "seed": seed, "device": "cpu", "verbose": 0}
        if algo in ("sac", "td3"):
            options.update(gradient_steps=gradient_steps, learning_starts=0)
        if algo in ("sac", "td3", "dqn") and n_step > 1:  # SB3's n-step returns
            options.update(n_steps=n_step)
        if algo == "dqn":  # SAC's scale of network, batch and soft target updates
            options.update(DQN_OPTIONS, gradient_steps=gradient_steps)
        if algo == "dqn" and per_episode:
            options.update(buffer_size=EPISODE_DEFAULTS["buffer_size"])
        if algo == "ppo" and per_episode:
            n = EPISODE_DEFAULTS["ppo_n_steps"]
            options.update(n_steps=n, batch_size=min(64, n * n_envs))
        if algo == "td3":  # SB3's TD3 explores with no noise unless given some
            from stable_baselines3.common.noise import NormalActionNoise

            dim = vec_env.action_space.shape[0]
            options.update(action_noise=NormalActionNoise(np.zeros(dim), TD3_NOISE * np.ones(dim)))
        dict_obs = isinstance(vec_env.observation_space, spaces.Dict)
        model = cls("MultiInputPolicy" if dict_obs else "MlpPolicy", vec_env, **options)
        done_steps = 0
        if algo in ("sac", "td3", "dqn") and warm_start_steps:
            done_steps, warm_steps = warm_start(model, vec_env, warm_start_steps, method,
                                                latent_bound, seed)
            if per_episode:
                per_step = max(1, round(done_steps / warm_steps))
    if "metric" not in log:  # a resumed run from before metrics were recorded: the score
        log["metric"] = "score" if log["points"] else \
            tracked_metric(vec_env.get_attr("metadata", [0])[0])
    if log["bc_score"] is None:
        for prefix, seed in (("bc_", TEST_SEED), ("bc_valid_", VALID_SEED)):
            bc = evaluate(agent, n_episodes=eval_episodes, seed=seed, progress_bar=False)
            log.update({prefix + key: value for key, value in bc.as_dict().items()
                        if key in POINT_KEYS})
    log["eval_deterministic"] = eval_deterministic
    callback = EvalEveryEnvSteps(agent, method, out, log, eval_freq, eval_episodes,
                                 done_steps, env_steps, kwargs, progress_bar,
                                 eval_deterministic)
    # SB3 makes an empty /tmp/SB3-<time> folder per learn() when no logger is set; its
    # records are not used here (the curve is ours), so give it one that writes nowhere.
    model.set_logger(Logger(folder=None, output_formats=[]))
    # The callback stops learn() at the env-step budget; where the wrapper steps were
    # longer than planned (episodes ending inside chunks, shorter episodes), learn again
    # for what is left.
    first = not resume
    while callback.env_steps < env_steps:
        before = callback.env_steps
        model.learn(total_timesteps=max(1, -(-(env_steps - before) // per_step)),
                    callback=callback, reset_num_timesteps=first)
        first = False
        if callback.env_steps == before:
            break
    save_training_state(model, out)
    callback.finish()
    vec_env.close()
    return log
