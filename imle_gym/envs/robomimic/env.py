"""``imle/Lift-v0``, ``imle/Can-v0``, ``imle/Square-v0``, ``imle/ToolHang-v0``,
``imle/Transport-v0``: robosuite 1.5 tasks with robomimic's settings and observation keys."""

from __future__ import annotations

import inspect
import logging
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from imle_gym.envs.robomimic import config
from imle_gym.errors import InvalidInput
from imle_gym.robomimic_tasks import Task, flat_state, task_for

_ROBOSUITE_LOGGER = "robosuite_logs"


def import_robosuite():
    """Import robosuite without its import-time warnings (no private macro file, no
    robosuite_models, no mink); its later warnings and errors still show."""
    logger = logging.getLogger(_ROBOSUITE_LOGGER)

    def quiet(record: logging.LogRecord) -> bool:
        return record.levelno >= logging.ERROR

    logger.addFilter(quiet)
    try:
        import robosuite
    except ImportError as err:
        from imle_gym.errors import MissingExtra

        raise MissingExtra("the robomimic tasks need robosuite, which pins numpy<2: install "
                           "it in a venv of its own (README.md: python3 -m venv "
                           ".venv-robomimic ... '.[robomimic,dev]') and run this there") from err
    finally:
        logger.removeFilter(quiet)
    logger.setLevel(logging.WARNING)  # robosuite's INFO lines (controller file loaded ...)
    return robosuite


@dataclass
class RobosuiteView:
    """What a scripted expert reads: robosuite's raw observations and the env itself
    (privileged: object poses, sites, the simulator)."""

    obs: dict[str, np.ndarray]
    env: Any


