"""``episode``: one codebook latent chosen from an episode's first observation and held
to its end; one wrapper step is a whole episode (a contextual bandit)."""

from __future__ import annotations

from imle_agents.finetune.episode import EpisodeCodebookEnv
from imle_agents.finetune.methods import Method, codebook_index, register, stacked

# A warm start of this many episodes (uniform indices), this many updates per episode
# (an episode costs hundreds of env steps, an update a few ms), PPO rollouts of this
# many episodes per env (SB3's 2,048 would be the whole budget), and a replay buffer of
# this many episodes (SB3's million rows would be pickled whole at every save).
DEFAULTS = {"warm_start_steps": 100, "gradient_steps": 16}
PPO_N_STEPS, BUFFER_SIZE = 64, 100_000


class EpisodeMethod(Method):
    def wrap(self, env, agent, settings):
        return EpisodeCodebookEnv(env, agent, settings.n_latents, settings.codebook_seed,
                                  settings.reward, ddim_steps=settings.ddim_steps)

    def env_steps_per_step(self, agent, time_limit):
        return time_limit or 1  # refined from the warm start's episodes

    def sb3_options(self, algo, n_envs):
        if algo == "dqn":
            return {"buffer_size": BUFFER_SIZE}
        if algo == "ppo":
            return {"n_steps": PPO_N_STEPS, "batch_size": min(64, PPO_N_STEPS * n_envs)}
        return {}

    def plan(self, steered, envs, need, deterministic):
        """A latent is chosen at an episode's first plan, then held."""
        fresh = [i for i in need if envs[i].latent is None]
        if fresh:
            action, _ = steered.model.predict(
                stacked([envs[i].runner.observation() for i in fresh]),
                deterministic=deterministic)
            for j, i in enumerate(fresh):
                envs[i].latent = steered.codebook[codebook_index(action[j])]
        return [envs[i].runner.actions(envs[i].latent) for i in need]


register(EpisodeMethod(
    "episode", "one of the codebook's latents per episode, from its first observation",
    ("dqn", "ppo"), uses_codebook=True, step_length_varies=True, defaults=DEFAULTS))
