"""Residual RL (the Policy Decorator / ResiP idea): the trained agent acts, and an RL
policy adds a small, bounded correction to its actions.

- :class:`ResidualEnv`: one wrapper step is one env step; the base action comes from
  the agent's ``predict`` (its own chunking and re-planning).
- :class:`ChunkResidualEnv`: one wrapper step is one chunk of ``T_a`` env steps, as in
  latent steering; the RL policy sees the base chunk (the generator's output for the
  zero latent) and corrects all of it at once, so it decides ``T_a`` times less often.

The RL action is in [-1, 1] per dimension and moves a base action by at most ``scale``
times the action space's half-range; the RL observation holds the base action(s),
normalised to [-1, 1], beside what the agent observes (normalised by its statistics).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from imle_agents.finetune.latent import (
    ChunkReward,
    ChunkRunner,
    check_spaces,
    checked_rl_action,
    execute_chunk,
    frozen_policy,
    resolve_reward,
)
from imle_gym.errors import InvalidInput


def half_range(low: np.ndarray, high: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(high - low), (high - low) / 2, 1.0)


def corrected(base: np.ndarray, residual: np.ndarray, scale: float, low: np.ndarray,
              high: np.ndarray) -> np.ndarray:
    """``base`` (an action or a chunk of them) moved by at most ``scale`` x the
    half-range per dimension, kept in [low, high]."""
    step = scale * np.clip(residual, -1, 1) * half_range(low, high)
    return np.clip(base + step, low, high).astype(np.float32)


def normalised_actions(actions: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Actions mapped to [-1, 1] by the action space's bounds (the RL observation's view)."""
    centre = np.where(np.isfinite(high + low), (high + low) / 2, 0.0)
    return ((actions - centre) / half_range(low, high)).astype(np.float32)


class BaseActor:
    """The frozen agent acting on one rollout (its own context: history and plan)."""

    def __init__(self, agent) -> None:
        frozen_policy(agent)  # refuses an untrained agent
        self.agent = agent
        self.state = agent.new_context(1, deterministic=True)  # never the agent's own
        self.low, self.high = agent.action_space.low, agent.action_space.high
        policy = agent.ema.averaged
        self.vector_keys = policy.vector_keys
        self.norms = {k: policy.obs_normalizers[k] for k in policy.vector_keys}
        self.is_dict = isinstance(agent.observation_space, spaces.Dict)

    def act(self, obs, episode_start: bool) -> np.ndarray:
        action, self.state = self.agent.predict(obs, state=self.state, deterministic=True,
                                                episode_start=np.array([episode_start]))
        return action

    def corrected(self, base: np.ndarray, residual: np.ndarray, scale: float) -> np.ndarray:
        """The executed action: ``base`` moved by at most ``scale`` x the half-range."""
        return corrected(base, residual, scale, self.low, self.high)

    @torch.no_grad()
    def observation(self, obs, base: np.ndarray):
        """The RL observation of one env, or of a batch (leading axis on every part)."""
        base_n = normalised_actions(base, self.low, self.high)
        if not self.is_dict:
            x = self.norms["obs"].normalize(torch.as_tensor(np.asarray(obs)).float()).numpy()
            return np.concatenate([x.astype(np.float32), base_n], axis=-1)
        out = {k: np.asarray(v) for k, v in obs.items()}
        for k in self.vector_keys:
            out[k] = self.norms[k].normalize(torch.as_tensor(out[k]).float()).numpy()
        out["base_action"] = base_n
        return out


