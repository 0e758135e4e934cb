"""A scripted ToolHang demonstrator: stand the hook frame in the stand's mount, then hang
the wrench on the frame's hook, both from robosuite's privileged state.

- **Frame**: grip its grip block from above (fingers across the bar), lift it, turn it
  upright (tip down, hook arm pointing back toward the robot: the hand then points
  sideways, +y; the turns that would point it forward run the wrist into its limit),
  bring the tip over the mount and lower it in, closing the loop on where the tip is.
  Let go, back out along the fingers, rise, and point the hand down again.
- **Wrench**: grip its handle from above, carry it level with the ring over the hook
  post at the arm's end (handle pointing on out past the end), lower the ring round
  the post onto the arm and let go: the handle tips the wrench over the post and it
  hangs from the arm, ring across it.

Every move is an object pose the hand is driven to through the grasp it holds now
(the object's pose in the hand, read each step), so a grasp that landed a few
millimetres off is corrected for. The episode's mode (``strategy``) is whether each
object is turned where it was lifted and then carried, or turned while carried.
"""

from __future__ import annotations

import numpy as np

from imle_gym.experts.robomimic_experts import CLOSE, OPEN, StagedExpert, angle_between

#: The frame's sites and grip in the frame's own coordinates (robosuite's HookFrame as
#: ToolHang builds it: the bar along local z, tip down at -z, the hook arm along -x).
FRAME_TIP = np.array([0.0437, 0.0, -0.1344])
FRAME_GRIP = np.array([0.0437, 0.0, 0.0525])
HOOK = np.array([-0.0438, 0.0, 0.0862])  # the hook post's foot, on the arm's line
HOOK_TOP_Z, ARM_TOP_Z = 0.102, 0.090  # frame z of the post's top and the arm's top face
#: The wrench: handle along local x, the ring (hole 1) at -x of the grip at the origin,
#: the ring 7 mm thick.
RING, RING_HALF_HEIGHT = np.array([-0.0935, 0.0, 0.0]), 0.0035
MOUNT_TOP = 0.961  # top of the stand's mount (its walls), world z
#: The stood frame's rotation: bar up, hook arm along -x (back toward the robot).
UPRIGHT = np.eye(3)
ASSEMBLED_TIP_Z = 0.826  # below this the tip is close enough to the base to count


def frame_axes(y_axis: np.ndarray, z_axis: np.ndarray) -> np.ndarray:
    """The rotation whose columns are (y x z, y, z)."""
    y = y_axis / np.linalg.norm(y_axis)
    z = z_axis / np.linalg.norm(z_axis)
    return np.c_[np.cross(y, z), y, z]


