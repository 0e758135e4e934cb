"""RL fine-tuning of a trained agent through Stable-Baselines3 (extra ``rl``).

- :class:`LatentSteeringEnv`: the frozen policy's latent is the RL action (DSRL's idea;
  one step is one chunk);
- :class:`CodebookSteeringEnv`: the RL action picks one of a fixed set of prior
  latents (discrete; DQN or PPO), so the generator never leaves its training support;
- :class:`EpisodeCodebookEnv`: one such latent picked at an episode's start and held to
  its end (a contextual bandit; one step is one episode);
- :class:`ResidualEnv`: a bounded residual on each of the agent's actions, decided per
  step; :class:`ChunkResidualEnv`: the same on a whole chunk, decided once per chunk;
- :class:`SteeredAgent`: the agent and the SB3 model behind the agent API;
- :func:`finetune`: a resumable run with evaluation, checkpoints and a curve
  (``imle finetune``). docs/finetune.md has a worked example and the measured figures.
"""

from imle_agents.finetune.episode import EpisodeCodebookEnv
from imle_agents.finetune.latent import CodebookSteeringEnv, LatentSteeringEnv
from imle_agents.finetune.residual import ChunkResidualEnv, ResidualEnv
from imle_agents.finetune.steered import SteeredAgent


def finetune(*args, **kwargs):
    """See :func:`imle_agents.finetune.train.finetune`."""
    from imle_agents.finetune.train import finetune as run

    return run(*args, **kwargs)


__all__ = ["ChunkResidualEnv", "CodebookSteeringEnv", "EpisodeCodebookEnv",
           "LatentSteeringEnv", "ResidualEnv", "SteeredAgent", "finetune"]
