"""UR3 block push (MuJoCo): the env, and the IK that turns tip targets into joint targets."""

from imle_gym.envs.ur3.env import UR3BlockPushEnv

__all__ = ["UR3BlockPushEnv"]
