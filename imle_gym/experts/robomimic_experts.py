"""Scripted experts for the robomimic tasks: staged OSC controllers (approach, descend,
grasp, lift, carry, place), varied per episode where a person would vary.

Each reads privileged state (object poses from robosuite) through ``env.expert_state()``
and outputs the env's action: a world-frame position delta (x 0.05 m), an axis-angle
rotation delta (x 0.5 rad) and the gripper (-1 open, +1 close).
"""

from __future__ import annotations

import numpy as np

OPEN, CLOSE = -1.0, 1.0
POS_SCALE, ROT_SCALE = 0.05, 0.5  # what an action of 1 means (robomimic's OSC_POSE)


def _transforms():
    from imle_gym.envs.robomimic.env import import_robosuite

    import_robosuite()  # quietly, if the env has not done it yet
    from robosuite.utils import transform_utils

    return transform_utils


def yaw_of(matrix: np.ndarray) -> float:
    return float(np.arctan2(matrix[1, 0], matrix[0, 0]))


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """The angle (radians) of the rotation taking ``b`` onto ``a``."""
    return float(np.arccos(np.clip((np.trace(a @ b.T) - 1) / 2, -1, 1)))


def wrap(angle: float, period: float = 2 * np.pi) -> float:
    """``angle`` folded into [-period/2, period/2)."""
    return float((angle + period / 2) % period - period / 2)


