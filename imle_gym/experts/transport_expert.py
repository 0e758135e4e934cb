"""A scripted Transport demonstrator: two opposed Pandas move a hammer from its lidded
bin on one table into the target bin on the other, and the trash out of that target bin
into the trash bin, from robosuite's privileged state.

- **Arm 0** (the start table's side): lift the lid off by its handle and set it down
  beside the bin; grip the hammer's handle from above, lift it out, turn it level with
  the handle pointing across the gap, and hold it out over the gap between the tables.
- **Arm 1** (the target table's side): pick the trash cube out of the target bin and
  drop it in the trash bin; then grip the held-out hammer's free end from above, and
  once arm 0 has let go, carry it over the target bin and lower it in.

The arms work at once; the hand-over is where one waits for the other. The episode's
mode (``strategy``) is which end of the handle arm 0 holds (so which end arm 1 takes)
and which way the hammer lies in the target bin.
"""

from __future__ import annotations

import numpy as np

from imle_gym.experts.robomimic_experts import (
    CLOSE,
    OPEN,
    StagedExpert,
    _transforms,
    angle_between,
    rot_z,
    wrap,
)

DOWN = np.array([0.0, 0.0, -1.0])
LIFT_Z = 1.10  # carrying height, world z (the tables' tops are at 0.80, bin walls 0.15)
HANDOVER_Z = 1.04  # the hammer's height over the gap: the wrists level with the shoulders
HANDOVER_Y = -0.01  # where arm 0 holds the handle over the gap
LID_DROP = np.array([-0.19, -0.45])  # beside the start bin, on the start table
BIN_HOVER = (0.17, 0.22)  # over an object in a bin: the hand clears its 15 cm walls


def hand_rot(across: np.ndarray, down: np.ndarray = DOWN) -> np.ndarray:
    """The hand rotation with its fingers closing along ``across`` and pointing ``down``
    (columns: across x down, across, down)."""
    y = across / np.linalg.norm(across)
    z = down / np.linalg.norm(down)
    return np.c_[np.cross(y, z), y, z]


def toward(eef: np.ndarray, target: np.ndarray, step: float) -> np.ndarray:
    """``target``, or the point ``step`` metres from ``eef`` on the way to it: a held
    object is carried at a walking pace, not at the arm's 1 m/s."""
    gap = target - eef
    distance = np.linalg.norm(gap)
    return target if distance <= step else eef + gap * (step / distance)


def turn_toward(rot: np.ndarray, goal: np.ndarray, step: float) -> np.ndarray:
    """``goal``, or the rotation ``step`` radians from ``rot`` on the way to it (a
    hammer swung at the wrist's full 10 rad/s slides out of the fingers)."""
    tf = _transforms()
    turn = tf.quat2axisangle(tf.mat2quat(goal @ rot.T))
    angle = np.linalg.norm(turn)
    if angle <= step:
        return goal
    return tf.quat2mat(tf.axisangle2quat(turn * (step / angle))) @ rot


def nearer(rots: list[np.ndarray], to: np.ndarray) -> np.ndarray:
    return min(rots, key=lambda r: angle_between(r, to))


class TransportArm(StagedExpert):
    """One arm's stages; ``partner`` is the other arm (set by :class:`TransportExpert`)."""

    partner: TransportArm
    descend_tol, stall_dz = 0.006, 0.02

    def __init__(self, arm: str) -> None:
        super().__init__()
        self.arm = arm

    # -- the hammer: handle along its local z, head at +z --------------------------------
    def hammer(self, view) -> tuple[np.ndarray, np.ndarray]:
        env = view.env
        body = env.sim.model.body_name2id(env.transport.objects["payload"].root_body)
        return (np.array(env.sim.data.body_xpos[body]),
                np.array(env.sim.data.body_xmat[body]).reshape(3, 3))

    def handle_point(self, view, along: float) -> np.ndarray:
        pos, rot = self.hammer(view)
        return pos + along * rot[:, 2]

    def handle_grasp(self, view, along: float, like: np.ndarray | None = None):
        """A grip from above at ``along`` metres up the handle, fingers across it, turned
        the nearer way to ``like`` (default: the hand's start)."""
        _, rot = self.hammer(view)
        axis = rot[:, 2]
        across = np.cross(np.array([0.0, 0.0, 1.0]), axis)
        across /= max(np.linalg.norm(across), 1e-6)
        return self.handle_point(view, along), nearer(
            [hand_rot(across), hand_rot(-across)], self.home if like is None else like)

    def swing(self, view, along: float, goal_point, heading: float, eef, rot,
              step: float = 0.05, max_turn: float = 0.12):
        """The next hand pose on the way to putting the handle's point ``along`` at
        ``goal_point`` with the handle (toward the head) pointing at ``heading`` (yaw):
        the hand, still pointing down, turns about the vertical at most ``max_turn``
        radians a step, moving at most ``step`` metres, so the hammer cannot slip."""
        pos, body_rot = self.hammer(view)
        axis = body_rot[:, 2]
        turn = float(np.clip(wrap(heading - np.arctan2(axis[1], axis[0])), -max_turn,
                             max_turn))
        spin = rot_z(turn)
        held = pos + along * axis
        return toward(eef, goal_point + spin @ (eef - held), step), spin @ rot

    def approach(self, view, eef, rot):
        """Over the grasp; at the far end of an arm's reach the wrist may stop a few
        degrees short of the turn, which is then close enough."""
        target, target_rot, gripper, done = super().approach(view, eef, rot)
        late = self.timer > 40 and self.near(eef[:2], target[:2], 0.006) and \
            self.aligned(rot, target_rot, 0.15)
        return target, target_rot, gripper, done or late

    def fingers_open(self, view) -> bool:
        fingers = np.asarray(view.obs[f"{self.arm}_gripper_qpos"])
        return fingers[0] - fingers[1] > 0.07

    def hold_still(self, eef, rot):
        if self.timer == 0:
            self.hold, self.hold_rot = eef.copy(), rot.copy()
        return self.hold, self.hold_rot

    def release(self, view, eef, rot, patience: int = 30):
        """Open where the hand is; done once the fingers are apart (or after ``patience``
        steps)."""
        target, target_rot = self.hold_still(eef, rot)
        return target, target_rot, OPEN, (self.fingers_open(view) and self.timer > 6) or \
            self.timer > patience

    def rise(self, view, eef, rot):
        target, target_rot = self.hold_still(eef, rot)
        return np.r_[target[:2], LIFT_Z], target_rot, OPEN, eef[2] > LIFT_Z - 0.03 or \
            self.timer > 60


