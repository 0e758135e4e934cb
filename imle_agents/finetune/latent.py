"""Latent steering (DSRL's idea, for a one-step generator): keep the trained policy
frozen and let an RL algorithm choose its latent ``z``.

One wrapper step is one action chunk: the policy turns the current observation window
and ``z`` into a chunk, whose first ``T_a`` actions are executed as one macro-action. So
SB3's ``total_timesteps`` counts chunks, and env steps are ``T_a`` times more (fewer at
the end of an episode); ``info["env_steps"]`` says how many each wrapper step took.
"""

from __future__ import annotations

import copy
from collections import deque

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from imle_agents.common.context import executed_part
from imle_agents.common.observations import internal_spaces
from imle_agents.common.policy import BOX_KEY, ChunkPolicy
from imle_gym.errors import InvalidInput

REWARDS = ("auto", "sum", "progress", "delta", "events")

#: What ``reward="auto"`` becomes for an env's ``metadata["reward_kind"]``. "level": the
#: step reward measures the state and is paid again every step (Push-T's coverage), so
#: the gain in its best value is what an episode's score counts; "events": each event is
#: paid once (UR3's goals, Kitchen's tasks, robomimic's success), so the sum counts them
#: all, where "progress" would pay for the first goal only. Envs that say neither: "sum".
AUTO_REWARD = {"level": "progress", "events": "events"}


def reward_kind(env: gym.Env) -> str | None:
    """The env's ``metadata["reward_kind"]`` ("level" or "events"; None if it says none)."""
    return env.unwrapped.metadata.get("reward_kind")


def resolve_reward(reward: str, env: gym.Env) -> str:
    """``reward`` as it is, or for ``"auto"`` the kind that suits ``env`` (AUTO_REWARD)."""
    if reward not in REWARDS:
        raise InvalidInput(f"reward must be one of {REWARDS}, got {reward!r}")
    return AUTO_REWARD.get(reward_kind(env), "sum") if reward == "auto" else reward


#: What each evaluation records (and ``bc_<key>`` for the behaviour-cloning start).
POINT_KEYS = ("score", "success_rate", "mean_return")


def tracked_metric(metadata: dict) -> str:
    """What a run ranks its evaluations by, from the env's ``metadata``: the mean return
    where each event's reward is paid once (``reward_kind`` "events": UR3's goals per
    episode, Kitchen's tasks, robomimic's success rate), else the score (the maximum
    reward, Push-T's coverage). It is what ``reward="auto"`` pays for, divided by 10."""
    return "mean_return" if metadata.get("reward_kind") == "events" else "score"


def metric_of(log: dict) -> str:
    return log.get("metric", "score")  # runs from before the metric was recorded: score


def latent_codebook(n_latents: int, size: int, seed: int = 0) -> np.ndarray:
    """``n_latents`` fixed draws from the generator's prior N(0, I), (n_latents, size)."""
    if n_latents < 2:
        raise InvalidInput(f"a codebook needs at least 2 latents, got {n_latents}")
    return np.random.default_rng(seed).standard_normal((n_latents, size)).astype(np.float32)


def frozen_policy(agent, ddim_steps: int = 10) -> ChunkPolicy:
    """The agent's EMA policy as a frozen CPU copy whose output is a function of ``z``:
    DDPM's stochastic chain becomes DDIM with ``ddim_steps`` (deterministic)."""
    if not agent.policy.fitted:
        raise InvalidInput(f"this {type(agent).__name__} is untrained: train it (learn) or "
                           "load a checkpoint before fine-tuning")
    policy = copy.deepcopy(agent.ema.averaged).cpu().eval().requires_grad_(False)
    policy.sampler = policy.sampler.deterministic(ddim_steps)
    return policy


def check_spaces(env: gym.Env, agent) -> None:
    if env.observation_space != agent.observation_space or \
            env.action_space != agent.action_space:
        raise InvalidInput(
            f"the env's spaces ({env.observation_space}, {env.action_space}) differ from the "
            f"agent's ({agent.observation_space}, {agent.action_space}): fine-tune in the env "
            f"the agent was trained for ({agent.env_id})")


