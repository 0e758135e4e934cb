"""``chunk-residual``: a bounded correction on each chunk of the zero latent, decided
once per chunk."""

from __future__ import annotations

from imle_agents.finetune.methods import Method, register, stacked
from imle_agents.finetune.residual import (
    ChunkResidualEnv,
    base_chunk_and_observation,
    corrected,
)


class ChunkResidualMethod(Method):
    def wrap(self, env, agent, settings):
        return ChunkResidualEnv(env, agent, settings.scale, settings.reward,
                                ddim_steps=settings.ddim_steps)

    def plan(self, steered, envs, need, deterministic):
        low, high = steered.action_space.low, steered.action_space.high
        base, rl_obs = zip(*(base_chunk_and_observation(envs[i].runner, low, high)
                             for i in need))
        action, _ = steered.model.predict(stacked(list(rl_obs)), deterministic=deterministic)
        return [corrected(b, action[j].reshape(b.shape), steered.scale, low, high)
                for j, b in enumerate(base)]


register(ChunkResidualMethod(
    "chunk-residual", "a correction on each chunk", ("sac", "td3", "ppo")))
