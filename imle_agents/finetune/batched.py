"""Residual RL over many envs at once (the ResiP recipe): :class:`BatchedResidualVecEnv`
steps a vector of raw envs, computes the frozen agent's actions for all of them in one
batched ``predict`` (one generator pass per re-plan for every env whose chunk ran out),
and takes a per-step residual for each from the RL model, which SB3's PPO (or SAC)
learns over the whole vector.

With one ``ResidualEnv`` per env, every env runs its own agent (its own process with
``SubprocVecEnv``), so the base policy costs one forward pass per env per re-plan and
the vector's processes compete for the cores; here it is one pass for the batch.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from imle_agents.finetune.residual import BaseActor, corrected
from imle_gym.errors import InvalidInput


class BatchedResidualVecEnv(VecEnvWrapper):
    """``venv`` (raw envs of the agent's env) where ``agent`` acts in every env and the
    RL action is each env's bounded residual (as :class:`ResidualEnv`, batched).

    The RL observation is :class:`ResidualEnv`'s: the agent's observation normalised by
    its statistics, beside the base action normalised to [-1, 1]. An episode's
    ``terminal_observation`` (SB3's, for bootstrapping at truncation) carries the base
    action of the step before it.
    """

    def __init__(self, venv: VecEnv, agent, scale: float = 0.1) -> None:
        if not 0 < scale <= 1:
            raise InvalidInput(f"scale must be in (0, 1], got {scale}")
        if venv.observation_space != agent.observation_space or \
                venv.action_space != agent.action_space:
            raise InvalidInput(f"the envs' spaces {venv.observation_space}, "
                               f"{venv.action_space} are not the agent's")
        self.agent, self.scale = agent, scale
        self.actor = BaseActor(agent)  # refuses an untrained agent; normalisers, bounds
        act_dim = int(agent.action_space.shape[0])
        residual = spaces.Box(-1.0, 1.0, (act_dim,), np.float32)
        if isinstance(agent.observation_space, spaces.Dict):
            parts = dict(agent.observation_space.spaces)
            for k in self.actor.vector_keys:
                parts[k] = spaces.Box(-np.inf, np.inf, parts[k].shape, np.float32)
            parts["base_action"] = spaces.Box(-np.inf, np.inf, (act_dim,), np.float32)
            observation_space = spaces.Dict(parts)
        else:
            dim = int(agent.observation_space.shape[0]) + act_dim
            observation_space = spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        super().__init__(venv, observation_space=observation_space, action_space=residual)
        self.context = agent.new_context(venv.num_envs, deterministic=True)
        self._base: np.ndarray | None = None
        self._actions: np.ndarray | None = None

    def _base_actions(self, obs, starts: np.ndarray) -> np.ndarray:
        actions, self.context = self.agent.predict(obs, state=self.context,
                                                   episode_start=starts, deterministic=True)
        return actions

    def rl_observation(self, obs, base: np.ndarray):
        """RL observations of a batch (``obs`` as the VecEnv gives it)."""
        return self.actor.observation(obs, base)

    def reset(self):
        obs = self.venv.reset()
        self._base = self._base_actions(obs, np.ones(self.num_envs, bool))
        return self.rl_observation(obs, self._base)

    def step_async(self, actions: np.ndarray) -> None:
        residual = np.asarray(actions, np.float32).reshape(self.num_envs, -1)
        if not np.all(np.isfinite(residual)):
            raise InvalidInput("the residual holds NaN or inf")
        self._actions = corrected(self._base, residual, self.scale, self.actor.low,
                                  self.actor.high)
        self.venv.step_async(self._actions)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        previous = self._base
        for i in np.flatnonzero(dones):  # SB3 reset env i already: obs[i] begins anew
            final = infos[i].get("terminal_observation")
            if final is not None:
                batch = ({k: v[None] for k, v in final.items()} if isinstance(final, dict)
                         else np.asarray(final)[None])
                rl = self.rl_observation(batch, previous[i:i + 1])
                infos[i]["terminal_observation"] = ({k: v[0] for k, v in rl.items()}
                                                    if isinstance(rl, dict) else rl[0])
        for i, info in enumerate(infos):
            info["executed_action"] = self._actions[i]
        self._base = self._base_actions(obs, np.asarray(dones, bool))
        return self.rl_observation(obs, self._base), rewards, dones, infos
