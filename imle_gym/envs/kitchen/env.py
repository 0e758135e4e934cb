"""``imle/Kitchen-v0``: Franka Kitchen (gymnasium-robotics 1.4.2) with flat observations,
first-time task rewards, exact state restore, and headless rendering."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from imle_gym.envs.headless import Renderers
from imle_gym.errors import InvalidInput

#: D4RL's "complete" task set, the default here (the paper's Kitchen uses all seven).
DEFAULT_TASKS = ("microwave", "kettle", "light switch", "slide cabinet")
OBS_TYPES = ("state", "qpos", "pixels", "pixels_agent_pos")
ARM_JOINTS = 7
ROBOT_DOF = 9  # 7 arm joints and 2 fingers
#: gymnasium-robotics' default free camera (its DEFAULT_CAMERA_CONFIG).
CAMERA = {"distance": 2.2, "azimuth": 70.0, "elevation": -35.0, "lookat": (-0.2, 0.5, 2.0)}


def _kitchen_module():
    try:
        from gymnasium_robotics.envs.franka_kitchen import kitchen_env
    except ImportError as err:
        raise ImportError("imle/Kitchen-v0 needs gymnasium-robotics: pip install "
                          "'imle-policy[kitchen]'") from err
    return kitchen_env


class KitchenEnv(gym.Env):
    """The Franka kitchen: a 9-DoF Panda opens, turns and moves kitchen objects.

    ## Description
    gymnasium-robotics' ``FrankaKitchen-v1`` model and controller (joint-velocity actions
    turned into position targets, 40 physics steps of 2 ms per step, 12.5 Hz), behind a
    flat observation. Observation noise is gymnasium-robotics' (uniform, robot ratio 0.01,
    objects 0.0005), drawn from a generator seeded by the episode's noise seed and the
    step number, so ``reset(options={"reset_to_state": s})`` continues exactly.

    ## Action Space
    ``Box(-1, 1, (9,), float32)``: joint velocities of the 7 arm joints and 2 fingers, in
    units of 2 rad/s (m/s for the fingers).

    ## Observation Space (``obs_type``)
    - ``"state"``: ``Box((59,))``: robot qpos (9), robot qvel (9), object qpos (21),
      object qvel (20), with noise.
    - ``"qpos"``: ``Box((30,))``: robot and object qpos only, as D4RL's files hold them.
    - ``"pixels"``: ``Box(0, 255, (96, 96, 3), uint8)`` from gymnasium-robotics' camera.
    - ``"pixels_agent_pos"``: ``Dict(pixels=..., agent_pos=Box((9,)))`` (robot qpos).
    With ``goal_in_obs`` the 30-value goal (qpos layout, the tasks' goal values, zeros
    elsewhere, as D4RL builds it) is appended to ``state`` / ``qpos`` (``qpos`` then holds
    D4RL's 60-value observation).

    ## Rewards
    1 the first time each task of ``tasks`` comes within 0.3 (norm) of its goal joint
    values; ``info["tasks_completed"]`` lists them in the order they were done.

    ## Starting State
    The field's fixed start (only the observation noise differs between seeds). With
    ``start_noise=s`` each arm joint starts uniformly within ``s`` rad of it, drawn from
    the reset seed.

    ## Episode End
    Terminated when every task of ``tasks`` is done (``info["is_success"]``); truncated
    after 280 steps by the registered ``TimeLimit``.

    ## Arguments
    ``obs_type``, ``tasks`` (default microwave, kettle, light switch, slide cabinet),
    ``goal_in_obs`` (False), ``start_noise`` (0.0), ``render_mode`` (``"rgb_array"``),
    ``render_size`` (256), ``obs_size`` (96), ``robot_noise_ratio`` (0.01),
    ``object_noise_ratio`` (0.0005). Rendering is headless, shadows and offscreen
    multisampling off.

    ## Version History
    - v0: first release.
    """

    #: reward_kind "events": each event's reward is paid once, on the step it happens
    #: (RL fine-tuning's reward="auto" reads it: imle_agents/finetune/latent.py)
    metadata = {"render_modes": ["rgb_array"], "render_fps": 12,
                "reward_kind": "events"}

    def __init__(self, obs_type: str = "state", tasks=DEFAULT_TASKS, goal_in_obs: bool = False,
                 start_noise: float = 0.0, render_mode: str | None = None,
                 render_size: int = 256, obs_size: int = 96, robot_noise_ratio: float = 0.01,
                 object_noise_ratio: float = 0.0005) -> None:
        kitchen = _kitchen_module()
        if obs_type not in OBS_TYPES:
            raise InvalidInput(f"unknown obs_type {obs_type!r}; choose one of {OBS_TYPES}")
        if render_mode not in (None, "rgb_array"):
            raise InvalidInput(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        tasks = tuple([tasks] if isinstance(tasks, str) else tasks)
        unknown = [t for t in tasks if t not in kitchen.OBS_ELEMENT_GOALS]
        if unknown or not tasks or len(set(tasks)) != len(tasks):
            raise InvalidInput(f"tasks must be distinct names from "
                               f"{sorted(kitchen.OBS_ELEMENT_GOALS)}; got {list(tasks)}")
        if not 0 <= start_noise < 0.5:
            raise InvalidInput(f"start_noise must be in [0, 0.5) rad, got {start_noise}")
        self.obs_type, self.tasks, self.goal_in_obs = obs_type, tasks, bool(goal_in_obs)
        self.start_noise, self.render_mode = float(start_noise), render_mode
        self.render_size, self.obs_size = int(render_size), int(obs_size)
        self._kitchen = kitchen.KitchenEnv(
            tasks_to_complete=list(tasks), terminate_on_tasks_completed=False,
            remove_task_when_completed=False, object_noise_ratio=object_noise_ratio,
            robot_noise_ratio=robot_noise_ratio)
        self._robot = self._kitchen.robot_env
        self.model, self.data = self._kitchen.model, self._kitchen.data
        self.model.vis.quality.offsamples = 0  # no offscreen multisampling (CPU EGL)
        self._indices = {t: np.asarray(kitchen.OBS_ELEMENT_INDICES[t]) for t in tasks}
        self._goals = {t: np.asarray(kitchen.OBS_ELEMENT_GOALS[t], np.float64) for t in tasks}
        self.threshold = float(kitchen.BONUS_THRESH)
        self.goal_vector = np.zeros(30, np.float32)  # D4RL's goal layout (qpos indices)
        for t in tasks:
            self.goal_vector[self._indices[t]] = self._goals[t]
        self.action_space = spaces.Box(-1.0, 1.0, (ROBOT_DOF,), np.float32)
        extra = 30 if self.goal_in_obs else 0
        pixels = spaces.Box(0, 255, (self.obs_size, self.obs_size, 3), np.uint8)
        self.observation_space = {
            "state": spaces.Box(-np.inf, np.inf, (59 + extra,), np.float32),
            "qpos": spaces.Box(-np.inf, np.inf, (30 + extra,), np.float32),
            "pixels": pixels,
            "pixels_agent_pos": spaces.Dict({"pixels": pixels, "agent_pos": spaces.Box(
                -np.inf, np.inf, (ROBOT_DOF,), np.float32)}),
        }[obs_type]
        self._renderers = Renderers(self.model, self, flags_off=(
            mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION))
        self._camera = mujoco.MjvCamera()
        self._camera.distance, self._camera.azimuth = CAMERA["distance"], CAMERA["azimuth"]
        self._camera.elevation, self._camera.lookat[:] = CAMERA["elevation"], CAMERA["lookat"]
        self._noise_seed, self._t = 0, 0
        self.completed: list[str] = []
        self._raw = np.zeros(59)

    # -- Gymnasium API ---------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        self._kitchen.reset(seed=seed)
        state = options.get("reset_to_state")
        if state is not None:
            self.set_state(np.asarray(state, np.float64))
            return self._observation(self._raw), self._info()
        qpos = self._robot.init_qpos.copy()
        if self.start_noise:
            qpos[:ARM_JOINTS] += self.np_random.uniform(-self.start_noise, self.start_noise,
                                                        ARM_JOINTS)
        self._robot.set_state(qpos, self._robot.init_qvel * 0)
        self._noise_seed, self._t = int(self.np_random.integers(2**31)), 0
        self.completed = []
        self._raw = self._noisy_observation()
        return self._observation(self._raw), self._info()

    def step(self, action):
        action = np.asarray(action, np.float64).reshape(-1)
        if action.shape != (ROBOT_DOF,):
            raise InvalidInput(f"Kitchen action must have shape (9,), got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise InvalidInput(f"Kitchen action must be finite, got {action}")
        self._t += 1
        self._robot.np_random = np.random.default_rng((self._noise_seed, self._t))
        robot_obs, *_ = self._robot.step(action)
        self._raw = self._kitchen._get_obs(robot_obs)["observation"]
        reward = 0.0
        for task in self.tasks:
            if task not in self.completed and self._done(task):
                self.completed.append(task)
                reward += 1.0
        info = self._info()
        return self._observation(self._raw), reward, info["is_success"], False, info

    def render(self):
        if self.render_mode == "rgb_array":
            return self._render(self.render_size)
        return None

    def close(self) -> None:
        self._renderers.close()

    # -- state -----------------------------------------------------------------------
    def get_state(self) -> np.ndarray:
        """qpos, qvel, the controller's reference qpos, step, noise seed, and the tasks
        done (flags, then their order): everything to continue exactly."""
        done = [float(t in self.completed) for t in self.tasks]
        order = [float(self.tasks.index(t)) for t in self.completed]
        order += [-1.0] * (len(self.tasks) - len(order))
        return np.concatenate([self.data.qpos, self.data.qvel, self._robot._last_robot_qpos,
                               [self._t, self._noise_seed], done, order])

    def set_state(self, state: np.ndarray) -> None:
        nq, nv, k = self.model.nq, self.model.nv, len(self.tasks)
        size = nq + nv + ROBOT_DOF + 2 + 2 * k
        if state.shape != (size,) or not np.all(np.isfinite(state)):
            raise InvalidInput(f"reset_to_state must be {size} finite numbers for "
                               f"{k} tasks (qpos, qvel, reference qpos, step, noise seed, "
                               f"task flags, task order), got {state.shape}")
        self._robot.set_state(state[:nq], state[nq:nq + nv])
        self._robot._last_robot_qpos = state[nq + nv:nq + nv + ROBOT_DOF].copy()
        self._t, self._noise_seed = int(state[nq + nv + ROBOT_DOF]), int(
            state[nq + nv + ROBOT_DOF + 1])
        self.completed = [self.tasks[int(i)] for i in state[-k:] if i >= 0]
        # The step's own noise draw: the observation is the one recorded at this step.
        last = self._robot._last_robot_qpos.copy()
        self._robot.np_random = np.random.default_rng((self._noise_seed, self._t))
        self._raw = self._kitchen._get_obs(self._robot._get_obs())["observation"]
        self._robot._last_robot_qpos = last

    def expert_state(self):
        """What the scripted expert reads: the env itself (sites, joints, true qpos)."""
        return self

    def hold_action(self) -> np.ndarray:
        return np.zeros(ROBOT_DOF, np.float32)

    # -- helpers ---------------------------------------------------------------------
    def _noisy_observation(self) -> np.ndarray:
        self._robot.np_random = np.random.default_rng((self._noise_seed, 0))
        return self._kitchen._get_obs(self._robot._get_obs())["observation"]

    def _done(self, task: str) -> bool:
        values = self.data.qpos[self._indices[task]]
        return bool(np.linalg.norm(values - self._goals[task]) < self.threshold)

    def _info(self) -> dict[str, Any]:
        return {"tasks_completed": list(self.completed),
                "is_success": len(self.completed) == len(self.tasks)}

    def _observation(self, raw: np.ndarray):
        raw = np.asarray(raw, np.float32)
        if self.obs_type in ("state", "qpos"):
            flat = raw if self.obs_type == "state" else np.concatenate([raw[:9], raw[18:39]])
            return np.concatenate([flat, self.goal_vector]) if self.goal_in_obs else flat
        pixels = self._render(self.obs_size)
        if self.obs_type == "pixels":
            return pixels
        return {"pixels": pixels, "agent_pos": raw[:ROBOT_DOF].copy()}

    def _render(self, size: int) -> np.ndarray:
        return self._renderers.render(self.data, size, self._camera)