class ChunkRunner:
    """The frozen policy's view of one rollout: the observation window, what the RL
    algorithm observes, and the chunk for a latent."""

    def __init__(self, agent, ddim_steps: int = 10, policy: ChunkPolicy | None = None) -> None:
        self.policy = policy if policy is not None else frozen_policy(agent, ddim_steps)
        cfg = agent.config
        self.t_o, self.t_a = cfg.obs_horizon, cfg.action_horizon
        self.chunk_shape = self.policy.chunk_shape
        self.spaces = internal_spaces(agent.observation_space)
        self.is_dict = isinstance(agent.observation_space, spaces.Dict)
        self.low, self.high = agent.action_space.low, agent.action_space.high
        self.history: deque = deque(maxlen=self.t_o)
        vec = sum(int(np.prod(self.spaces[k].shape)) for k in self.policy.vector_keys)
        if not self.policy.image_keys:
            self.observation_space = spaces.Box(-np.inf, np.inf, (self.t_o * vec,), np.float32)
        else:  # images stacked on channels, vectors normalised and flattened
            parts = {k: spaces.Box(0, 255, (*self.spaces[k].shape[:2],
                                            self.spaces[k].shape[2] * self.t_o), np.uint8)
                     for k in self.policy.image_keys}
            if vec:
                parts["vector"] = spaces.Box(-np.inf, np.inf, (self.t_o * vec,), np.float32)
            self.observation_space = spaces.Dict(parts)

    def start(self, obs) -> None:
        self.history.clear()
        self.history.extend([self._keyed(obs)] * self.t_o)

    def push(self, obs) -> None:
        self.history.append(self._keyed(obs))

    def _keyed(self, obs) -> dict[str, np.ndarray]:
        return {k: np.asarray(obs[k]) for k in self.spaces} if self.is_dict else \
            {BOX_KEY: np.asarray(obs)}

    def window(self) -> dict[str, torch.Tensor]:
        return {k: torch.as_tensor(np.stack([h[k] for h in self.history]))[None]
                for k in self.spaces}

    @torch.no_grad()
    def observation(self):
        """What the RL algorithm sees: the window as the generator conditions on it."""
        window = self.window()
        vectors = [self.policy.obs_normalizers[k].normalize(window[k].float()).flatten()
                   for k in self.policy.vector_keys]
        flat = torch.cat(vectors).numpy().astype(np.float32) if vectors else None
        if not self.policy.image_keys:
            return flat
        out = {k: np.concatenate([h[k] for h in self.history], axis=-1)
               for k in self.policy.image_keys}
        if flat is not None:
            out["vector"] = flat
        return out

    @torch.no_grad()
    def actions(self, z: np.ndarray) -> np.ndarray:
        """The ``T_a`` actions to execute for latent ``z`` (flat or (T_p, A))."""
        z = torch.as_tensor(np.asarray(z, np.float32).reshape(1, *self.chunk_shape))
        chunk = self.policy(self.window(), z)[0].numpy()
        return executed_part(chunk, self.t_o, self.t_a, self.low, self.high)

    @torch.no_grad()
    def chunk_feature(self, actions: np.ndarray) -> np.ndarray:
        """Executed actions (T_a, A) as a critic on chunks takes them: normalised to the
        policy's [-1, 1] action range, flat (DSRL-NA, :mod:`imle_agents.finetune.dsrl`)."""
        normalised = self.policy.action_normalizer.normalize(torch.as_tensor(actions))
        return normalised.numpy().astype(np.float32).reshape(-1)


class ChunkReward:
    """The reward of one macro-step from its executed steps' rewards (see
    :class:`LatentSteeringEnv`'s ``reward``); call :meth:`reset` at each episode start."""

    def __init__(self, kind: str, scale: float = 10.0) -> None:
        if kind not in REWARDS or kind == "auto":
            raise InvalidInput(f"reward must be one of {REWARDS[1:]} (resolve 'auto' with "
                               f"resolve_reward first), got {kind!r}")
        self.kind, self.scale = kind, scale
        self.reset()

    def reset(self) -> None:
        self.best = self.last = 0.0

    def __call__(self, rewards: list[float]) -> float:
        best = max(self.best, *rewards)
        if self.kind == "sum":
            reward = float(sum(rewards))
        elif self.kind == "events":
            reward = self.scale * float(sum(rewards))
        elif self.kind == "progress":
            reward = self.scale * (best - self.best)
        else:
            reward = self.scale * (rewards[-1] - self.last)
        self.best, self.last = best, rewards[-1]
        return reward


def checked_rl_action(value, space: spaces.Box, what: str, layout: str) -> np.ndarray:
    """The RL policy's action as float32, refused by name when its shape is not
    ``space``'s (``layout`` says what the values are) or it holds NaN or inf."""
    value = np.asarray(value, dtype=np.float32)
    if value.shape != space.shape:
        raise InvalidInput(f"{what} has shape {value.shape}; this wrapper takes "
                           f"{space.shape} ({layout})")
    if not np.all(np.isfinite(value)):
        raise InvalidInput(f"the {what} holds NaN or infinite values: check the RL "
                           "policy's output (a diverged critic or actor)")
    return value


def execute_chunk(env: gym.Env, runner: ChunkRunner, actions: np.ndarray):
    """Step ``env`` through ``actions`` (pushing each observation into ``runner``),
    stopping at a termination or truncation: ``(rewards, terminated, truncated, info)``."""
    rewards, terminated, truncated, info = [], False, False, {}
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        runner.push(obs)
        rewards.append(float(reward))
        if terminated or truncated:
            break
    return rewards, terminated, truncated, {**info, "step_rewards": rewards,
                                            "env_steps": len(rewards)}


