"""``imle/PushT-v0``: push a T-shaped block onto a fixed goal pose with a circular pusher."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from imle_gym.envs.pusht import physics
from imle_gym.envs.pusht.physics import (
    GOAL_POSE,
    GYM_PUSHT_KEYPOINTS,
    STATE_DIM,
    SUCCESS_COVERAGE,
    T_KEYPOINTS,
    WORKSPACE,
    CoverageMeter,
    PushTSim,
    pose_to_world,
)
from imle_gym.envs.pusht.render import draw_scene
from imle_gym.errors import InvalidInput

OBS_TYPES = ("state", "keypoints", "pixels", "pixels_agent_pos", "environment_state_agent_pos")


class PushTEnv(gym.Env):
    """Push-T, with the dynamics, reward and seeded start states of Diffusion Policy.

    ## Description
    A kinematic disc (radius 15) is driven by a PD controller toward the commanded
    position and pushes a T-shaped block (mass 1, frictionless contacts, no carried
    velocity) in a 512x512 walled workspace. The goal is to cover the fixed goal pose
    ``(256, 256, pi/4)`` with the block. Control at 10 Hz, physics at 100 Hz.

    ## Action Space
    ``Box(0, 512, (2,), float32)``: the absolute target position of the disc.

    | index | meaning  | min | max | unit   |
    |-------|----------|-----|-----|--------|
    | 0     | target x | 0   | 512 | pixels |
    | 1     | target y | 0   | 512 | pixels |

    ## Observation Space (``obs_type``)
    - ``"state"``: ``Box((5,), float32)``: agent x, agent y, block x, block y (the T's
      local origin, the middle of the bar's top edge), block angle in ``[0, 2 pi)``.
    - ``"keypoints"``: ``Box((20,), float32)``: the nine T keypoints (eight outline
      corners and the centre of gravity) as x, y pairs, then agent x, y.
    - ``"pixels"``: ``Box(0, 255, (96, 96, 3), uint8)`` top-down image (no action marker).
    - ``"pixels_agent_pos"``: ``Dict(pixels=..., agent_pos=Box((2,), float32))``.
    - ``"environment_state_agent_pos"``: ``Dict(environment_state=Box((16,)),
      agent_pos=Box((2,)))``: gym-pusht's eight keypoints (``physics.GYM_PUSHT_KEYPOINTS``)
      and the agent, the layout of LeRobot's keypoint Push-T datasets.

    ## Rewards
    ``clip(coverage / 0.95, 0, 1)``, with ``coverage`` the area of the goal T covered by
    the block over the T's area (``info["coverage"]``). The task score of an episode is its
    maximum reward.

    ## Starting State
    ``reset(seed=s)`` reproduces Diffusion Policy's evaluation starts from
    ``RandomState(s)``: agent x, y in ``randint(50, 450)``, block x, y in
    ``randint(100, 400)``, angle ``randn() * 2 pi - pi``. ``reset(options={"reset_to_state":
    row})`` restores a row of ``states`` (10 values, see ``physics.STATE_FIELDS``; a
    5-value ``[agent xy, block xy, angle]`` row means at rest).

    ## Episode End
    Terminated when coverage exceeds 0.95 (``info["is_success"]``); truncated after 300
    steps by the registered ``TimeLimit``.

    ## Arguments
    ``obs_type`` (default ``"state"``), ``render_mode`` (``"rgb_array"`` or ``"human"``),
    ``render_size`` (side of rendered frames, default 256), ``obs_size`` (side of pixel
    observations, default 96).

    ## Version History
    - v0: first release. Walls are thick boxes (inner faces as the original's segments).
    """

    #: reward_kind "level": the step reward is a measure of the state, paid again every step
    #: (RL fine-tuning's reward="auto" reads it: imle_agents/finetune/latent.py)
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": physics.CONTROL_HZ,
                "reward_kind": "level"}

    def __init__(
        self,
        obs_type: str = "state",
        render_mode: str | None = None,
        render_size: int = 256,
        obs_size: int = 96,
    ) -> None:
        if obs_type not in OBS_TYPES:
            raise InvalidInput(f"unknown obs_type {obs_type!r}; choose one of {OBS_TYPES}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InvalidInput(
                f"unknown render_mode {render_mode!r}; choose one of "
                f"{self.metadata['render_modes']} or None"
            )
        self.obs_type = obs_type
        self.render_mode = render_mode
        self.render_size = int(render_size)
        self.obs_size = int(obs_size)
        self.action_space = spaces.Box(0.0, WORKSPACE, shape=(2,), dtype=np.float32)
        self.observation_space = self._make_observation_space()
        self.sim = PushTSim()
        self.goal_pose = GOAL_POSE.copy()
        self._coverage = CoverageMeter(self.goal_pose)
        self._last_action: np.ndarray | None = None
        self._window = None

    def _make_observation_space(self) -> spaces.Space:
        ws = WORKSPACE
        agent_pos = spaces.Box(0.0, ws, shape=(2,), dtype=np.float32)
        pixels = spaces.Box(0, 255, shape=(self.obs_size, self.obs_size, 3), dtype=np.uint8)
        if self.obs_type == "state":
            low = np.zeros(5, dtype=np.float32)
            high = np.array([ws, ws, ws, ws, 2 * np.pi], dtype=np.float32)
            return spaces.Box(low, high, dtype=np.float32)
        if self.obs_type == "keypoints":
            # Keypoints can leave the workspace a little while the T touches a wall.
            return spaces.Box(-ws, 2 * ws, shape=(2 * len(T_KEYPOINTS) + 2,), dtype=np.float32)
        if self.obs_type == "pixels":
            return pixels
        if self.obs_type == "environment_state_agent_pos":
            keypoints = spaces.Box(-ws, 2 * ws, shape=(2 * len(GYM_PUSHT_KEYPOINTS),),
                                   dtype=np.float32)
            return spaces.Dict({"environment_state": keypoints, "agent_pos": agent_pos})
        return spaces.Dict({"pixels": pixels, "agent_pos": agent_pos})

    # -- Gymnasium API -----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        self._last_action = None
        self.sim = PushTSim()  # a fresh space: no contact cache carries over between episodes
        if options.get("reset_to_state") is not None:
            state = np.asarray(options["reset_to_state"], dtype=np.float64)
            if state.shape not in ((5,), (STATE_DIM,)) or not np.all(np.isfinite(state)):
                raise InvalidInput(
                    f"reset_to_state must be 5 or {STATE_DIM} finite numbers "
                    f"{physics.STATE_FIELDS}, got shape {state.shape}"
                )
            self.sim.set_state(state)
        else:
            start_seed = seed if seed is not None else int(self.np_random.integers(2**31))
            rs = np.random.RandomState(start_seed)
            agent = (rs.randint(50, 450), rs.randint(50, 450))
            block = (rs.randint(100, 400), rs.randint(100, 400))
            angle = rs.randn() * 2 * np.pi - np.pi
            self.sim.reset_from_seed_sample(agent, block, angle)
        obs, info = self._get_obs(), self._get_info()
        if self.render_mode == "human":
            self.render()
        return obs, info

    def step(self, action):
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (2,):
            raise InvalidInput("PushT action must have shape (2,) (target x, y), got "
                               f"{action.shape}")
        if not np.all(np.isfinite(action)):
            raise InvalidInput(f"PushT action must be finite, got {action}")
        action = np.clip(action, 0.0, WORKSPACE)
        self._last_action = action
        self.sim.step(action)
        info = self._get_info()
        reward = float(np.clip(info["coverage"] / SUCCESS_COVERAGE, 0.0, 1.0))
        terminated = bool(info["is_success"])
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), reward, terminated, False, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        frame = draw_scene(
            self.render_size, self.sim.agent_pos, self.sim.block_pose, self.goal_pose,
            self._last_action,
        )
        if self.render_mode == "rgb_array":
            return frame
        self._show(frame)
        return None

    def close(self) -> None:
        if self._window is not None:
            import pygame

            pygame.display.quit()
            self._window = None

    # -- helpers -----------------------------------------------------------------------
    def get_state(self) -> np.ndarray:
        """The full simulator state row stored in demo files (``physics.STATE_FIELDS``)."""
        return self.sim.get_state()

    def expert_state(self) -> np.ndarray:
        """What the scripted expert reads: the full simulator state."""
        return self.get_state()

    def hold_action(self) -> np.ndarray:
        """The action that keeps the disc where it is."""
        return np.asarray(self.sim.agent_pos, dtype=np.float32)

    def _get_info(self) -> dict[str, Any]:
        coverage = self._coverage(self.sim.block_pose)
        return {"coverage": coverage, "is_success": coverage > SUCCESS_COVERAGE}

    def _get_obs(self):
        agent = np.clip(self.sim.agent_pos, 0.0, WORKSPACE)
        pose = self.sim.block_pose
        if self.obs_type == "state":
            return np.array([*agent, *pose[:2], pose[2] % (2 * np.pi)], dtype=np.float32)
        if self.obs_type == "keypoints":
            kp = pose_to_world(T_KEYPOINTS, pose).reshape(-1)
            return np.concatenate([kp, agent]).astype(np.float32)
        if self.obs_type == "environment_state_agent_pos":
            kp = pose_to_world(GYM_PUSHT_KEYPOINTS, pose).reshape(-1).astype(np.float32)
            return {"environment_state": kp, "agent_pos": agent.astype(np.float32)}
        pixels = draw_scene(self.obs_size, self.sim.agent_pos, pose, self.goal_pose)
        if self.obs_type == "pixels":
            return pixels
        return {"pixels": pixels, "agent_pos": agent.astype(np.float32)}

    def _show(self, frame: np.ndarray) -> None:
        try:
            import pygame
        except ImportError as err:  # pragma: no cover - depends on the extra
            raise ImportError(
                "render_mode='human' needs pygame: pip install 'imle-policy[human]'"
            ) from err
        if self._window is None:
            pygame.init()
            self._window = pygame.display.set_mode(frame.shape[:2])
            self._clock = pygame.time.Clock()
        surface = pygame.surfarray.make_surface(frame.transpose(1, 0, 2))
        self._window.blit(surface, (0, 0))
        pygame.event.pump()
        pygame.display.flip()
        self._clock.tick(self.metadata["render_fps"])
