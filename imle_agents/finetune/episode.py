"""One latent per episode: steering as a contextual bandit on the episode's start.

:class:`CodebookSteeringEnv` lets the RL policy pick a codebook latent at every chunk,
which on a sparse-reward task leaves the critic thousands of choices per success to tell
apart. Here the pick is made once, from the first observation, and held for the whole
episode: the RL problem is a contextual bandit (one wrapper step is one episode, its
reward the episode's return), which is what the steering headroom measures with its
"best fixed index per episode" (``imle bench steering-headroom``). On tasks whose modes
are orders of doing things (UR3's two blocks) a held latent commits the generator to
one order, and which order suits a layout is visible at the start.
"""

from __future__ import annotations

from imle_agents.finetune.latent import CodebookSteeringEnv


class EpisodeCodebookEnv(CodebookSteeringEnv):
    """``env`` played one whole episode per step, holding ``codebook[k]`` throughout.

    The observation is the episode's first RL observation (what the generator
    conditions on at the start); ``step(k)`` runs chunk after chunk with the same latent
    until the episode terminates or is truncated, and returns the sum of the chunk
    rewards (``reward`` as in :class:`LatentSteeringEnv`), ``terminated=True`` (there is
    no later decision to bootstrap from), ``info["env_steps"]`` (the episode's length)
    and ``info["episode_truncated"]`` (whether the underlying env truncated it). The
    observation returned by ``step`` is the episode's last, which the bandit ignores.
    """

    def step(self, k):
        latent = self.codebook[self.checked_index(k)]
        total, steps, step_rewards = 0.0, 0, []
        while True:
            obs, reward, terminated, truncated, info = self.step_latent(latent)
            total += reward
            steps += info["env_steps"]
            step_rewards += info["step_rewards"]
            if terminated or truncated:
                break
        info = {**info, "env_steps": steps, "step_rewards": step_rewards,
                "episode_truncated": bool(truncated and not terminated)}
        return obs, float(total), True, False, info

