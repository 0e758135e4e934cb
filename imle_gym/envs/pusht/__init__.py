"""Push-T: the planar pushing benchmark of Diffusion Policy."""

from imle_gym.envs.pusht.env import OBS_TYPES, PushTEnv

__all__ = ["OBS_TYPES", "PushTEnv"]
