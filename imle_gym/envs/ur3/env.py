"""``imle/UR3BlockPush-v0``: a UR3 arm pushes two blocks onto two goals, in either order."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from imle_gym.envs.headless import Renderers
from imle_gym.envs.ur3.ik import SiteIK
from imle_gym.errors import InvalidInput

ASSET = Path(__file__).resolve().parent.parent / "assets" / "ur3_block_push.xml"
ARM_JOINTS = ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"]
#: UR3 joint speed limits (rad/s): 180 deg/s for the big joints, 360 deg/s for the wrists.
JOINT_SPEED = np.array([np.pi, np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi])
CONTROL_HZ = 10
CAMERAS = ("top", "angled")  # the MJCF's cameras an observation can use
TIP_HEIGHT = 0.02  # pusher tip above the table: the blocks' mid-height
WORKSPACE_LOW = np.array([-0.25, 0.08], dtype=np.float32)
WORKSPACE_HIGH = np.array([0.25, 0.42], dtype=np.float32)
GOALS = np.array([[-0.08, 0.38], [0.08, 0.38]])
GOAL_RADIUS = 0.05
BLOCK_HALF = 0.02
BLOCK_SPAWN_LOW, BLOCK_SPAWN_HIGH = np.array([-0.15, 0.17]), np.array([0.15, 0.27])
MIN_BLOCK_GAP = 0.09
#: Home joint angles (elbow up, pusher down) from which IK starts at every reset.
HOME_Q = np.array([-0.384, 0.331, 2.249, -1.009, -1.571, 0.094])
DOWN = np.array([0.0, 0.0, -1.0])


class UR3BlockPushEnv(gym.Env):
    """A UR3 with a flat pusher moves two blocks onto two goal circles, either block first.

    ## Description
    MuJoCo model of a UR3-like 6-DoF arm (``envs/assets/ur3_block_push.xml``, numbers
    from UR's published kinematics, see ``assets/README.md``). The pusher tip moves at a
    fixed height over the table; each step, damped-least-squares IK on MuJoCo's Jacobian
    turns the commanded tip position into joint targets for position servos, limited to
    the UR3's joint speeds. Control at 10 Hz (50 physics steps of 2 ms).

    ## Action Space
    ``Box((2,), float32)``: the absolute tip target on the table plane, metres.

    | index | meaning  | min   | max  |
    |-------|----------|-------|------|
    | 0     | target x | -0.25 | 0.25 |
    | 1     | target y | 0.08  | 0.42 |

    ## Observation Space (``obs_type``)
    - ``"state"``: ``Box((6,), float32)``: tip x, y, block 0 x, y, block 1 x, y (metres).
    - ``"pixels"``: ``Box(0, 255, (96, 96, 3), uint8)`` from the top camera.
    - ``"pixels_agent_pos"``: ``Dict(pixels=..., agent_pos=Box((2,)))``; with
      ``cameras=("top", "angled")`` also ``pixels_angled`` from a camera opposite the arm
      looking 45 degrees down, which sees blocks the arm hides from the top camera.

    ## Rewards
    +1 the first time each goal has a block within 0.05 m of its centre; 0 otherwise.
    ``info["goals_reached"]`` says which, ``info["order"]`` which block reached a goal first.

    ## Starting State
    Blocks at uniform random positions in ``x in [-0.15, 0.15], y in [0.17, 0.27]`` at
    least 0.09 m apart, with random yaw; the tip near ``(0, 0.1)``. Seeded by ``reset(seed)``.
    ``reset(options={"reset_to_state": s})`` restores a row of ``get_state()``.

    ## Episode End
    Terminated when both goals hold a block at once (``info["is_success"]``); truncated
    after 350 steps by the registered ``TimeLimit``.

    ## Arguments
    ``obs_type`` (``"state"``), ``render_mode`` (``"rgb_array"``), ``render_size`` (256),
    ``obs_size`` (96), ``cameras`` (``("top",)``; the first is ``pixels``, the others
    ``pixels_<name>``, for ``pixels_agent_pos``).

    ## Version History
    - v0: first release.
    """

    #: reward_kind "events": each event's reward is paid once, on the step it happens
    #: (RL fine-tuning's reward="auto" reads it: imle_agents/finetune/latent.py)
    metadata = {"render_modes": ["rgb_array"], "render_fps": CONTROL_HZ,
                "reward_kind": "events"}

    def __init__(self, obs_type: str = "state", render_mode: str | None = None,
                 render_size: int = 256, obs_size: int = 96,
                 cameras: tuple[str, ...] | list[str] = ("top",)) -> None:
        if obs_type not in ("state", "pixels", "pixels_agent_pos"):
            raise InvalidInput(f"unknown obs_type {obs_type!r}; choose state, pixels or "
                               "pixels_agent_pos")
        self.cameras = tuple(cameras)
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if not self.cameras or unknown or len(set(self.cameras)) != len(self.cameras):
            raise InvalidInput(f"cameras must be distinct names among {CAMERAS}, got "
                               f"{list(self.cameras)}")
        if obs_type == "pixels" and len(self.cameras) > 1:
            raise InvalidInput("obs_type 'pixels' holds one image; use 'pixels_agent_pos' "
                               "for several cameras")
        if render_mode not in (None, "rgb_array"):
            raise InvalidInput(f"unknown render_mode {render_mode!r}; choose 'rgb_array' or None")
        self.obs_type, self.render_mode = obs_type, render_mode
        self.render_size, self.obs_size = int(render_size), int(obs_size)
        self.model = mujoco.MjModel.from_xml_path(str(ASSET))
        self.data = mujoco.MjData(self.model)
        self.frame_skip = round(1 / (CONTROL_HZ * self.model.opt.timestep))
        self.ik = SiteIK(self.model, "tip", ARM_JOINTS)
        self._qadr = self.ik.qadr
        self._tip = self.model.site("tip").id
        self._blocks = [self.model.body(f"block_{i}").id for i in range(2)]
        self._block_qadr = [self.model.joint(f"block_{i}").qposadr[0] for i in range(2)]
        self.action_space = spaces.Box(WORKSPACE_LOW, WORKSPACE_HIGH, dtype=np.float32)
        pixels = spaces.Box(0, 255, (self.obs_size, self.obs_size, 3), np.uint8)
        state = spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.observation_space = {
            "state": state, "pixels": pixels,
            "pixels_agent_pos": spaces.Dict({
                **{self._image_key(c): pixels for c in self.cameras},
                "agent_pos": spaces.Box(-1.0, 1.0, (2,), np.float32)})}[obs_type]
        self._renderers = Renderers(self.model, self)
        self._q_target = HOME_Q.copy()
        self.goals_reached = np.zeros(2, dtype=bool)
        self.order: list[int] = []

    # -- Gymnasium API ---------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        mujoco.mj_resetData(self.model, self.data)
        if options.get("reset_to_state") is not None:
            self.set_state(np.asarray(options["reset_to_state"], dtype=np.float64))
        else:
            rng = self.np_random
            while True:
                blocks = rng.uniform(BLOCK_SPAWN_LOW, BLOCK_SPAWN_HIGH, (2, 2))
                if np.linalg.norm(blocks[0] - blocks[1]) >= MIN_BLOCK_GAP:
                    break
            for adr, xy in zip(self._block_qadr, blocks):
                yaw = rng.uniform(-np.pi, np.pi)
                self.data.qpos[adr:adr + 7] = [*xy, BLOCK_HALF, np.cos(yaw / 2), 0, 0,
                                               np.sin(yaw / 2)]
            start = np.array([rng.uniform(-0.05, 0.05), rng.uniform(0.09, 0.12), TIP_HEIGHT])
            q, _ = self.ik.solve(HOME_Q, start, DOWN, iterations=100)
            self.data.qpos[self._qadr] = q
            self.data.ctrl[:] = q
            self._q_target = q
            self.goals_reached[:] = False
            self.order = []
        mujoco.mj_forward(self.model, self.data)
        return self._get_obs(), self._get_info()

    def step(self, action):
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (2,):
            raise InvalidInput(f"UR3BlockPush action must have shape (2,) (tip x, y), got "
                               f"{action.shape}")
        if not np.all(np.isfinite(action)):
            raise InvalidInput(f"UR3BlockPush action must be finite, got {action}")
        target = np.clip(action, WORKSPACE_LOW, WORKSPACE_HIGH)
        q, _ = self.ik.solve(self._q_target, np.array([*target, TIP_HEIGHT]), DOWN)
        limit = JOINT_SPEED / CONTROL_HZ
        self._q_target = self._q_target + np.clip(q - self._q_target, -limit, limit)
        self.data.ctrl[:] = self._q_target
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        reward = 0.0
        near_goal = self._goal_distances() < GOAL_RADIUS  # (block, goal)
        for goal in np.flatnonzero(~self.goals_reached):
            near = near_goal[:, goal]
            if near.any():
                self.goals_reached[goal] = True
                self.order.append(int(np.flatnonzero(near)[0]))
                reward += 1.0
        info = self._get_info(near_goal)
        return self._get_obs(), reward, bool(info["is_success"]), False, info

    def render(self):
        if self.render_mode == "rgb_array":
            return self._camera(self.render_size)
        return None

    def close(self) -> None:
        self._renderers.close()

    # -- state -----------------------------------------------------------------------
    def get_state(self) -> np.ndarray:
        """qpos, qvel, servo targets and goal flags: everything to continue exactly."""
        d = self.data
        order = (self.order + [-1, -1])[:2]
        return np.concatenate([d.qpos, d.qvel, self._q_target, self.goals_reached, order])

    def set_state(self, state: np.ndarray) -> None:
        nq, nv = self.model.nq, self.model.nv
        size = nq + nv + 6 + 2 + 2
        if state.shape != (size,) or not np.all(np.isfinite(state)):
            raise InvalidInput(f"reset_to_state must be {size} finite numbers (qpos, qvel, "
                               f"servo targets, goal flags, block order), got {state.shape}")
        self.data.qpos[:] = state[:nq]
        self.data.qvel[:] = state[nq:nq + nv]
        self._q_target = state[nq + nv:nq + nv + 6].copy()
        self.data.ctrl[:] = self._q_target
        self.goals_reached = state[nq + nv + 6:nq + nv + 8].astype(bool)
        self.order = [int(b) for b in state[-2:] if b >= 0]

    def expert_state(self) -> np.ndarray:
        """What the scripted expert reads: tip and block positions (the state obs)."""
        return np.concatenate([self.tip_xy(), self.block_xy().ravel()]).astype(np.float32)

    def hold_action(self) -> np.ndarray:
        """The action that keeps the tip where it is."""
        return self.tip_xy().astype(np.float32)

    # -- helpers ---------------------------------------------------------------------
    def tip_xy(self) -> np.ndarray:
        return self.data.site_xpos[self._tip][:2].copy()

    def block_xy(self) -> np.ndarray:
        return np.stack([self.data.xpos[b][:2] for b in self._blocks])

    def _goal_distances(self) -> np.ndarray:
        """(block, goal) distances in the table plane."""
        return np.linalg.norm(self.block_xy()[:, None] - GOALS[None], axis=-1)

    def _get_info(self, near_goal: np.ndarray | None = None) -> dict[str, Any]:
        near = self._goal_distances() < GOAL_RADIUS if near_goal is None else near_goal
        covered = bool((near[0, 0] and near[1, 1]) or (near[0, 1] and near[1, 0]))
        return {"is_success": covered, "goals_reached": self.goals_reached.copy(),
                "order": list(self.order)}

    def _get_obs(self):
        state = self.expert_state()
        if self.obs_type == "state":
            return state
        if self.obs_type == "pixels":
            return self._camera(self.obs_size, self.cameras[0])
        images = {self._image_key(c): self._camera(self.obs_size, c) for c in self.cameras}
        return {**images, "agent_pos": state[:2]}

    def _image_key(self, camera: str) -> str:
        return "pixels" if camera == self.cameras[0] else f"pixels_{camera}"

    def _camera(self, size: int, camera: str = "top") -> np.ndarray:
        return self._renderers.render(self.data, size, camera=camera)
