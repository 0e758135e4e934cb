"""Envs and the checkpoint the fine-tuning tests share."""

from pathlib import Path

import gymnasium as gym

import imle_gym
from imle_agents.bench.toy import ToyModesEnv

CKPT = Path(__file__).resolve().parent.parent / "data/pusht_imle_format1.zip"


class ToyModesEpisodes(ToyModesEnv):
    """Three steps per episode with the same x, each paid as in :class:`ToyModesEnv`."""

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return super().reset(seed=seed)

    def step(self, action):
        self.t += 1
        obs, reward, _, _, info = super().step(action)
        return obs, reward, self.t == 3, False, info


class EndsAtThirdStep(gym.Env):
    """Push-T's spaces; terminates at the third step, reward 1 per step."""

    def __init__(self):
        env = imle_gym.make("imle/PushT-v0")
        self.observation_space, self.action_space = env.observation_space, env.action_space
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.t += 1
        return self.observation_space.sample(), 1.0, self.t == 3, False, {}


class PaysEachGoalOnce(EndsAtThirdStep):
    """UR3's kind of reward: 1 on the step a goal is reached (steps 1 and 3), else 0."""

    metadata = {"render_modes": [], "reward_kind": "events"}

    def step(self, action):
        obs, _, terminated, truncated, info = super().step(action)
        return obs, float(self.t in (1, 3)), terminated, truncated, info
