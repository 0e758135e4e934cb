"""``codebook``: DQN/PPO choose one of ``--n-latents`` fixed prior latents per chunk, so
the generator never leaves its training support."""

from __future__ import annotations

from imle_agents.finetune.latent import CodebookSteeringEnv
from imle_agents.finetune.methods import Method, codebook_index, register, stacked


class CodebookMethod(Method):
    def wrap(self, env, agent, settings):
        return CodebookSteeringEnv(env, agent, settings.n_latents, settings.codebook_seed,
                                   settings.reward, ddim_steps=settings.ddim_steps)

    def plan(self, steered, envs, need, deterministic):
        action, _ = steered.model.predict(stacked([envs[i].runner.observation() for i in need]),
                                          deterministic=deterministic)
        return [envs[i].runner.actions(steered.codebook[codebook_index(action[j])])
                for j, i in enumerate(need)]


register(CodebookMethod(
    "codebook", "DQN/PPO choose one of --n-latents fixed prior latents per chunk",
    ("dqn", "ppo"), uses_codebook=True))
