"""``latent``: SAC/TD3/PPO choose each chunk's latent (DSRL's noise-space steering)."""

from __future__ import annotations

import numpy as np

from imle_agents.finetune.latent import LatentSteeringEnv
from imle_agents.finetune.methods import Method, register, stacked


class LatentMethod(Method):
    def wrap(self, env, agent, settings):
        return LatentSteeringEnv(env, agent, settings.latent_bound, settings.reward,
                                 ddim_steps=settings.ddim_steps)

    def warm_action(self, rng, space, n, settings):
        """Latents from the prior N(0, I), clipped to the bound."""
        return np.clip(rng.standard_normal((n, *space.shape)), -settings.latent_bound,
                       settings.latent_bound).astype(np.float32)

    def plan(self, steered, envs, need, deterministic):
        action, _ = steered.model.predict(stacked([envs[i].runner.observation() for i in need]),
                                          deterministic=deterministic)
        bound = steered.latent_bound
        return [envs[i].runner.actions(np.clip(action[j], -bound, bound))
                for j, i in enumerate(need)]


register(LatentMethod(
    "latent", "SAC/TD3/PPO choose each chunk's latent (sac-na: DSRL-NA's critic on chunks)",
    ("sac", "td3", "ppo", "sac-na")))
