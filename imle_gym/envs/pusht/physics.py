"""Push-T physics: a pymunk simulation with the constants of Diffusion Policy's Push-T.

Kept apart from the Gymnasium env so that the scripted expert can roll candidate pushes
out in a private copy without touching the episode. Every number here comes from the
original env (see docs/method.md and docs/envs/pusht.md); the one deliberate change is
the walls, which are thick boxes whose inner faces stand where the original's 2-px
segments had theirs, so a hard push can no longer tunnel the T out of the workspace.
"""

from __future__ import annotations

import numpy as np
import pymunk
import shapely
from shapely.geometry import Polygon

WORKSPACE = 512.0
GOAL_POSE = np.array([256.0, 256.0, np.pi / 4])
AGENT_RADIUS = 15.0
SIM_HZ = 100
CONTROL_HZ = 10
K_P, K_V = 100.0, 20.0
SUCCESS_COVERAGE = 0.95

# The T in its local frame: the bar and the stem (scale 30, length 4, as the original).
BAR = ((-60.0, 30.0), (60.0, 30.0), (60.0, 0.0), (-60.0, 0.0))
STEM = ((-15.0, 30.0), (-15.0, 120.0), (15.0, 120.0), (15.0, 30.0))
#: The T's outline, counter-clockwise in the local frame (y down on screen).
T_OUTLINE = np.array(
    [(-60, 0), (60, 0), (60, 30), (15, 30), (15, 120), (-15, 120), (-15, 30), (-60, 30)],
    dtype=np.float64,
)
#: Centre of gravity used by the original: the mean of the two polygons' centroids.
T_CENTER_OF_GRAVITY = np.array([0.0, 45.0])
#: Keypoints observed by ``obs_type="keypoints"``: the eight outline corners and the CoG.
T_KEYPOINTS = np.vstack([T_OUTLINE, T_CENTER_OF_GRAVITY])
#: gym-pusht's ``environment_state`` keypoints (LeRobot's Push-T datasets store them as
#: ``observation.environment_state``): the bar's four corners, then the stem's, each in
#: the order pymunk's convex hull gives them (checked against gym-pusht 0.1.x).
GYM_PUSHT_KEYPOINTS = np.array(
    [(-60, 0), (60, 0), (60, 30), (-60, 30), (-15, 30), (15, 30), (15, 120), (-15, 120)],
    dtype=np.float64,
)
T_AREA = 6300.0

_WALL_INNER_LO, _WALL_INNER_HI, _WALL_THICKNESS = 7.0, 504.0, 100.0

#: Layout of a full state row (what ``states`` in a demo file holds).
STATE_FIELDS = (
    "agent_x", "agent_y", "block_x", "block_y", "block_angle",
    "agent_vx", "agent_vy", "block_vx", "block_vy", "block_omega",
)
STATE_DIM = len(STATE_FIELDS)