class HammerArm(TransportArm):
    """Arm 0: the lid off, the hammer out and held over the gap until arm 1 has it."""

    stages = ("approach", "descend", "grasp", "lift", "lid_aside", "lid_down", "release",
              "rise", "to_hammer", "approach", "descend", "grasp", "lift", "present",
              "wait", "let_go", "back_off")

    def plan(self) -> None:
        self.item = "lid"
        self.hover = float(self.rng.uniform(0.05, 0.08))
        self.depth = float(self.rng.uniform(-0.004, 0.004))
        self.squeeze = int(self.rng.integers(6, 11))
        self.hold_butt = bool(self.rng.random() < 0.5)  # which end arm 0 holds
        self.along = float(self.rng.uniform(0.05, 0.07)) * (-1 if self.hold_butt else 1)
        self.lid_drop = LID_DROP + self.rng.uniform(-0.01, 0.01, 2)
        self.handover_x = float(self.rng.uniform(-0.04, 0.04))

    def grasp_target(self, view):
        if self.item == "lid":
            tf = _transforms()
            env = view.env
            handle = env.transport.lid_handle_pos
            bar = tf.quat2mat(env.transport.lid_handle_quat)[:, 1]  # the handle's long side
            across = np.cross(np.array([0.0, 0.0, 1.0]), bar)
            return np.asarray(handle, float), nearer([hand_rot(across), hand_rot(-across)],
                                                     self.home)
        return self.handle_grasp(view, self.along)

    def lift(self, view, eef, rot):
        return np.r_[eef[:2], LIFT_Z], rot, CLOSE, eef[2] > LIFT_Z - 0.03

    def lid_aside(self, view, eef, rot):
        target = np.r_[self.lid_drop, LIFT_Z]
        return target, rot, CLOSE, self.near(eef[:2], target[:2], 0.01)

    def lid_down(self, view, eef, rot):
        target = np.r_[self.lid_drop, 0.86]
        return target, rot, CLOSE, eef[2] < 0.87 or self.timer > 80

    def to_hammer(self, view, eef, rot):
        self.item = "hammer"
        self.hover = float(self.rng.uniform(*BIN_HOVER))
        return eef, rot, OPEN, True

    def heading(self) -> float:
        """The handle's yaw over the gap: its free end toward arm 1 (+y)."""
        return np.pi / 2 if self.hold_butt else -np.pi / 2

    def present(self, view, eef, rot):
        # Arm 0's grip just short of the gap's middle: arm 1 reaches less well this far
        # (its wrist's offset points away from its base in the grip it takes).
        point = np.r_[self.handover_x, HANDOVER_Y, HANDOVER_Z]
        target, target_rot = self.swing(view, self.along, point, self.heading(), eef, rot)
        held = self.handle_point(view, self.along)
        axis = self.hammer(view)[1][:, 2]
        facing = abs(wrap(self.heading() - np.arctan2(axis[1], axis[0]))) < 0.06
        done = self.near(held, point, 0.01) and facing
        return target, target_rot, CLOSE, done or self.timer > 200

    def wait(self, view, eef, rot):
        target, target_rot = self.hold_still(eef, rot)
        return target, target_rot, CLOSE, self.partner.has_hammer

    def let_go(self, view, eef, rot):
        """Open on the hammer arm 1 now holds."""
        return self.release(view, eef, rot, patience=40)

    def back_off(self, view, eef, rot):
        """Straight up off the handle (backing along it would push the head), then away."""
        target, target_rot = self.hold_still(eef, rot)
        out = eef[2] > target[2] + 0.07
        goal = np.r_[target[0], -0.30, LIFT_Z] if out else target + np.r_[0.0, 0.0, 0.09]
        return toward(eef, goal, 0.02), target_rot, OPEN, False

    @property
    def let_go_of_hammer(self) -> bool:
        return self.stages[self.stage] == "back_off" and self.timer > 10