class ToolHangExpert(StagedExpert):
    """ToolHang: frame into the stand, then the wrench onto the frame's hook."""

    stages = ("approach", "descend", "grasp", "lift", "upright", "over_mount", "insert",
              "let_go", "back_off", "reorient", "to_tool",
              "approach", "descend", "grasp", "lift", "over_hook", "onto_hook",
              "let_go", "retreat")
    approach_tol, descend_tol, stall_dz = 0.004, 0.006, 0.02

    def plan(self) -> None:
        self.item = "frame"
        self.alternate_grasp = False
        self.hover = float(self.rng.uniform(0.05, 0.09))
        self.depth = float(self.rng.uniform(-0.004, 0.004))
        self.squeeze = int(self.rng.integers(6, 11))
        self.lift_z = float(self.rng.uniform(1.12, 1.18))
        self.turn_first = bool(self.rng.random() < 0.5)
        self.strategy = "turn_then_carry" if self.turn_first else "turn_while_carrying"

    # -- poses --------------------------------------------------------------------------
    def _pose(self, view, body: str) -> tuple[np.ndarray, np.ndarray]:
        env = view.env
        index = env.obj_body_id[body]
        return (np.array(env.sim.data.body_xpos[index]),
                np.array(env.sim.data.body_xmat[index]).reshape(3, 3))

    def _point(self, view, body: str, point: np.ndarray) -> np.ndarray:
        """A point given in ``body``'s coordinates, in the world."""
        pos, body_rot = self._pose(view, body)
        return pos + body_rot @ point

    def _drive(self, view, body: str, point: np.ndarray, goal_point: np.ndarray,
               goal_rot: np.ndarray, eef: np.ndarray, rot: np.ndarray):
        """The hand pose that puts ``point`` (in the body's frame) at ``goal_point`` with
        the body at ``goal_rot``, through the grasp held now."""
        pos, body_rot = self._pose(view, body)
        grasp_rot = body_rot.T @ rot
        offset = body_rot.T @ (eef - (pos + body_rot @ point))
        return goal_point + goal_rot @ offset, goal_rot @ grasp_rot

    def grasp_target(self, view):
        pos, body_rot = self._pose(view, self.item)
        down = np.array([0.0, 0.0, -1.0])
        if self.item == "frame":  # fingers across the bar
            across = -body_rot[:, 0]
            return pos + body_rot @ FRAME_GRIP, frame_axes(across, down)
        # Fingers across the handle, whichever way leaves the hand nearer its start
        # once the wrench is turned over the hook.
        goal = self._ring_rot(view)
        grasps = [frame_axes(sign * body_rot[:, 1], down) for sign in (1.0, -1.0)]
        turned = [goal @ body_rot.T @ grasp for grasp in grasps]
        return pos, min(zip(turned, grasps), key=lambda tg: angle_between(tg[0], self.home))[1]

    # -- the frame ---------------------------------------------------------------------
    def _mount(self, view) -> np.ndarray:
        env = view.env
        walls = [env.sim.data.geom_xpos[env.obj_geom_id[f"stand_wall_{i}"]] for i in range(4)]
        return np.mean(walls, axis=0)[:2]

    def _tip(self, view) -> tuple[np.ndarray, np.ndarray]:
        pos, body_rot = self._pose(view, "frame")
        return pos + body_rot @ FRAME_TIP, body_rot

    def lift(self, view, eef, rot):
        return np.r_[eef[:2], self.lift_z], rot, CLOSE, eef[2] > self.lift_z - 0.02

    def upright(self, view, eef, rot):
        pos, body_rot = self._pose(view, "frame")
        goal = UPRIGHT
        if self.turn_first:  # about the grip, where it was lifted to
            if self.timer == 0:
                self.hold = pos + body_rot @ FRAME_GRIP
            target, target_rot = self._drive(view, "frame", FRAME_GRIP, self.hold, goal, eef,
                                             rot)
        else:
            point = np.r_[self._mount(view), MOUNT_TOP + 0.03]
            target, target_rot = self._drive(view, "frame", FRAME_TIP, point, goal, eef, rot)
        return target, target_rot, CLOSE, self.aligned(body_rot, goal, 0.05)

    def over_mount(self, view, eef, rot):
        tip, body_rot = self._tip(view)
        point = np.r_[self._mount(view), MOUNT_TOP + 0.015]
        target, target_rot = self._drive(view, "frame", FRAME_TIP, point, UPRIGHT,
                                         eef, rot)
        done = self.near(tip[:2], point[:2], 0.0015) and abs(tip[2] - point[2]) < 0.01 and \
            self.aligned(body_rot, UPRIGHT, 0.02)
        return target, target_rot, CLOSE, done

    def insert(self, view, eef, rot):
        tip, _ = self._tip(view)
        point = np.r_[self._mount(view), max(tip[2] - 0.01, ASSEMBLED_TIP_Z - 0.01)]
        target, target_rot = self._drive(view, "frame", FRAME_TIP, point, UPRIGHT,
                                         eef, rot)
        done = view.env._check_frame_assembled() or self.timer > 150
        return target, target_rot, CLOSE, done

    def let_go(self, view, eef, rot):
        if self.timer == 0:
            self.hold, self.hold_rot = eef.copy(), rot.copy()
        fingers = np.asarray(view.obs["robot0_gripper_qpos"])
        opened = fingers[0] - fingers[1] > 0.07
        return self.hold, self.hold_rot, OPEN, (opened and self.timer > 8) or self.timer > 30

    def back_off(self, view, eef, rot):
        if self.timer == 0:  # straight back out along the fingers, then up
            self.hold = eef - 0.08 * self.hold_rot[:, 2]
        out = self.near(eef[:2], self.hold[:2], 0.02)
        target = np.r_[self.hold[:2], self.lift_z if out else self.hold[2]]
        return target, self.hold_rot, OPEN, eef[2] > self.lift_z - 0.03 or self.timer > 100

    def reorient(self, view, eef, rot):
        """Point the hand down again before going for the wrench (turning and moving at
        once from the sideways grip stretches the arm out to its limits)."""
        if self.timer == 0:
            self.hold = np.r_[eef[:2], self.lift_z]
        return self.hold, self.home, OPEN, self.aligned(rot, self.home, 0.1) or self.timer > 80

    def to_tool(self, view, eef, rot):
        self.item = "tool"
        return eef, rot, OPEN, True

    # -- the wrench --------------------------------------------------------------------
    def _ring_rot(self, view) -> np.ndarray:
        """The wrench lying level, its ring round the hook post and its handle pointing
        out past the arm's end: let go there, it tips over the post and hangs."""
        _, frame_rot = self._pose(view, "frame")
        return np.c_[-frame_rot[:, 0], -frame_rot[:, 1], frame_rot[:, 2]]

    def _ring(self, view) -> np.ndarray:
        return self._point(view, "tool", RING)

    def _ring_to(self, view, eef, rot, point):
        return self._drive(view, "tool", RING, point, self._ring_rot(view), eef, rot)

    def over_hook(self, view, eef, rot):
        """Carry the ring, level, over the hook post."""
        point = self._point(view, "frame", np.r_[HOOK[:2], HOOK_TOP_Z + 0.03])
        turn = angle_between(self._pose(view, "tool")[1], self._ring_rot(view))
        if self.turn_first and turn > 0.1:
            point = np.r_[self._ring(view)[:2], self.lift_z - 0.05]
        target, target_rot = self._ring_to(view, eef, rot, point)
        done = self.near(self._ring(view), point, 0.002) and turn < 0.03
        return target, target_rot, CLOSE, done

    def onto_hook(self, view, eef, rot):
        """Lower the ring round the post until it rests on the arm."""
        point = self._point(view, "frame", np.r_[HOOK[:2], ARM_TOP_Z + RING_HALF_HEIGHT + 0.002])
        target, target_rot = self._ring_to(view, eef, rot, point)
        return target, target_rot, CLOSE, self.near(self._ring(view), point, 0.002) or \
            self.timer > 60

    def retreat(self, view, eef, rot):
        if self.timer == 0:
            self.hold = eef - 0.10 * rot[:, 2]
        return self.hold, self.hold_rot, OPEN, False