class LatentSteeringEnv(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """``env`` driven by ``agent``'s frozen policy; the action is the policy's latent.

    :param env: the env the agent was trained for (same spaces).
    :param agent: a trained agent of this package (IMLE, Flow; Diffusion via DDIM).
    :param latent_bound: the action space is ``Box(-b, b, (T_p * A,))`` (DSRL: 1.5).
    :param reward: ``"auto"``: the kind the env's ``metadata["reward_kind"]`` asks for
        (:data:`AUTO_REWARD`); ``"sum"``: the chunk's summed step rewards; ``"events"``:
        ``progress_scale`` times that sum; ``"progress"``:
        ``progress_scale`` times the gain in the episode's best step reward, so an
        episode's return is its score (the maximum reward) times the scale;
        ``"delta"``: ``progress_scale`` times the change of the step reward over the
        chunk (its last step's reward minus the one before the chunk), which telescopes
        to the episode's final reward and, unlike "progress", depends on the state
        alone (the best reward so far is not in the observation).
    :param ddim_steps: denoising steps when ``agent`` is a DDPM Diffusion agent.

    ``info["step_rewards"]`` holds the executed steps' rewards, ``info["env_steps"]``
    their number and ``info["chunk"]`` the planned ``T_a`` actions, normalised and flat
    (what DSRL-NA's critic on chunks learns from); a termination or truncation inside the
    chunk ends the step there.
    """

    def __init__(self, env: gym.Env, agent, latent_bound: float = 1.5, reward: str = "auto",
                 progress_scale: float = 10.0, ddim_steps: int = 10) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, agent=agent, latent_bound=latent_bound,
                                                 reward=reward, progress_scale=progress_scale,
                                                 ddim_steps=ddim_steps)
        gym.Wrapper.__init__(self, env)
        check_spaces(env, agent)
        self.reward = ChunkReward(resolve_reward(reward, env), progress_scale)
        if not latent_bound > 0:
            raise InvalidInput(f"latent_bound must be positive, got {latent_bound}")
        self.runner = ChunkRunner(agent, ddim_steps)
        self.latent_bound = latent_bound
        size = int(np.prod(self.runner.chunk_shape))
        self.action_space = spaces.Box(-latent_bound, latent_bound, (size,), np.float32)
        self.observation_space = self.runner.observation_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.runner.start(obs)
        self.reward.reset()
        return self.runner.observation(), info

    def step(self, z):
        z = checked_rl_action(z, self.action_space, "latent", "T_p * action_dim values")
        return self.step_latent(np.clip(z, -self.latent_bound, self.latent_bound))

    def step_latent(self, z: np.ndarray):
        """A step with the latent ``z`` as it is (no bound, no shape check): the first
        ``T_a`` actions of its chunk."""
        actions = self.runner.actions(z)
        rewards, terminated, truncated, info = execute_chunk(self.env, self.runner, actions)
        info["chunk"] = self.runner.chunk_feature(actions)
        return (self.runner.observation(), self.reward(rewards), terminated, truncated,
                info)


class CodebookSteeringEnv(LatentSteeringEnv):
    """Latent steering over a discrete codebook: the action ``k`` picks the fixed latent
    ``codebook[k]``, one of ``n_latents`` draws from the generator's prior N(0, I).

    Every chunk the RL policy can choose is one the frozen generator makes for an
    in-distribution latent, so steering cannot push it off its training support (where
    the continuous latent of SAC drifts to the bound); a uniform choice is behaviour
    cloning itself. The action set depends on the observation, ``G(obs, z_k)``, which
    is what AQuaDem (Dadashi et al., 2022) builds from demonstrations and IMLE's
    mode-keeping generator gives for free. Discrete actions: SB3's DQN or PPO.
    Staying in distribution is not enough by itself: on Can, greedy choice by an early
    Q-function lowered success from 84% to 46% (docs/finetune.md).
    """

    def __init__(self, env: gym.Env, agent, n_latents: int = 32, codebook_seed: int = 0,
                 reward: str = "auto", progress_scale: float = 10.0,
                 ddim_steps: int = 10) -> None:
        gym.utils.RecordConstructorArgs.__init__(  # first: the parent's record is not this
            self, agent=agent, n_latents=n_latents, codebook_seed=codebook_seed,
            reward=reward, progress_scale=progress_scale, ddim_steps=ddim_steps)
        super().__init__(env, agent, latent_bound=np.inf, reward=reward,
                         progress_scale=progress_scale, ddim_steps=ddim_steps)
        self.codebook = latent_codebook(n_latents, int(np.prod(self.runner.chunk_shape)),
                                        codebook_seed)
        self.action_space = spaces.Discrete(n_latents)

    def step(self, k):
        return self.step_latent(self.codebook[self.checked_index(k)])

    def checked_index(self, k) -> int:
        """``k`` as an int, refused by name when it is not an index of the codebook."""
        k = int(np.asarray(k).reshape(-1)[0]) if np.ndim(k) else int(k)
        if not 0 <= k < len(self.codebook):
            raise InvalidInput(f"codebook index {k} is outside 0..{len(self.codebook) - 1}")
        return k