class TrashArm(TransportArm):
    """Arm 1: the trash out of the target bin, then the hammer from arm 0 into it."""

    stages = ("approach", "descend", "grasp", "lift", "over_trash_bin", "drop",
              "release", "rise", "to_hammer", "wait_for_hammer", "approach", "descend",
              "grasp", "take", "lift_out", "carry", "lower", "release", "rise")

    def plan(self) -> None:
        self.item = "trash"
        self.hover = float(self.rng.uniform(*BIN_HOVER))
        self.depth = float(self.rng.uniform(-0.006, 0.002))
        self.squeeze = int(self.rng.integers(6, 11))
        self.drop_z = float(self.rng.uniform(0.90, 0.95))
        self.has_hammer = False

    def grasp_target(self, view):
        tf = _transforms()
        env = view.env
        if self.item == "trash":
            pos = np.asarray(env.transport.trash_pos, float)
            cube = tf.quat2mat(env.transport.trash_quat)
            faces = [hand_rot(sign * cube[:, i]) for i in (0, 1) for sign in (1, -1)]
            return pos, nearer(faces, self.home)
        return self.handle_grasp(view, -self.partner.along)  # the other end

    def lift(self, view, eef, rot):
        return np.r_[eef[:2], LIFT_Z], rot, CLOSE, eef[2] > LIFT_Z - 0.03

    def over_trash_bin(self, view, eef, rot):
        target = np.r_[np.asarray(view.env.transport.trash_bin_pos)[:2], LIFT_Z]
        return target, rot, CLOSE, self.near(eef[:2], target[:2], 0.02)

    def drop(self, view, eef, rot):
        target = np.r_[np.asarray(view.env.transport.trash_bin_pos)[:2], 0.95]
        return target, rot, CLOSE, eef[2] < 0.96 or self.timer > 60

    def to_hammer(self, view, eef, rot):
        self.item = "hammer"
        self.hover = float(self.rng.uniform(0.05, 0.08))  # over the held-out hammer
        return eef, rot, OPEN, True

    def wait_for_hammer(self, view, eef, rot):
        """Hover near the gap until arm 0 holds the hammer out."""
        target = np.r_[0.0, 0.2, HANDOVER_Z + 0.12]  # above the hammer's way in
        ready = self.partner.stages[self.partner.stage] == "wait"
        return target, self.home, OPEN, ready

    def take(self, view, eef, rot):
        """Gripped: say so, and hold until arm 0 has let go."""
        self.has_hammer = True
        target, target_rot = self.hold_still(eef, rot)
        return target, target_rot, CLOSE, self.partner.let_go_of_hammer

    def lift_out(self, view, eef, rot):
        target, target_rot = self.hold_still(eef, rot)
        goal = target + np.r_[0.0, 0.0, 0.06]
        return toward(eef, goal, 0.01), target_rot, CLOSE, eef[2] > goal[2] - 0.01 or \
            self.timer > 40

    def carry(self, view, eef, rot):
        """The hammer's middle over the target bin, the hand turned as it took it (the
        handle across the gap is along the bin's side: no turn is needed)."""
        centre = np.r_[np.asarray(view.env.transport.target_bin_pos)[:2], LIFT_Z]
        pos, _ = self.hammer(view)
        target = toward(eef, eef + centre - pos, 0.04)
        return target, self.hold_rot, CLOSE, self.near(pos[:2], centre[:2], 0.015) or \
            self.timer > 150

    def lower(self, view, eef, rot):
        centre = np.r_[np.asarray(view.env.transport.target_bin_pos)[:2], self.drop_z]
        pos, _ = self.hammer(view)
        target = toward(eef, eef + centre - pos, 0.04)
        return target, self.hold_rot, CLOSE, pos[2] < self.drop_z + 0.01 or self.timer > 80


class TransportExpert:
    """Transport: both arms at once, arm 0 handing the hammer to arm 1 over the gap."""

    def __init__(self) -> None:
        self.arms = (HammerArm("robot0"), TrashArm("robot1"))
        self.arms[0].partner, self.arms[1].partner = self.arms[1], self.arms[0]
        self.strategy = ""

    def reset(self, seed: int | None = None) -> None:
        seeds = np.random.SeedSequence(seed).spawn(2)
        for arm, child in zip(self.arms, seeds):
            arm.reset(int(child.generate_state(1)[0]))
        self.strategy = "hand_over_head" if self.arms[0].hold_butt else "hand_over_butt"

    def act(self, view) -> np.ndarray:
        return np.concatenate([arm.act(view) for arm in self.arms])
