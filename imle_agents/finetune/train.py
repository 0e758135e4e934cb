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
from imle_agents.finetune import methods
from imle_agents.finetune.config import FinetuneConfig
from imle_agents.finetune.latent import POINT_KEYS, tracked_metric
from imle_agents.finetune.steered import sb3_algorithms
from imle_gym.errors import InvalidInput

# DQN over a codebook: 256x256 Q-network, batch 256, Polyak target updates every step,
# exploration from 50% random indices (a uniform index is behaviour cloning) to 5%.
DQN_OPTIONS = {"learning_starts": 0, "batch_size": 256, "tau": 0.005,
               "target_update_interval": 1, "train_freq": 1, "learning_rate": 3e-4,
               "exploration_initial_eps": 0.5, "exploration_final_eps": 0.05,
               "exploration_fraction": 0.2, "policy_kwargs": {"net_arch": [256, 256]}}

#: Algorithms that learn from a replay buffer (warm start, updates per wrapper step).
OFF_POLICY = ("sac", "td3", "dqn", "sac-na")

# TD3's exploration: Gaussian noise of this std on its [-1, 1]-scaled actions (the
# TD3 paper's 0.1).
TD3_NOISE = 0.1


def make_env_fn(checkpoint: str, settings: FinetuneConfig | str, seed: int,
                worker: bool = False):
    """A picklable factory: loads the agent where the env is made (``settings``: a
    FinetuneConfig or a method's name). ``worker``: it runs in a SubprocVecEnv process,
    which then uses one torch thread (the learner keeps its)."""
    if isinstance(settings, str):
        settings = FinetuneConfig(method=settings)

    def make():
        import torch

        from imle_agents.common.checkpoint import read_meta
        from imle_agents.common.registry import checkpoint_agent_class

        if worker:
            torch.set_num_threads(1)
        agent = checkpoint_agent_class(read_meta(checkpoint)).load(checkpoint, device="cpu")
        return wrap(imle_gym.make(agent.env_id, **agent.env_kwargs), agent, settings)

    return make


def wrap(env, agent, settings: FinetuneConfig | str, **kwargs):
    """``env`` as the RL problem of the settings' method (a method name and settings
    as keywords work too: ``wrap(env, agent, "codebook", n_latents=8)``)."""
    if isinstance(settings, str):
        settings = FinetuneConfig.from_kwargs({"method": settings, **kwargs})
    return methods.get(settings.method).wrap(env, agent, settings)


def sb3_network_options(config: FinetuneConfig, agent) -> dict:
    """The SB3 options of the config's networks and entropy target (SAC, TD3, DSRL-NA),
    refused by name where the algorithm has no such setting."""
    from imle_agents.finetune.dsrl import network_options

    algo, options = config.algo, {}
    custom = config.net_arch is not None or config.layer_norm
    if custom and algo not in ("sac", "td3", "sac-na"):
        raise InvalidInput(f"--net-arch and --layer-norm set SAC/TD3 networks; --algo {algo} "
                           "keeps its own (drop them, or use --algo sac)")
    if custom:
        options["policy_kwargs"] = network_options(config.net_arch, config.layer_norm)
    if config.target_entropy is not None:
        if algo not in ("sac", "sac-na"):
            raise InvalidInput(f"--target-entropy is SAC's; --algo {algo} has none")
        options["target_entropy"] = float(config.target_entropy)
    if algo == "sac-na":
        if config.n_step > 1:
            raise InvalidInput("--algo sac-na keeps executed chunks in its own replay buffer, "
                               "without SB3's n-step returns: drop --n-step")
        options["chunk_dim"] = agent.config.action_horizon * int(
            np.prod(agent.action_space.shape))
    return options


def new_model(config: FinetuneConfig, vec_env, agent):
    """The SB3 model of a resolved ``config`` (``FinetuneConfig.resolved``) learning in
    ``vec_env`` (the method's wrapper of ``agent``'s env), the frozen policy attached
    where the algorithm needs it."""
    algo, spec = config.algo, methods.get(config.method)
    options = {"gamma": config.gamma, "seed": config.seed, "device": "cpu", "verbose": 0,
               **sb3_network_options(config, agent)}
    if algo in ("sac", "td3", "sac-na"):
        options.update(gradient_steps=config.gradient_steps, learning_starts=0)
    if algo in OFF_POLICY and config.n_step > 1:  # SB3's n-step returns
        options.update(n_steps=config.n_step)
    if algo == "dqn":  # SAC's scale of network, batch and soft target updates
        options.update(DQN_OPTIONS, gradient_steps=config.gradient_steps)
    options.update(spec.sb3_options(algo, config.n_envs))
    if config.learning_rate is not None:
        options["learning_rate"] = config.learning_rate
    if algo == "td3":  # SB3's TD3 explores with no noise unless given some
        from stable_baselines3.common.noise import NormalActionNoise

        dim = vec_env.action_space.shape[0]
        options.update(action_noise=NormalActionNoise(np.zeros(dim), TD3_NOISE * np.ones(dim)))
    dict_obs = isinstance(vec_env.observation_space, spaces.Dict)
    cls = sb3_algorithms()[algo]
    return attached(cls("MultiInputPolicy" if dict_obs else "MlpPolicy", vec_env, **options),
                    agent, config)


def attached(model, agent, config: FinetuneConfig):
    """``model`` with the frozen policy attached where it needs one (DSRL-NA's critic on
    executed chunks decodes latents during its updates)."""
    if hasattr(model, "attach"):
        from imle_agents.finetune.dsrl import ChunkDecoder

        model.attach(ChunkDecoder(agent, config.latent_bound, config.ddim_steps))
    return model