def pose_to_world(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Map local-frame points (N, 2) to the world for a pose (x, y, angle)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    rot = np.array([[c, s], [-s, c]])  # row-vector form of [[c, -s], [s, c]]
    return points @ rot + pose[:2]


def t_polygon(pose: np.ndarray) -> Polygon:
    """The T's outline at ``pose`` as a shapely polygon."""
    return Polygon(pose_to_world(T_OUTLINE, np.asarray(pose, dtype=np.float64)))


class CoverageMeter:
    """Fraction of the goal T covered by the block, via shapely (goal polygon prepared)."""

    def __init__(self, goal_pose: np.ndarray = GOAL_POSE) -> None:
        self.goal = t_polygon(goal_pose)
        shapely.prepare(self.goal)

    def __call__(self, block_pose: np.ndarray) -> float:
        return float(self.goal.intersection(t_polygon(block_pose)).area / self.goal.area)


class PushTSim:
    """The pymunk world of Push-T: a kinematic circle pusher and a T-shaped block."""

    def __init__(self) -> None:
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        self.space.damping = 0.0  # dynamic bodies keep no velocity between steps
        self._add_walls()
        self.agent = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.agent.position = (256.0, 400.0)
        agent_shape = pymunk.Circle(self.agent, AGENT_RADIUS)
        self.space.add(self.agent, agent_shape)
        self.block = self._add_tee()
        self.n_contacts = 0
        self.space.on_collision(post_solve=self._count_contacts)

    def _add_walls(self) -> None:
        lo, hi, t = _WALL_INNER_LO, _WALL_INNER_HI, _WALL_THICKNESS
        boxes = [
            (lo - t, lo - t, lo, hi + t),  # left
            (hi, lo - t, hi + t, hi + t),  # right
            (lo - t, lo - t, hi + t, lo),  # top
            (lo - t, hi, hi + t, hi + t),  # bottom
        ]
        body = self.space.static_body
        for x0, y0, x1, y1 in boxes:
            self.space.add(pymunk.Poly(body, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]))

    def _add_tee(self) -> pymunk.Body:
        mass = 1.0
        inertia = 2 * pymunk.moment_for_poly(mass, BAR)  # the original's quirk, kept
        body = pymunk.Body(mass, inertia)
        bar, stem = pymunk.Poly(body, BAR), pymunk.Poly(body, STEM)
        body.center_of_gravity = (bar.center_of_gravity + stem.center_of_gravity) / 2
        body.position = (256.0, 300.0)
        self.space.add(body, bar, stem)
        return body

    def _count_contacts(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data) -> None:
        self.n_contacts += len(arbiter.contact_point_set.points)

    # -- state -------------------------------------------------------------------------
    @property
    def agent_pos(self) -> np.ndarray:
        return np.array(self.agent.position)

    @property
    def block_pose(self) -> np.ndarray:
        x, y = self.block.position
        return np.array([x, y, self.block.angle])

    def get_state(self) -> np.ndarray:
        """Everything needed to continue exactly from now (see ``STATE_FIELDS``)."""
        a, b = self.agent, self.block
        return np.array(
            [*a.position, *b.position, b.angle, *a.velocity, *b.velocity, b.angular_velocity]
        )

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state row; a 5-vector (agent xy, block xy, angle) means at rest."""
        state = np.asarray(state, dtype=np.float64)
        full = np.zeros(STATE_DIM)
        full[: len(state)] = state
        self.agent.position = tuple(full[0:2])
        self.agent.velocity = tuple(full[5:7])
        self.block.angle = full[4]  # angle first, so the body origin lands exactly
        self.block.position = tuple(full[2:4])
        self.block.velocity = tuple(full[7:9])
        self.block.angular_velocity = full[9]
        self.space.reindex_shapes_for_body(self.block)

    def reset_from_seed_sample(self, agent_xy, block_xy, block_angle: float) -> None:
        """Seeded start as the original evaluation: position set before angle, one substep."""
        self.agent.position = tuple(agent_xy)
        self.agent.velocity = (0.0, 0.0)
        self.block.velocity, self.block.angular_velocity = (0.0, 0.0), 0.0
        self.block.position = tuple(block_xy)
        self.block.angle = block_angle
        self.space.step(1.0 / SIM_HZ)

    # -- dynamics ----------------------------------------------------------------------
    def step(self, target: np.ndarray) -> None:
        """One control step: 10 substeps of the PD controller driving the agent to target."""
        dt = 1.0 / SIM_HZ
        tx, ty = float(target[0]), float(target[1])
        agent, space = self.agent, self.space
        for _ in range(SIM_HZ // CONTROL_HZ):
            (px, py), (vx, vy) = agent.position, agent.velocity
            agent.velocity = (
                vx + (K_P * (tx - px) - K_V * vx) * dt,
                vy + (K_P * (ty - py) - K_V * vy) * dt,
            )
            space.step(dt)