class ResidualEnv(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """``env`` where ``agent`` acts and the RL action is a bounded residual on top.

    :param scale: the largest correction, as a fraction of the action half-range.
    """

    def __init__(self, env: gym.Env, agent, scale: float = 0.1) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, agent=agent, scale=scale)
        gym.Wrapper.__init__(self, env)
        check_spaces(env, agent)
        if not 0 < scale <= 1:
            raise InvalidInput(f"scale must be in (0, 1], got {scale}")
        self.base, self.scale = BaseActor(agent), scale
        act_dim = int(agent.action_space.shape[0])
        self.action_space = spaces.Box(-1.0, 1.0, (act_dim,), np.float32)
        if isinstance(agent.observation_space, spaces.Dict):
            parts = dict(agent.observation_space.spaces)
            for k in self.base.vector_keys:
                parts[k] = spaces.Box(-np.inf, np.inf, parts[k].shape, np.float32)
            parts["base_action"] = spaces.Box(-np.inf, np.inf, (act_dim,), np.float32)
            self.observation_space = spaces.Dict(parts)
        else:
            dim = int(agent.observation_space.shape[0]) + act_dim
            self.observation_space = spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        self._obs, self._base = None, None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs, self._base = obs, self.base.act(obs, episode_start=True)
        return self.base.observation(obs, self._base), info

    def step(self, residual):
        residual = checked_rl_action(residual, self.action_space, "residual",
                                     "one action's values")
        action = self.base.corrected(self._base, residual, self.scale)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._obs = obs
        self._base = self.base.act(obs, episode_start=False)
        info = {**info, "executed_action": action}
        return self.base.observation(obs, self._base), reward, terminated, truncated, info


class ChunkResidualEnv(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """``env`` where ``agent``'s chunk for the zero latent is executed with a bounded
    residual on each of its ``T_a`` actions; one wrapper step is one chunk.

    :param scale: the largest correction, as a fraction of the action half-range.
    :param reward: as :class:`~imle_agents.finetune.LatentSteeringEnv`'s.

    The RL observation: the normalised observation window (key ``vector`` beside the
    stacked images when there are images) and ``base_chunk``, the ``T_a`` base actions
    in [-1, 1], flattened (for a Box observation, concatenated after the window).
    ``info["executed_actions"]`` holds the corrected actions that were executed.
    """

    def __init__(self, env: gym.Env, agent, scale: float = 0.1, reward: str = "auto",
                 progress_scale: float = 10.0, ddim_steps: int = 10) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, agent=agent, scale=scale,
                                                 reward=reward, progress_scale=progress_scale,
                                                 ddim_steps=ddim_steps)
        gym.Wrapper.__init__(self, env)
        check_spaces(env, agent)
        if not 0 < scale <= 1:
            raise InvalidInput(f"scale must be in (0, 1], got {scale}")
        self.runner = ChunkRunner(agent, ddim_steps)
        self.reward, self.scale = ChunkReward(resolve_reward(reward, env), progress_scale), scale
        self.low, self.high = agent.action_space.low, agent.action_space.high
        size = self.runner.t_a * int(agent.action_space.shape[0])
        self.action_space = spaces.Box(-1.0, 1.0, (size,), np.float32)
        self.observation_space = chunk_residual_space(self.runner.observation_space, size)
        self._base = None

    def base_observation(self):
        """The next base chunk and the RL observation of it."""
        self._base, obs = base_chunk_and_observation(self.runner, self.low, self.high)
        return obs

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.runner.start(obs)
        self.reward.reset()
        return self.base_observation(), info

    def step(self, residual):
        residual = checked_rl_action(residual, self.action_space, "residual",
                                     "T_a * action_dim values")
        actions = corrected(self._base, residual.reshape(self._base.shape), self.scale,
                            self.low, self.high)
        rewards, terminated, truncated, info = execute_chunk(self.env, self.runner, actions)
        info["executed_actions"] = actions[:len(rewards)]
        return self.base_observation(), self.reward(rewards), terminated, truncated, info


def chunk_residual_space(window_space: spaces.Space, size: int) -> spaces.Space:
    base = spaces.Box(-np.inf, np.inf, (size,), np.float32)
    if isinstance(window_space, spaces.Dict):
        return spaces.Dict({**window_space.spaces, "base_chunk": base})
    return spaces.Box(-np.inf, np.inf, (window_space.shape[0] + size,), np.float32)


def base_chunk_and_observation(runner: ChunkRunner, low: np.ndarray, high: np.ndarray):
    """The zero latent's executed chunk for ``runner``'s window, and the chunk-residual
    RL observation of it (the wrapper and ``SteeredAgent`` both act from these)."""
    base = runner.actions(np.zeros(runner.chunk_shape, np.float32))
    return base, chunk_residual_observation(runner.observation(),
                                            normalised_actions(base, low, high))


def chunk_residual_observation(window_obs, base_n: np.ndarray):
    if isinstance(window_obs, dict):
        return {**window_obs, "base_chunk": base_n.ravel()}
    return np.concatenate([window_obs, base_n.ravel()])
