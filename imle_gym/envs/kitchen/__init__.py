"""``imle/Kitchen-v0``: Franka Kitchen with flat observations (extra ``kitchen``)."""

from imle_gym.envs.kitchen.env import DEFAULT_TASKS, KitchenEnv

__all__ = ["DEFAULT_TASKS", "KitchenEnv"]
