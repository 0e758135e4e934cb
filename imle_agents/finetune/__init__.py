"""RL fine-tuning of a trained agent through Stable-Baselines3 (extra ``rl``).

- :class:`LatentSteeringEnv`: the frozen policy's latent is the RL action (DSRL's idea;
  one step is one chunk);
- :class:`ResidualEnv`: a bounded residual on each of the agent's actions;
- :class:`SteeredAgent`: the agent and the SB3 model behind the agent API;
- :func:`finetune`: a resumable run with evaluation, checkpoints and a curve
  (``imle finetune``). docs/finetune.md has a worked example and the measured figures.
"""

from imle_agents.finetune.latent import LatentSteeringEnv
from imle_agents.finetune.residual import ResidualEnv
from imle_agents.finetune.steered import SteeredAgent


def finetune(*args, **kwargs):
    """See :func:`imle_agents.finetune.train.finetune`."""
    from imle_agents.finetune.train import finetune as run

    return run(*args, **kwargs)


__all__ = ["LatentSteeringEnv", "ResidualEnv", "SteeredAgent", "finetune"]