def warm_start(model, vec_env, settings: FinetuneConfig) -> tuple[int, int]:
    """Fill an off-policy model's replay buffer with ``settings.warm_start_steps``
    wrapper steps of the base policy (the method's ``warm_action``: latents from
    N(0, I), uniform codebook indices, or a zero residual). Returns ``(env steps,
    wrapper steps)``."""
    spec = methods.get(settings.method)
    rng = np.random.default_rng(settings.seed)
    obs = vec_env.reset()
    env_steps = 0
    n = vec_env.num_envs
    rounds = max(1, settings.warm_start_steps // n)
    for _ in range(rounds):
        action = spec.warm_action(rng, vec_env.action_space, n, settings)
        next_obs, reward, done, infos = vec_env.step(action)
        # SB3 rescales Box actions to [-1, 1] in its buffer for SAC/TD3.
        stored = action if spec.uses_codebook else model.policy.scale_action(action)
        model.replay_buffer.add(obs, next_obs, stored, reward, done, infos)
        env_steps += sum(int(i.get("env_steps", 1)) for i in infos)
        obs = next_obs
    model._last_obs = obs
    return env_steps, rounds * n


def finetune(checkpoint: str | Path, out: str | Path, config: FinetuneConfig | None = None,
             *, resume: bool = False, progress_bar: bool = True, **settings) -> dict:
    """Fine-tune the agent in ``checkpoint`` by ``config`` (a :class:`FinetuneConfig`,
    or its fields as keywords: ``finetune(ckpt, out, method="codebook", env_steps=...)``);
    results in ``out``. ``resume`` continues the run in ``out``.

    ``eval_deterministic=False`` scores the steered agent with the RL policy's own
    sampling (SAC's Gaussian, PPO's categorical, DQN's final epsilon), which keeps the
    fresh-latent randomness behaviour cloning relies on (docs/finetune.md). The
    algorithm, discount, gradient steps and warm start default to the method's
    (:mod:`imle_agents.finetune.methods`).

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

    if config is not None and settings:
        raise InvalidInput("pass a FinetuneConfig or its settings as keywords, not both")
    config = (config or FinetuneConfig.from_kwargs(settings))
    algorithms = sb3_algorithms()
    if config.algo is not None and config.algo not in algorithms:
        raise InvalidInput(f"algo must be one of {sorted(algorithms)}, got {config.algo!r}")
    config = config.resolved()
    spec = methods.get(config.method)
    algo, n_envs, seed = config.algo, config.n_envs, config.seed
    env_steps, warm_start_steps = config.env_steps, config.warm_start_steps
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = str(checkpoint)
    agent = checkpoint_agent_class(read_meta(checkpoint)).load(checkpoint,
                                                                          device="cpu")
    sb3_network_options(config, agent)  # refused here, before any env is made
    vec_env = spec.vec_env(agent, config)
    if vec_env is None:
        fns = [make_env_fn(checkpoint, config, seed + i, worker=n_envs > 1)
               for i in range(n_envs)]
        vec_env = DummyVecEnv(fns) if n_envs == 1 else SubprocVecEnv(fns)
    vec_env.seed(seed)
    # Env steps per wrapper step, to size SB3's total_timesteps (and with it DQN's
    # exploration schedule): a chunk, one step, or an episode (its length in the warm
    # start, else the env's time limit).
    time_limit = getattr(vec_env.get_attr("spec", [0])[0], "max_episode_steps", None)
    per_step = spec.env_steps_per_step(agent, time_limit)
    warm_env_steps = warm_start_steps * per_step if algo in OFF_POLICY else 0
    if not resume and env_steps <= warm_env_steps:
        vec_env.close()
        raise InvalidInput(f"--env-steps {env_steps:,} would all go to the warm start "
                           f"({warm_start_steps:,} wrapper steps, up to {warm_env_steps:,} env "
                           "steps of the base policy): pass a larger --env-steps or a "
                           "smaller --warm-start")
    cls = algorithms[algo]
    log = json.loads((out / "curve.json").read_text()) if resume and \
        (out / "curve.json").exists() else {"bc_score": None, "points": []}
    if resume and log["points"] and not (out / "last_model.zip").exists():
        raise InvalidInput(f"{out} holds evaluations but no saved model (last_model.zip) to "
                           "resume from: start the run again in a new --out folder")
    if resume and (out / "last_model.zip").exists():
        model = attached(cls.load(out / "last_model.zip", env=vec_env, device="cpu"), agent,
                         config)
        if hasattr(model, "replay_buffer") and (out / "replay_buffer.pkl").exists():
            model.load_replay_buffer(out / "replay_buffer.pkl")
        done_steps = log["points"][-1]["env_steps"] if log["points"] else 0
    else:
        model = new_model(config, vec_env, agent)
        done_steps = 0
        if algo in OFF_POLICY and warm_start_steps:
            done_steps, warm_steps = warm_start(model, vec_env, config)
            if spec.step_length_varies:  # measured on the warm start's wrapper steps
                per_step = max(1, round(done_steps / warm_steps))
    if "metric" not in log:  # a resumed run from before metrics were recorded: the score
        log["metric"] = "score" if log["points"] else \
            tracked_metric(vec_env.get_attr("metadata", [0])[0])
    if log["bc_score"] is None:
        for prefix, seed in (("bc_", TEST_SEED), ("bc_valid_", VALID_SEED)):
            bc = evaluate(agent, n_episodes=config.eval_episodes, seed=seed,
                          progress_bar=False)
            log.update({prefix + key: value for key, value in bc.as_dict().items()
                        if key in POINT_KEYS})
    log["eval_deterministic"] = config.eval_deterministic
    callback = EvalEveryEnvSteps(agent, config, out, log, done_steps, progress_bar)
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
