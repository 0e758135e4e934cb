"""The smallest multi-modal problem: a 1-D contextual bandit with two modes of demos.

Demos act ``a = 1 + 0.3 x`` (80%) or ``a = -1 + 0.3 x`` (20%) for an observed ``x`` in
[-1, 1]; :class:`ToyModesEnv` pays 1 only near the rare mode. Behaviour cloning that
keeps both modes samples the rare one about one time in five, so fine-tuning has
something to find in seconds. The fine-tuning tests and ``imle bench dsrl-settings``
use it.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from imle_gym.demos import DemoDataset, Episode


def toy_modes(n: int = 20, minority: int = 4, seed: int = 0) -> DemoDataset:
    """``n`` one-step demos, the last ``minority`` of them in the rare mode."""
    rng = np.random.default_rng(seed)
    o = rng.uniform(-1, 1, n)
    mode = np.arange(n) < n - minority
    a = np.where(mode, 1 + 0.3 * o, -1 + 0.3 * o)
    episodes = [Episode(actions=np.array([[a[i]]], np.float32),
                        obs={"x": np.array([[o[i]]], np.float32)}, name=f"demo_{i}")
                for i in range(n)]
    return DemoDataset(episodes)


class ToyModesEnv(gym.Env):
    """One step per episode: observe x, act a; reward 1 only near the rare mode of
    :func:`toy_modes` (within 0.25 of ``a = -1 + 0.3 x``)."""

    observation_space = spaces.Box(-1, 1, (1,), np.float32)
    action_space = spaces.Box(-3, 3, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = np.float32(self.np_random.uniform(-1, 1))
        return np.array([self.x], np.float32), {}

    def step(self, action):
        reward = float(abs(float(action[0]) - (-1 + 0.3 * self.x)) < 0.25)
        return np.array([self.x], np.float32), reward, True, False, {}


def toy_agent(steps: int = 600, seed: int = 0):
    """An IMLE agent (MLP backbone) trained on :func:`toy_modes`: both modes kept."""
    from imle_agents import IMLEAgent

    return IMLEAgent(
        "MlpPolicy", observation_space=ToyModesEnv.observation_space,
        action_space=ToyModesEnv.action_space, seed=seed, backbone="mlp", obs_horizon=1,
        pred_horizon=1, action_horizon=1, mlp_hidden=(64, 64), batch_size=20,
        learning_rate=1e-3, warmup_steps=20, valid_fraction=0.0, ema_decay=0.9,
    ).learn(toy_modes(), n_steps=steps)


def mean_reward(predict: Callable, n: int = 200, seed: int = 0) -> float:
    """The mean reward of ``predict`` (obs -> action) over the episodes of seeds
    ``seed`` .. ``seed + n - 1``."""
    env, total = ToyModesEnv(), 0.0
    for i in range(n):
        obs, _ = env.reset(seed=seed + i)
        total += env.step(predict(obs))[1]
    return total / n
