"""``imle record``: teleoperated episodes from a robot into the demo store.

Each episode runs until the env ends it or the teleop source says it is done; then the
``keep`` callback (a y/n prompt for people) decides whether it is written. Kept episodes
are flushed to ``<out>.partial`` at once (see :class:`~imle_gym.demos.store.DemoWriter`),
so an interrupted session loses at most the episode under way.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from imle_gym.demos.episode import Episode
from imle_gym.demos.store import DemoWriter
from imle_gym.experts.collect import obs_to_dict


class TeleopSource(Protocol):
    """Where recorded actions come from: a person's device, or a script for tests."""

    def reset(self, seed: int | None) -> None: ...

    def act(self, obs) -> np.ndarray | None:
        """The next action, or None when the operator ends the episode."""


class ExpertTeleop:
    """A scripted expert acting on the observations it gets through the proxy.

    Needs an obs type that carries the expert's state (``state`` for Push-T).
    """

    def __init__(self, env_id: str) -> None:
        from imle_gym.experts import make_expert

        self.expert = make_expert(env_id)

    def reset(self, seed: int | None) -> None:
        self.expert.reset(seed=seed)

    def act(self, obs) -> np.ndarray | None:
        return np.asarray(self.expert.act(np.asarray(obs)), dtype=np.float32)


class MouseTeleop:
    """The pointer, over a window showing the robot's camera, is the 2-D action.

    Hold the left button to move; release it and the action holds still; close the
    window or press Escape to end the episode. Needs a display and the ``human`` extra.
    """

    def __init__(self, env: gym.Env, window: int = 512) -> None:
        try:
            import pygame
        except ImportError as err:
            raise ImportError("mouse teleop needs pygame: pip install "
                              "'imle-policy[human]'") from err
        space = env.action_space
        if not isinstance(space, gym.spaces.Box) or space.shape != (2,):
            raise ValueError(f"mouse teleop drives 2-D Box actions; this robot takes {space}")
        self.pygame, self.env, self.size = pygame, env, window
        pygame.init()
        if pygame.display.get_driver() == "dummy" or not pygame.display.get_init():
            raise RuntimeError("mouse teleop needs a display (none found); record from a "
                               "machine with a screen, or use --teleop expert for sims")
        self.screen = pygame.display.set_mode((window, window))
        self.low, self.high = space.low, space.high
        self.last: np.ndarray | None = None

    def reset(self, seed: int | None) -> None:
        self.last = None

    def act(self, obs) -> np.ndarray | None:
        pg = self.pygame
        for event in pg.event.get():
            if event.type == pg.QUIT or (event.type == pg.KEYDOWN and event.key == pg.K_ESCAPE):
                return None
        frame = self.env.render()
        if frame is not None:
            surface = pg.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
            self.screen.blit(pg.transform.scale(surface, (self.size, self.size)), (0, 0))
            pg.display.flip()
        x, y = pg.mouse.get_pos()
        target = self.low + np.array([x, y]) / self.size * (self.high - self.low)
        if pg.mouse.get_pressed()[0] or self.last is None:
            self.last = target.astype(np.float32)
        return self.last


def record(env: gym.Env, teleop: TeleopSource, writer: DemoWriter, n_episodes: int,
           keep: Callable[[int, dict[str, Any]], bool] = lambda i, summary: True,
           seed: int | None = None, obs_type: str = "obs",
           max_attempts: int | None = None) -> list[dict[str, Any]]:
    """Record until ``n_episodes`` are kept (or ``max_attempts`` episodes were run);
    returns a summary of each attempt. ``obs_type`` names a Box observation's key."""
    summaries = []
    attempt = 0
    while (sum(s["kept"] for s in summaries) < n_episodes
           and (max_attempts is None or attempt < max_attempts)):
        episode_seed = None if seed is None else seed + attempt
        obs, info = env.reset(seed=episode_seed)
        teleop.reset(episode_seed)
        rows: list[tuple] = []
        done = False
        while not done:
            action = teleop.act(obs)
            if action is None:
                break
            next_obs, reward, terminated, truncated, info = env.step(action)
            rows.append((obs_to_dict(obs, obs_type), np.asarray(action, np.float32), reward,
                         terminated))
            obs, done = next_obs, terminated or truncated
        summary = {"attempt": attempt, "steps": len(rows),
                   "max_reward": float(max((r[2] for r in rows), default=0.0)),
                   "success": bool(info.get("is_success", False)), "kept": False}
        if rows and keep(attempt, summary):
            obs_rows, actions, rewards, dones = zip(*rows)
            writer.add(Episode.from_steps(
                list(obs_rows), actions, rewards, dones,
                attrs={"teleop": type(teleop).__name__, "success": summary["success"],
                       "max_reward": summary["max_reward"],
                       **({"seed": episode_seed} if episode_seed is not None else {})},
                final_obs=obs_to_dict(obs, obs_type)))
            summary["kept"] = True
        summaries.append(summary)
        attempt += 1
    return summaries