class RobomimicEnv(gym.Env):
    """A robosuite manipulation task as robomimic sets it up, behind Gymnasium's API.

    ## Description
    A Franka Panda (two for Transport) under robosuite's OSC_POSE controller at 20 Hz,
    with robomimic's controller settings, observation keys and 84x84 cameras. Success is
    the task's own ``_check_success``. The robosuite arguments can come from a robomimic
    demo file (:func:`make_from_demo_file`), whose controller config is converted from
    the pre-1.5 format when needed.

    ## Action Space
    ``Box(-1, 1, (7 * n_robots,), float32)`` per arm: end-effector position delta
    (x 0.05 m), axis-angle rotation delta (x 0.5 rad), both in the world frame, then the
    gripper (-1 open, +1 close).

    ## Observation Space
    - ``"state"``: ``Box((D,), float32)``, robomimic's low-dim keys concatenated:
      ``robot0_eef_pos`` (3), ``robot0_eef_quat`` (4, xyzw), ``robot0_gripper_qpos`` (2)
      per robot, then ``object`` (the task's object-state: Lift 10, Can 14, Square 14,
      ToolHang 44, Transport 41).
    - ``"pixels_agent_pos"``: ``Dict`` of the robot's own low-dim keys (no ``object``:
      the policy sees the objects through its cameras) plus the cameras
      (``agentview_image``, ``robot0_eye_in_hand_image``, ...; ``(84, 84, 3)`` uint8,
      upright), the keys robomimic's image datasets train on.

    ## Rewards
    1.0 on a step where the task is solved, else 0.0 (robosuite's sparse reward).

    ## Episode End
    Terminates on success; truncated at the task's horizon by the registered
    ``max_episode_steps`` (Lift, Can, Square 400; ToolHang, Transport 700).

    ## Arguments
    ``task`` (our id or robosuite's name), ``obs_type``, ``render_mode`` (``"rgb_array"``,
    256x256 from the task's render camera), ``camera_size`` (84), ``robosuite_kwargs``
    (from a demo file's ``env_kwargs``), ``fast_rendering`` (True: shadows,
    multisampling and reflections off; False: robosuite's look, for videos). Rendering
    is headless (EGL).
    ``reset(options={"reset_to_state": s})`` restores a robomimic ``states`` row (sim
    time, qpos, qvel); ``options={"model_file": xml}`` first loads a demo's own MJCF
    (robomimic files store one per demo).
    """

    #: reward_kind "events": each event's reward is paid once, on the step it happens
    #: (RL fine-tuning's reward="auto" reads it: imle_agents/finetune/latent.py)
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20,
                "reward_kind": "events"}

    def __init__(self, task: str, obs_type: str = "state", render_mode: str | None = None,
                 camera_size: int = 84, render_size: int = 256,
                 robosuite_kwargs: dict[str, Any] | None = None,
                 fast_rendering: bool = True) -> None:
        self.task: Task = task_for(task)
        if obs_type not in ("state", "pixels_agent_pos"):
            raise InvalidInput(f"unknown obs_type {obs_type!r}; choose state or pixels_agent_pos")
        if render_mode not in (None, "rgb_array"):
            raise InvalidInput(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.obs_type, self.render_mode = obs_type, render_mode
        self.camera_size, self.render_size = int(camera_size), int(render_size)
        self._env = self._make_robosuite(robosuite_kwargs, fast_rendering)
        low, high = self._env.action_spec
        self.action_space = spaces.Box(low.astype(np.float32), high.astype(np.float32),
                                       dtype=np.float32)
        raw = self._env._get_observations(force_update=True)
        self.observation_space = self._space_for(self._observation(raw))

    # -- construction ------------------------------------------------------------------
    def _make_robosuite(self, file_kwargs: dict[str, Any] | None, fast_rendering: bool):
        suite = import_robosuite()
        kwargs = config.robosuite_kwargs(file_kwargs)
        kwargs.setdefault("robots", ["Panda"] * self.task.n_robots)
        if self.task.n_robots == 2:
            kwargs.setdefault("env_configuration", "opposed")
        pixels = self.obs_type != "state"
        offscreen = pixels or self.render_mode == "rgb_array"
        kwargs.update(
            has_renderer=False, has_offscreen_renderer=offscreen, use_camera_obs=pixels,
            use_object_obs=True, camera_names=list(self.task.cameras),
            camera_heights=self.camera_size, camera_widths=self.camera_size,
            ignore_done=True, horizon=self.task.horizon, hard_reset=False)
        # robosuite draws model sizes (Lift's cube) from env.rng while building the model;
        # seeding it makes every instance the same env, so a reset seed reproduces across
        # processes (reset() reseeds the same generator for each episode).
        kwargs.setdefault("seed", 0)
        env_class = suite.environments.base.REGISTERED_ENVS[self.task.robosuite_name]
        # Subclasses such as PickPlaceCan take **kwargs: accept what any base class names.
        accepted = {name for cls in env_class.__mro__ if "__init__" in vars(cls)
                    for name in inspect.signature(cls.__init__).parameters} - {"self"}
        kwargs = config.drop_unknown(kwargs, accepted, f"robosuite {self.task.robosuite_name}")
        self.robosuite_kwargs = kwargs
        return (_fast_rendering(env_class) if fast_rendering else env_class)(**kwargs)

    def _space_for(self, obs) -> spaces.Space:
        def box(x: np.ndarray) -> spaces.Box:
            if x.dtype == np.uint8:
                return spaces.Box(0, 255, x.shape, np.uint8)
            return spaces.Box(-np.inf, np.inf, x.shape, np.float32)

        if isinstance(obs, dict):
            return spaces.Dict({k: box(v) for k, v in obs.items()})
        return box(obs)

    # -- observations ------------------------------------------------------------------
    def _robomimic_obs(self, raw: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        obs = {"object": raw["object-state"]}
        for key in self.task.low_dim_keys[:-1]:
            obs[key] = raw[key]
        return {k: np.asarray(v, np.float32) for k, v in obs.items()}

    def _observation(self, raw: dict[str, np.ndarray]):
        low_dim = self._robomimic_obs(raw)
        if self.obs_type == "state":
            return flat_state(low_dim, self.task)
        # The cameras must show where the objects are: their simulator state stays out,
        # as in robomimic's image datasets.
        proprio = {k: v for k, v in low_dim.items() if k != "object"}
        images = {k: np.ascontiguousarray(raw[k][::-1]) for k in self.task.image_keys}
        return {**proprio, **images}

    def _own_gl_context(self) -> None:
        """Make this env's render context the current one before robosuite renders.

        robosuite makes its EGL context current once, when it creates it, and renders into
        whatever context is current after that: another env made or closed in the same
        process (``check_env`` makes and closes one; so does an eval env beside a training
        env) leaves it drawing into nothing, and the camera images come back black or as
        noise."""
        context = self._env.sim._render_context_offscreen
        if context is not None:
            context.gl_ctx.make_current()

    def expert_state(self) -> RobosuiteView:
        self._own_gl_context()
        return RobosuiteView(self._env._get_observations(), self._env)

    def recording_attrs(self) -> dict[str, str]:
        """The MJCF this episode runs in, which robomimic's files keep per demo."""
        return {"model_file": self._env.sim.model.get_xml()}

    def hold_action(self) -> np.ndarray:
        """Zero motion with the grippers left as they are (robosuite moves a gripper by
        the sign of its command, so 0 holds it)."""
        return np.zeros(self.action_space.shape, np.float32)

    def _refresh_controllers(self) -> None:
        """With lite physics the arm controllers cache kinematics between steps: refresh
        them from the current state, or the first step acts on the previous one."""
        for robot in self._env.robots:
            for controller in robot.composite_controller.part_controllers.values():
                controller.update(force=True)
                controller.reset_goal()

    def _reset_grippers(self) -> None:
        """robosuite keeps each gripper's command in the gripper model and never resets
        it without a hard reset; zero it, so an episode does not inherit the last one's."""
        for robot in self._env.robots:
            for gripper in robot.gripper.values():
                if hasattr(gripper, "current_action"):
                    gripper.current_action = np.zeros_like(gripper.current_action)

    # -- Gymnasium API -----------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        # robosuite draws placements and arm noise from env.rng; reseed it in place so the
        # placement samplers, which hold a reference to it, see the new stream.
        fresh = np.random.default_rng(int(self.np_random.integers(2**63)))
        self._env.rng.bit_generator.state = fresh.bit_generator.state
        model_file = (options or {}).get("model_file")
        if model_file is not None:
            # A demo's own MJCF (robomimic's per-demo ``model_file``), with its asset paths
            # pointed at this robosuite install, as robomimic's playback does.
            self._env.reset_from_xml_string(self._env.edit_model_xml(model_file))
        self._own_gl_context()
        raw = self._env.reset()
        self._reset_grippers()
        self._refresh_controllers()
        state = (options or {}).get("reset_to_state")
        if state is not None:
            raw = self._restore_state(state)
        return self._observation(raw), {"is_success": bool(self._env._check_success())}

    def _restore_state(self, state: np.ndarray) -> dict[str, np.ndarray]:
        """Set the simulator to a robomimic ``states`` row; returns raw observations.

        A row holds time, qpos and qvel, not the grippers' commands (set to their
        episode-start value) nor the pose the OSC's nullspace pulls the arm towards
        (robosuite takes it from the arm at reset; set to the restored arm's pose, as a
        reset there would): replay from an episode's first state is then exact."""
        state = np.asarray(state, dtype=np.float64)
        expected = self._env.sim.get_state().flatten().shape
        if state.shape != expected:
            raise InvalidInput(f"reset_to_state needs a state of shape {expected} for "
                               f"{self.task.env_id}, got {state.shape}")
        self._env.sim.set_state_from_flattened(state)
        self._env.sim.forward()
        self._reset_grippers()
        self._refresh_controllers()
        qpos = self._env.sim.data.qpos
        for robot in self._env.robots:
            for controller in robot.composite_controller.part_controllers.values():
                controller.update_initial_joints(qpos[controller.qpos_index])
        self._own_gl_context()
        return self._env._get_observations(force_update=True)

    def observation_at(self, state: np.ndarray):
        """The observation at a ``states`` row, without resetting the episode (what
        re-rendering a demo file's images needs: a robosuite reset costs several times
        the render). Call after a ``reset``."""
        return self._observation(self._restore_state(state))

    def get_state(self) -> np.ndarray:
        """robomimic's flattened simulator state: time, qpos, qvel."""
        return np.asarray(self._env.sim.get_state().flatten(), dtype=np.float64)

    def step(self, action):
        action = np.asarray(action, dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise InvalidInput(f"action must have shape {self.action_space.shape}, "
                               f"got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise InvalidInput(f"action holds NaN or inf: {action}")
        self._own_gl_context()
        raw, _, _, _ = self._env.step(np.clip(action, -1.0, 1.0))
        success = bool(self._env._check_success())
        return self._observation(raw), float(success), success, False, {"is_success": success}

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        self._own_gl_context()
        frame = self._env.sim.render(camera_name=self.task.render_camera,
                                     width=self.render_size, height=self.render_size)
        return np.ascontiguousarray(frame[::-1])

    def close(self) -> None:
        if getattr(self, "_env", None) is not None:
            self._env.close()
            self._env = None


_FAST: dict[type, type] = {}


def _fast_rendering(env_class: type) -> type:
    """``env_class`` with shadows, multisampling and reflections off in the model before
    robosuite makes its render context (an 84x84 Lift camera frame: 11 ms instead of 24
    on this CPU's software EGL). One subclass per task class, made once."""
    if env_class not in _FAST:
        def _initialize_sim(self, xml_string=None):
            env_class._initialize_sim(self, xml_string)
            model = self.sim.model._model
            model.vis.quality.shadowsize, model.vis.quality.offsamples = 0, 0
            model.light_castshadow[:] = 0
            model.mat_reflectance[:] = 0  # a reflective table renders the scene twice

        _FAST[env_class] = type(f"Fast{env_class.__name__}", (env_class,),
                                {"_initialize_sim": _initialize_sim})
    return _FAST[env_class]
