"""``residual``: a bounded correction (``--scale`` x half-range) on each of the agent's
actions, decided at every env step from the observation and the base action. Trained
over a vector of ``--n-envs`` envs with the agent batched across them
(:class:`~imle_agents.finetune.batched.BatchedResidualVecEnv`, the ResiP recipe)."""

from __future__ import annotations

import numpy as np

from imle_agents.finetune.methods import Method, register, stacked
from imle_agents.finetune.residual import ResidualEnv


class ResidualMethod(Method):
    def wrap(self, env, agent, settings):
        return ResidualEnv(env, agent, settings.scale)

    def vec_env(self, agent, settings):
        from stable_baselines3.common.vec_env import DummyVecEnv

        import imle_gym
        from imle_agents.finetune.batched import BatchedResidualVecEnv

        def make():
            return imle_gym.make(agent.env_id, **agent.env_kwargs)

        return BatchedResidualVecEnv(DummyVecEnv([make] * settings.n_envs), agent,
                                     settings.scale)

    def step_actions(self, steered, ctx, obs, batch, starts, deterministic):
        base, ctx["base"] = steered.agent.predict(batch, state=ctx["base"],
                                                  episode_start=starts, deterministic=True)
        actor = steered.actor
        rl_obs = [actor.observation(o, b) for o, b in zip(obs, base)]
        residual, _ = steered.model.predict(stacked(rl_obs), deterministic=deterministic)
        return np.stack([actor.corrected(b, r, steered.scale) for b, r in zip(base, residual)])


register(ResidualMethod(
    "residual", "a correction on each action", ("sac", "td3", "ppo"), gamma=0.99,
    per_env_step=True))
