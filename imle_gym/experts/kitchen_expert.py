"""A scripted Franka Kitchen demonstrator: the four D4RL tasks in an order drawn per seed.

Per task, a short list of waypoints for the ``end_effector`` site (position, hand
orientation, gripper open or closed), built from the task's own sites when the task
starts and jittered per seed:

- **microwave**: grasp the vertical handle bar from the front, fingers either side of
  it, and carry the grasp round the door's hinge until the door is open;
- **kettle**: grasp the handle bar from above with the hand leaning toward the robot (so
  the wrist passes under the hood), lift it 5 cm, carry it to the back burner, set it
  down, let go and back out along the approach;
- **light switch**: the closed fingers go to the right of the switch and sweep it left;
- **slide cabinet**: the closed fingers go to the left of the handle and push it right.

A task whose waypoints run out before it counts is tried once more from where things
are. The kettle starts from Franka's ready posture and the microwave (when not first)
from the env's start posture, each reached by a joint-space move: the IK (damped least
squares on a copy of the simulator's data, joint-limit clamping, a pull toward the
ready posture in the null space) reaches each from its own family of arm postures
only. An integral term on the servo's lag holds the arm up against gravity. The order
of the tasks is the demonstration's mode (``strategy``); all 24 orders of four tasks
are drawn with equal chance.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from imle_gym.envs.kitchen.env import ARM_JOINTS, ROBOT_DOF
from imle_gym.errors import InvalidInput

SCRIPTED = ("microwave", "kettle", "light switch", "slide cabinet")

STEP_SECONDS = 0.16  # an action of 1 moves a joint target by 2 rad/s * 0.08 s
#: Hand orientations as columns (x, y, z) of the site frame: z is the approach
#: direction, y the direction the fingers open along.
FORWARD = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # +y, fingers along x
DOWN = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])  # -z, fingers along y
KETTLE_GOAL = np.array([-0.23, 0.75, 1.62])  # gymnasium-robotics' goal of the kettle body
KETTLE_HANDLE = np.array([0.0, 0.0, 0.259])  # kettle_site in the kettle's frame
KETTLE_PITCH = 0.6  # radians the hand leans toward the robot while it holds the kettle
MICROWAVE_OPEN = -0.75  # the microwave task's goal joint value
#: Franka's usual ready posture (facing the kitchen: the base is turned to face +y).
READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
LIMIT_MARGIN = 0.01  # radians kept from each joint limit


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class Waypoint:
    """Move the site to ``pos`` with orientation ``rot``; done within ``tol`` metres or
    after ``max_steps`` steps; ``grip`` is +1 (open) or -1 (closed)."""

    pos: np.ndarray
    rot: np.ndarray
    grip: float
    tol: float = 0.02
    max_steps: int = 40
    hold: int = 0  # steps to stay once reached (for the fingers to close or open)
    joints: np.ndarray | None = None  # a joint-space move to this arm posture instead
    free_yaw: bool = False  # only the site's x axis must match (turning about it is free)
    speed: float | None = None  # metres per step at most (None: the expert's speed)


@dataclass
class KitchenExpertConfig:
    speed: float = 0.07  # metres per step the site target moves at most
    turn: float = 0.25  # radians per step the orientation target turns at most
    damping: float = 0.05  # DLS damping
    posture_gain: float = 0.1  # null-space pull toward the ready posture
    jitter: float = 0.01  # metres of waypoint jitter per seed
    integral: float = 0.3  # gain of the servo-lag integral (per step)
    max_offset: float = 0.15  # radians the integral may add per joint
    max_lead: float = 0.25  # radians the joint reference may run ahead of the joints
    joint_speed: float = 0.16  # radians per step of a joint-space move
    orders: list[tuple[str, ...]] | None = None  # draw among these orders only


class KitchenExpert:
    """Scripted expert for ``imle/Kitchen-v0``; reads the simulator (the env itself)."""

    env_id = "imle/Kitchen-v0"

    def __init__(self, config: KitchenExpertConfig | None = None) -> None:
        self.config = config or KitchenExpertConfig()
        self.reset(seed=0)

    def reset(self, seed: int | None = None, order: tuple[str, ...] | None = None) -> None:
        """New episode: ``seed`` draws the task order (or pass ``order``) and the jitter."""
        self.rng = np.random.default_rng(seed)
        self._order_keys = self.rng.random(8)  # sorting the tasks by these draws the order
        self.forced = order
        self.order: tuple[str, ...] = ()
        self.plan: list[Waypoint] = []
        self.task: str | None = None
        self.queue: list[str] | None = None
        self.steps_here = self.held = self.retries_left = 0
        self.speed = self.config.speed * self.rng.uniform(0.85, 1.15)
        self._ik = None
        self._qref: np.ndarray | None = None
        self._offset = np.zeros(ARM_JOINTS)

    @property
    def strategy(self) -> str:
        return " > ".join(self.order)

    # -- acting ------------------------------------------------------------------------
    def act(self, env) -> np.ndarray:
        if self.queue is None:
            self._start(env)
        if (self.task is not None and not self._finishing and self.task in env.completed
                and self.task != "kettle"):  # the kettle is set down before letting go
            self._finish(env)
        if self.plan:
            wp = self.plan[0]
            reached = (np.linalg.norm(self._site_pos(env) - wp.pos) < wp.tol if wp.joints is None
                       else np.abs(env.data.qpos[:ARM_JOINTS] - wp.joints).max() < wp.tol)
            self.steps_here += 1
            self.held += reached
            if (reached and self.held > wp.hold) or self.steps_here > wp.max_steps:
                self.plan.pop(0)
                self.steps_here = self.held = 0
        if not self.plan:
            if (self.task is not None and not self._finishing and self.task not in env.completed
                    and self.retries_left > 0):
                self.retries_left -= 1  # the plan ran out before the task counted: again
                self.plan = self._task_plan(env, self.task)
            elif self.task is not None and not self._finishing:
                self._finish(env)  # done, or out of tries
            elif self.queue:
                last, self.task = self.task, self.queue.pop(0)
                self._finishing, self.retries_left = False, 1
                self.plan = self._task_plan(env, self.task)
                hub = self._hub(self.task, first=last is None)
                if hub is not None:
                    self.plan.insert(0, hub)
            else:
                return self._hold(env)
        self._last = self.plan[0]
        return self._move(env, self.plan[0])

    def _start(self, env) -> None:
        tasks = tuple(env.tasks)
        unscripted = sorted(set(tasks) - set(SCRIPTED))
        if unscripted:
            raise InvalidInput(f"the Kitchen expert has scripts for {list(SCRIPTED)}, not "
                               f"{unscripted}; make the env with tasks among those, or record "
                               "these tasks by teleoperation")
        orders = self.config.orders
        if self.forced is not None:
            self.order = tuple(self.forced)
        elif orders:
            self.order = tuple(orders[int(self._order_keys[0] * len(orders))])
        else:  # every order of the env's tasks equally likely
            self.order = tuple(tasks[i] for i in np.argsort(self._order_keys[:len(tasks)]))
        self.queue = list(self.order)
        self._finishing = False
        # Leave the start posture (shoulder at its limit, elbow turned back) for the
        # ready posture first: from there every task is in reach of the IK.
        self._start_posture = env.data.qpos[:ARM_JOINTS].copy()
        self.plan = []
        self._ik = mujoco.MjData(env.model)
        self._site = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_SITE, "end_effector")
        self._limits = env.model.jnt_range[:ARM_JOINTS].copy()

    def _finish(self, env) -> None:
        """Let go and back away from the task just done, then return to the ready
        posture in joint space (clear of every object, and a good start for the IK)."""
        self._finishing = True
        site, rot = self._site_pos(env), self._site_rot(env)
        if self.task == "kettle":
            back = site - 0.09 * rot[:, 2]  # out of the handle along the approach, then
            away = [Waypoint(site.copy(), rot, 1.0, hold=2),  # toward the robot, under the hood
                    Waypoint(back, rot, 1.0, tol=0.03, max_steps=8),
                    Waypoint(back + [0.0, -0.15, 0.02], rot, 1.0, tol=0.06, max_steps=8)]
        else:
            away = [Waypoint(site + [0.0, -0.12, 0.03], rot, 1.0, tol=0.04, max_steps=10)]
        self.plan = away

    def _hub(self, task: str, first: bool) -> Waypoint | None:
        """The joint-space move a task starts with: the kettle from the ready posture
        (elbow up, above the stove), the microwave from the start posture (shoulder
        leaning out, the only family of the IK that reaches round the door); the switch
        and the cabinet from wherever the arm is."""
        if task == "kettle":
            posture = READY
        elif task == "microwave" and not first:
            posture = self._start_posture
        else:
            return None
        return Waypoint(np.zeros(3), np.eye(3), -1.0, tol=0.25, max_steps=18,
                        joints=posture.copy())

    # -- the tasks ---------------------------------------------------------------------
    def _jitter(self) -> np.ndarray:
        return self.rng.uniform(-1, 1, 3) * self.config.jitter

    def _task_plan(self, env, task: str) -> list[Waypoint]:
        d = env.data
        if task == "light switch":
            s = d.site("light_site").xpos.copy() + self._jitter() * np.array([0, 0, 0.5])
            return [Waypoint(s + [0.10, -0.12, 0.0], FORWARD, -1.0, tol=0.06),
                    Waypoint(s + [0.06, 0.0, 0.0], FORWARD, -1.0, tol=0.03, max_steps=12),
                    Waypoint(s + [-0.18, 0.0, 0.0], FORWARD, -1.0, max_steps=20, speed=0.035)]
        if task == "slide cabinet":
            s = d.site("slide_site").xpos.copy() + self._jitter() * np.array([0, 0, 1])
            return [Waypoint(s + [-0.08, -0.12, 0.0], FORWARD, -1.0, tol=0.06),
                    Waypoint(s + [-0.06, 0.0, 0.0], FORWARD, -1.0),
                    Waypoint(s + [0.40, 0.0, 0.0], FORWARD, -1.0, max_steps=25)]
        if task == "microwave":
            return self._microwave_plan(env)
        if task == "kettle":
            # Fingers either side of the handle bar, the hand pitched toward the robot so
            # that the wrist stays clear of the hood over the back burners.
            handle = d.site("kettle_site").xpos.copy()
            goal = KETTLE_GOAL + KETTLE_HANDLE + self._jitter() * np.array([1, 1, 0])
            rot = rot_x(KETTLE_PITCH) @ DOWN
            approach = rot[:, 2]  # the fingers go down this line onto the bar
            return [Waypoint(handle - 0.12 * approach, rot, 1.0, tol=0.04),
                    Waypoint(handle - 0.04 * approach, rot, 1.0, tol=0.015, speed=0.03),
                    Waypoint(handle, rot, 1.0, tol=0.015, speed=0.02),
                    Waypoint(handle, rot, -1.0, tol=0.02, hold=4),
                    Waypoint(handle + [0, 0, 0.05], rot, -1.0, tol=0.02, speed=0.015),
                    Waypoint(goal + [0, 0, 0.05], rot, -1.0, tol=0.02, speed=0.02, max_steps=40),
                    Waypoint(goal + [0, 0, 0.005], rot, -1.0, tol=0.015, speed=0.015)]
        raise InvalidInput(f"the Kitchen expert has no script for task {task!r}")

    def _microwave_plan(self, env) -> list:
        """Grasp the handle bar from the front (fingers either side of it, a little
        behind its axis) and carry the grasp round the hinge; the hand may turn about
        the bar as it goes (``free_yaw``), which keeps the arm inside its joint limits."""
        door = env.data.body("microdoorroot")
        frame = door.xmat.reshape(3, 3)
        free, out = frame[:, 0], -frame[:, 1]  # toward the free edge; out of the door
        rot = np.column_stack([np.cross(free, -out), free, -out])
        handle = env.data.site("microhandle_site").xpos.copy()
        front = handle + 0.26 * out  # in front of the kettle's left edge, then in
        grasp = handle - 0.015 * out
        plan: list = [Waypoint(front + [0.0, -0.05, 0.15], rot, 1.0, tol=0.08),
                      Waypoint(front, rot, 1.0, tol=0.05),
                      Waypoint(handle + 0.10 * out, rot, 1.0, tol=0.02),
                      Waypoint(grasp, rot, 1.0, tol=0.012),
                      Waypoint(grasp, rot, -1.0, tol=0.03, hold=4)]
        return plan + self._arc(door.xpos.copy(), grasp, rot, float(env.data.qpos[22]), -0.9,
                                -1.0)

    @staticmethod
    def _arc(hinge: np.ndarray, start: np.ndarray, rot: np.ndarray, angle: float,
             to: float, grip: float) -> list[Waypoint]:
        """Waypoints carrying ``start`` (and the hand's ``rot``) round the hinge's
        vertical axis from door angle ``angle`` to ``to``, 0.05 rad apart."""
        plan = []
        for target in np.arange(angle - 0.05, to - 1e-9, -0.05):
            turn = rot_z(target - angle)
            plan.append(Waypoint(hinge + turn @ (start - hinge), turn @ rot, grip, tol=0.015,
                                 max_steps=3, free_yaw=True))
        return plan

    # -- motion ------------------------------------------------------------------------
    def _site_pos(self, env) -> np.ndarray:
        return env.data.site_xpos[self._site].copy()

    def _site_rot(self, env) -> np.ndarray:
        return env.data.site_xmat[self._site].reshape(3, 3).copy()

    def _hold(self, env) -> np.ndarray:
        """Stay where the last waypoint left the hand, fingers open."""
        return self._move(env, Waypoint(self._last.pos, self._last.rot, 1.0))

    def _dls(self, jac: np.ndarray, err: np.ndarray) -> np.ndarray:
        """Damped least squares with a pull toward ``READY`` in the null space; a joint
        that would pass its limit is frozen and the rest solve again (limit clamping)."""
        cfg, q = self.config, self._qref
        lo, hi = self._limits[:, 0] + LIMIT_MARGIN, self._limits[:, 1] - LIMIT_MARGIN
        free = np.ones(ARM_JOINTS)
        for _ in range(ARM_JOINTS):
            j = jac * free
            inv = j.T @ np.linalg.inv(j @ j.T + cfg.damping**2 * np.eye(6))
            null = (np.eye(ARM_JOINTS) - inv @ j) @ (cfg.posture_gain * (READY - q)) * free
            dq = inv @ err + null
            stuck = free.astype(bool) & (((q + dq < lo) & (dq < 0)) | ((q + dq > hi) & (dq > 0)))
            if not stuck.any():
                break
            free[stuck] = 0.0
        return np.clip(q + dq, lo, hi) - q

    def _move(self, env, wp: Waypoint) -> np.ndarray:
        """One step toward ``wp``: DLS IK moves a joint reference, and an integral term
        on the servo's lag holds the arm up against gravity (the env's position targets
        are relative to the observed joints, so a plain velocity command sags)."""
        cfg, m, ik = self.config, env.model, self._ik
        q = env.data.qpos[:ARM_JOINTS]
        if self._qref is None:
            self._qref, self._offset = q.copy(), np.zeros(ARM_JOINTS)
        self._offset = np.clip(self._offset + cfg.integral * (self._qref - q),
                               -cfg.max_offset, cfg.max_offset)
        ik.qpos[:] = env.data.qpos
        ik.qpos[:ARM_JOINTS] = self._qref
        mujoco.mj_kinematics(m, ik)
        mujoco.mj_comPos(m, ik)
        dp = wp.pos - ik.site_xpos[self._site]
        dist, speed = np.linalg.norm(dp), wp.speed or self.speed
        if dist > speed:
            dp *= speed / dist
        now = ik.site_xmat[self._site].reshape(3, 3)
        if wp.free_yaw:  # align the x axes only: the rotation between them
            axis = np.cross(now[:, 0], wp.rot[:, 0])
            dw = axis / max(np.linalg.norm(axis), 1e-9) * np.arccos(
                np.clip(now[:, 0] @ wp.rot[:, 0], -1.0, 1.0))
        else:
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, (wp.rot @ now.T).flatten())
            dw = np.zeros(3)
            mujoco.mju_quat2Vel(dw, quat, 1.0)
        angle = np.linalg.norm(dw)
        if angle > cfg.turn:
            dw *= cfg.turn / angle
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, ik, jacp, jacr, self._site)
        jac = np.vstack([jacp, jacr])[:, :ARM_JOINTS]
        if wp.joints is None:
            qref = self._qref + self._dls(jac, np.concatenate([dp, dw]))
        else:
            qref = self._qref + np.clip(wp.joints - self._qref, -cfg.joint_speed, cfg.joint_speed)
        self._qref = q + np.clip(qref - q, -cfg.max_lead, cfg.max_lead)
        target = np.concatenate([self._qref + self._offset, env.data.qpos[ARM_JOINTS:ROBOT_DOF]])
        action = (target - env._robot._last_robot_qpos) / STEP_SECONDS
        action[ARM_JOINTS:] = wp.grip
        return np.clip(action, -1.0, 1.0).astype(np.float32)
