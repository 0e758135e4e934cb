"""Residual RL (the Policy Decorator / ResiP idea): the trained agent acts, and an RL
policy adds a small, bounded correction to each of its actions.

One wrapper step is one env step. The RL action is in [-1, 1] per dimension and moves
the base action by at most ``scale`` times the action space's half-range; the RL
observation is the env's observation (normalised by the agent's statistics) with the
base action (normalised) beside it.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from imle_agents.finetune.latent import check_spaces, frozen_policy
from imle_gym.errors import InvalidInput


class BaseActor:
    """The frozen agent acting on one rollout (its own context: history and plan)."""

    def __init__(self, agent) -> None:
        frozen_policy(agent)  # refuses an untrained agent
        self.agent = agent
        self.state = agent.new_context(1, deterministic=True)  # never the agent's own
        self.low, self.high = agent.action_space.low, agent.action_space.high
        self.half = np.where(np.isfinite(self.high - self.low), (self.high - self.low) / 2, 1.0)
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
        step = scale * np.clip(residual, -1, 1) * self.half
        return np.clip(base + step, self.low, self.high).astype(np.float32)

    @torch.no_grad()
    def observation(self, obs, base: np.ndarray):
        centre = (self.low + self.high) / 2
        base_n = ((base - centre) / self.half).astype(np.float32)
        if not self.is_dict:
            x = self.norms["obs"].normalize(torch.as_tensor(np.asarray(obs)).float()).numpy()
            return np.concatenate([x.astype(np.float32), base_n])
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
        residual = np.asarray(residual, dtype=np.float32)
        if residual.shape != self.action_space.shape:
            raise InvalidInput(f"residual has shape {residual.shape}; this wrapper takes "
                               f"{self.action_space.shape}")
        action = self.base.corrected(self._base, residual, self.scale)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._obs = obs
        self._base = self.base.act(obs, episode_start=False)
        info = {**info, "executed_action": action}
        return self.base.observation(obs, self._base), reward, terminated, truncated, info