class StagedExpert:
    """A sequence of named stages, each returning (target position, target rotation,
    gripper) and whether it is done; subclasses define ``stages`` and ``plan``."""

    stages: tuple[str, ...] = ()
    approach_tol = 0.004  # xy distance over the grasp point that ends the approach
    descend_tol = 0.008  # distance to the grasp point that ends the descent
    stall_dz: float | None = None  # a descent stalled this close in z also ends it
    arm = "robot0"  # the robot whose observations it reads (Transport has two)

    def __init__(self) -> None:
        self.rng = np.random.default_rng(0)
        self.strategy = ""

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self.stage, self.timer, self.home = 0, 0, None
        self.integral = np.zeros(3)
        self.gain = float(self.rng.uniform(0.55, 1.0))  # how briskly this person moves
        self.plan()

    def plan(self) -> None:
        """Draw this episode's choices (strategy, heights, offsets)."""

    def act(self, view) -> np.ndarray:
        tf = _transforms()
        obs = view.obs
        eef = np.asarray(obs[f"{self.arm}_eef_pos"], float)
        rot = tf.quat2mat(np.asarray(obs[f"{self.arm}_eef_quat"], float))
        if self.home is None:
            self.home = rot.copy()
        while True:
            target, target_rot, gripper, done = getattr(self, self.stages[self.stage])(view, eef,
                                                                                       rot)
            if done and self.stage < len(self.stages) - 1:
                self.stage, self.timer = self.stage + 1, 0
                self.integral = np.zeros(3)
                continue
            break
        self.timer += 1
        return self.command(eef, rot, target, target_rot, gripper)

    def command(self, eef, rot, target, target_rot, gripper) -> np.ndarray:
        tf = _transforms()
        # P on the position error plus a small, bounded I term: the OSC arm otherwise
        # settles a centimetre or two short of a target it is pushed toward gently.
        error = (target - eef) / POS_SCALE
        self.integral = np.clip(self.integral + 0.15 * error, -0.5, 0.5)
        move = np.clip(error * self.gain + self.integral, -1.0, 1.0)
        err = target_rot @ rot.T
        turn = np.clip(tf.quat2axisangle(tf.mat2quat(err)) / ROT_SCALE * self.gain, -1, 1)
        return np.concatenate([move, turn, [gripper]]).astype(np.float32)

    def grasp_target(self, view) -> tuple[np.ndarray, np.ndarray]:
        """Where (position) and how (rotation) to grip the object now."""
        raise NotImplementedError

    def approach(self, view, eef, rot):
        point, self.grasp_rot = self.grasp_target(view)
        target = point + np.r_[0.0, 0.0, self.hover]
        return target, self.grasp_rot, OPEN, self.near(eef[:2], target[:2], self.approach_tol) \
            and self.aligned(rot, self.grasp_rot)

    def descend(self, view, eef, rot):
        target = self.grasp_target(view)[0] + np.r_[0.0, 0.0, self.depth]
        stalled = self.stall_dz is not None and self.timer > 25 and \
            abs(eef[2] - target[2]) < self.stall_dz
        return target, self.grasp_rot, OPEN, self.near(eef, target, self.descend_tol) or stalled

    def grasp(self, view, eef, rot):
        target = self.grasp_target(view)[0] + np.r_[0.0, 0.0, self.depth]
        return target, self.grasp_rot, CLOSE, self.squeezed(view)

    def grasp_rotation(self, object_yaw: float, symmetry: float) -> np.ndarray:
        """The home (pointing down) orientation turned about z onto ``object_yaw`` modulo
        ``symmetry``, taking the episode's choice among the two nearest grasps."""
        home_yaw = yaw_of(self.home)
        delta = wrap(object_yaw - home_yaw, symmetry)
        if self.alternate_grasp:
            delta -= np.sign(delta) * symmetry if delta else symmetry
        return rot_z(delta) @ self.home

    def squeezed(self, view) -> bool:
        """The gripper has closed for the episode's minimum time and its fingers stopped."""
        fingers = np.asarray(view.obs[f"{self.arm}_gripper_qpos"])
        moved = fingers[0] - fingers[1] < 0.075  # they have started to close (0.08 open)
        still = np.abs(np.asarray(view.obs[f"{self.arm}_gripper_qvel"])).max() < 0.01
        return self.timer >= self.squeeze and ((moved and still) or self.timer > 30)

    @staticmethod
    def near(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
        return bool(np.linalg.norm(np.asarray(a) - np.asarray(b)) < tol)

    @staticmethod
    def aligned(rot: np.ndarray, target_rot: np.ndarray, tol: float = 0.06) -> bool:
        return angle_between(target_rot, rot) < tol


class LiftExpert(StagedExpert):
    """Lift: turn onto one of the cube's two grasp axes, descend, close, lift."""

    stages = ("approach", "descend", "grasp", "lift")
    approach_tol = 0.01

    def plan(self) -> None:
        self.alternate_grasp = bool(self.rng.random() < 0.5)
        self.strategy = "grasp_b" if self.alternate_grasp else "grasp_a"
        self.hover = float(self.rng.uniform(0.05, 0.12))
        self.offset = self.rng.uniform(-0.006, 0.006, 2)
        self.depth = float(self.rng.uniform(-0.012, 0.0))
        self.squeeze = int(self.rng.integers(6, 11))
        self.lift_height = float(self.rng.uniform(0.10, 0.18))

    def grasp_target(self, view):
        tf = _transforms()
        cube = np.asarray(view.obs["cube_pos"], float)
        yaw = yaw_of(tf.quat2mat(np.asarray(view.obs["cube_quat"], float)))
        return cube + np.r_[self.offset, 0.0], self.grasp_rotation(yaw, np.pi / 2)

    def lift(self, view, eef, rot):
        if self.timer == 0:  # straight up from where the grasp closed
            self.lift_target = np.r_[eef[:2], eef[2] + self.lift_height]
        return self.lift_target, self.grasp_rot, CLOSE, False


class CanExpert(StagedExpert):
    """Can: grasp the can from above, lift clear of the bin walls, carry it to its
    compartment of the right bin (straight, or out along y first), lower and let go."""

    stages = ("approach", "descend", "grasp", "lift", "carry", "lower", "release")
    stall_dz = 0.03

    def plan(self) -> None:
        self.alternate_grasp = False
        self.route = "y_first" if self.rng.random() < 0.5 else "straight"
        self.strategy = self.route
        self.turn = float(self.rng.uniform(-0.5, 0.5))  # a cylinder takes any yaw
        self.hover = float(self.rng.uniform(0.06, 0.11))
        self.offset = self.rng.uniform(-0.005, 0.005, 2)
        self.depth = float(self.rng.uniform(-0.01, 0.01))
        self.squeeze = int(self.rng.integers(6, 11))
        self.carry_z = float(self.rng.uniform(1.03, 1.10))
        # Inside the compartment, on the near side: its far corner is past the arm's reach.
        self.drop_offset = np.r_[self.rng.uniform(-0.05, -0.005), self.rng.uniform(-0.07, -0.02)]
        self.drop_z = float(self.rng.uniform(0.96, 1.0))

    def _can(self, view):
        return np.asarray(view.obs["Can_pos"], float)

    def _goal(self, view):
        env = view.env
        return env.target_bin_placements[env.object_to_id["can"]][:2] + self.drop_offset

    def grasp_target(self, view):
        return self._can(view) + np.r_[self.offset, 0.0], rot_z(self.turn) @ self.home

    def lift(self, view, eef, rot):
        target = np.r_[eef[:2], self.carry_z]
        if self.route == "y_first":
            target[1] = min(eef[1] + 0.02, self._goal(view)[1])
        return target, self.grasp_rot, CLOSE, eef[2] > self.carry_z - 0.02

    def carry(self, view, eef, rot):
        goal = self._goal(view)
        target = np.r_[goal, self.carry_z]
        if self.route == "y_first" and abs(eef[1] - goal[1]) > 0.03:
            target[0] = eef[0]
        return target, self.grasp_rot, CLOSE, self.near(eef[:2], goal, 0.012) or \
            (self.timer > 60 and self.near(eef[:2], goal, 0.03))

    def lower(self, view, eef, rot):
        target = np.r_[self._goal(view), self.drop_z]
        return target, self.grasp_rot, CLOSE, eef[2] < self.drop_z + 0.01

    def release(self, view, eef, rot):
        return np.r_[self._goal(view), self.drop_z + 0.03], self.grasp_rot, OPEN, False


class SquareExpert(StagedExpert):
    """Square: grasp the nut by its handle, lift it over the peg, turn it square to the
    peg while carrying (the nearer of the turns that line it up), lower it on, let go."""

    stages = ("approach", "descend", "grasp", "lift", "carry", "lower", "release")
    HANDLE = 0.054  # handle site from the nut's centre, along the nut's x axis
    descend_tol, stall_dz = 0.006, 0.02

    def plan(self) -> None:
        self.alternate_grasp = False
        self.hover = float(self.rng.uniform(0.05, 0.10))
        self.along = float(self.rng.uniform(0.0, 0.01))  # outward on the handle, off the ring
        self.depth = float(self.rng.uniform(-0.008, 0.004))
        self.squeeze = int(self.rng.integers(6, 11))
        self.carry_z = float(self.rng.uniform(1.02, 1.08))
        self.turn_first = bool(self.rng.random() < 0.5)
        self.strategy = "turn_then_move" if self.turn_first else "turn_while_moving"
        self.regrasps = 0

    def _nut(self, view):
        tf = _transforms()
        pos = np.asarray(view.obs["SquareNut_pos"], float)
        axis = tf.quat2mat(np.asarray(view.obs["SquareNut_quat"], float))[:, 0]
        return pos, axis, float(np.arctan2(axis[1], axis[0]))

    def _handle(self, view):
        pos, axis, yaw = self._nut(view)
        return pos + (self.HANDLE + self.along) * axis, yaw

    def grasp_target(self, view):
        handle, yaw = self._handle(view)
        return handle, self.grasp_rotation(yaw + np.pi / 2, np.pi)  # fingers across the bar

    def holding(self, view, eef) -> bool:
        handle, _ = self._handle(view)
        return self.near(handle, eef, 0.04)

    def act(self, view) -> np.ndarray:
        # A nut that slipped out is picked up again, as a person would.
        stage = self.stages[self.stage]
        lost = stage in ("lift", "carry", "lower") and not self.holding(
            view, np.asarray(view.obs["robot0_eef_pos"], float))
        missed = stage == "release" and self.timer > 20 and not view.env._check_success()
        if lost or missed:
            self.stage, self.timer = 0, 0
            self.regrasps += 1
        return super().act(view)

    def lift(self, view, eef, rot):
        return np.r_[eef[:2], self.carry_z], rot, CLOSE, eef[2] > self.carry_z - 0.015

    def _over_peg(self, view, eef, rot, z):
        """The eef pose that puts the nut's centre at the peg's xy, squared to it."""
        nut, _, yaw = self._nut(view)
        peg = view.env.sim.data.body_xpos[view.env.peg1_body_id]
        turn = wrap(-yaw, np.pi / 2)
        spin = rot_z(turn)
        target = np.r_[peg[:2] - (spin[:2, :2] @ (nut[:2] - eef[:2])), z]
        return target, spin @ rot, abs(turn), nut, peg

    def carry(self, view, eef, rot):
        target, target_rot, turn, _, _ = self._over_peg(view, eef, rot, self.carry_z)
        if self.turn_first and turn > 0.05:
            target = np.r_[eef[:2], self.carry_z]
        done = self.near(eef[:2], target[:2], 0.004) and turn < 0.03
        return target, target_rot, CLOSE, done

    def lower(self, view, eef, rot):
        # Down only while the nut's hole is over the peg; lifted a little to re-centre
        # when it has drifted off (it would otherwise sit jammed on the peg's top).
        target, target_rot, _, nut, peg = self._over_peg(view, eef, rot, eef[2])
        off = np.linalg.norm(nut[:2] - peg[:2])
        if off < 0.003:
            target[2] = eef[2] - 0.02
        elif off > 0.006:
            target[2] = eef[2] + 0.01
        return target, target_rot, CLOSE, nut[2] < peg[2] + 0.06 or self.timer > 120

    def release(self, view, eef, rot):
        return np.r_[eef[:2], eef[2] + 0.02], rot, OPEN, False
