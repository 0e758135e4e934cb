"""A scripted Push-T demonstrator: greedy sampling-based MPC over push moves.

How it works, one push at a time:

1. **Propose pushes.** Contact points are spread along the T's outline (a random offset
   each plan). For each, a pusher start ``s`` sits just outside the outline along the
   outward normal, and a push drives the disc from ``s`` across the contact point in a
   few directions (the inward normal turned by ``push_angles``) by a few depths
   (``push_depths``, measured past the contact point).
2. **Score by simulation.** Every proposal is rolled out in a private copy of the
   simulator (the disc placed at ``s`` at rest, the block at its true pose). The score is
   the RMS distance of the nine T keypoints from their goal positions after the push,
   plus a small charge per pixel of travel to ``s`` so that nearby pushes win ties.
3. **Travel, then push.** The disc travels to ``s`` along the shortest collision-free
   path around the T (a visibility graph over the outline grown by the disc radius and a
   margin), following a carrot a fixed distance ahead on the path. On arrival it plays the
   push open-loop, then the expert re-plans from the true state.

Multi-modal on purpose, as human demonstrations are: the planner is deterministic, so the
first push is restricted to one side of the line from the block to the goal, the side
drawn at random from the episode seed; afterwards, among pushes within ``tie_tolerance``
pixels of the best, one is drawn at random. Everything random comes from the seed given
to :meth:`PushTExpert.reset`, so a seed reproduces a demonstration exactly.

Facts the design relies on: contacts are frictionless and the block keeps no velocity
(``space.damping = 0``), so a push's outcome depends only on the disc's path; the
kinematic disc passes through the walls, so plans keep targets inside the action range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Point

from imle_gym.envs.pusht.physics import (
    AGENT_RADIUS,
    GOAL_POSE,
    T_KEYPOINTS,
    T_OUTLINE,
    WORKSPACE,
    PushTSim,
    pose_to_world,
    t_polygon,
)
from imle_gym.errors import InvalidInput

_GOAL_KEYPOINTS = pose_to_world(T_KEYPOINTS, GOAL_POSE)


def keypoint_error(block_pose: np.ndarray) -> float:
    """RMS distance (pixels) of the T keypoints at ``block_pose`` from the goal's."""
    diff = pose_to_world(T_KEYPOINTS, block_pose) - _GOAL_KEYPOINTS
    return float(np.sqrt((diff**2).sum(axis=1).mean()))


@dataclass
class PushTExpertConfig:
    """Knobs of the Push-T expert (defaults solve >95% of the evaluation seeds)."""

    contact_spacing: float = 20.0  # pixels between proposed contact points on the outline
    push_angles_deg: tuple[float, ...] = (-35.0, 0.0, 35.0)
    push_depths: tuple[float, ...] = (2.0, 6.0, 14.0, 30.0, 60.0)
    start_gap: float = 10.0  # gap between disc and outline at the push start
    travel_margin: float = 7.0  # clearance kept from the outline while travelling
    push_speed: float = 12.0  # pixels per control step while pushing
    carrot: float = 30.0  # look-ahead along the travel path, pixels
    travel_cost: float = 0.01  # score charge per pixel of straight-line travel
    tie_tolerance: float = 0.3  # pushes this close (pixels RMS) to the best are ties
    arrive_tolerance: float = 2.5  # pixels from the push start that count as arrived
    max_travel_steps: int = 40


class PushTExpert:
    """Scripted expert for ``imle/PushT-v0``; acts on the simulator state, not pixels.

    >>> expert = PushTExpert(); env.reset(seed=s); expert.reset(seed=s)
    >>> action = expert.act(env.unwrapped.get_state())
    """

    env_id = "imle/PushT-v0"

    def __init__(self, config: PushTExpertConfig | None = None) -> None:
        self.config = config or PushTExpertConfig()
        self._sim = PushTSim()
        self.reset(seed=0)

    def reset(self, seed: int | None = None, strategy: str | None = None) -> None:
        """Start a new episode; ``seed`` fixes the strategy and every tie-break.

        ``strategy`` ("left" / "right") forces the side of the first push instead.
        """
        self.rng = np.random.default_rng(seed)
        self.side = int(self.rng.choice([-1, 1]))  # first push left (-1) or right (+1)
        if strategy is not None:
            if strategy not in ("left", "right"):
                raise InvalidInput(f"strategy must be 'left' or 'right', got {strategy!r}")
            self.side = -1 if strategy == "left" else 1
        self.first_push_done = False
        self._path: LineString | None = None
        self._progress = 0.0
        self._push_start: np.ndarray | None = None
        self._push_actions: list[np.ndarray] = []
        self._travel_steps = 0

    @property
    def strategy(self) -> str:
        """The mode of this episode: which side of the block-goal line it pushes first."""
        return "left" if self.side < 0 else "right"

    def act(self, state: np.ndarray) -> np.ndarray:
        """The next action (absolute disc target) for the full simulator state."""
        state = np.asarray(state, dtype=np.float64)
        agent, pose = state[0:2], state[2:5]
        if self._push_start is None and not self._push_actions:
            self._plan(agent, pose)
        if self._push_start is not None:
            arrived = np.linalg.norm(agent - self._push_start) < self.config.arrive_tolerance
            if arrived or self._travel_steps >= self.config.max_travel_steps:
                self._push_start = None
            else:
                self._travel_steps += 1
                return self._travel_target(agent)
        if self._push_actions:
            return self._push_actions.pop(0)
        self._plan(agent, pose)  # the push finished this very step
        return self.act(state)

    # -- planning ----------------------------------------------------------------------
    def _candidates(self, pose: np.ndarray):
        """Contact points (world), outward normals and push starts along the outline."""
        cfg = self.config
        edges = np.roll(T_OUTLINE, -1, axis=0) - T_OUTLINE
        lengths = np.linalg.norm(edges, axis=1)
        cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
        offset = self.rng.uniform(0, cfg.contact_spacing)
        arc = np.arange(offset, cumulative[-1], cfg.contact_spacing)
        idx = np.searchsorted(cumulative, arc, side="right") - 1
        frac = (arc - cumulative[idx]) / lengths[idx]
        local = T_OUTLINE[idx] + frac[:, None] * edges[idx]
        tangent = edges[idx] / lengths[idx][:, None]
        # The outline winds so that (ty, -tx) points out of the T on every edge.
        normal_local = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)
        contact = pose_to_world(local, pose)
        normal = pose_to_world(normal_local, np.array([0.0, 0.0, pose[2]]))
        start = contact + normal * (AGENT_RADIUS + cfg.start_gap)
        return contact, normal, start

    def _plan(self, agent: np.ndarray, pose: np.ndarray) -> None:
        cfg = self.config
        contact, normal, start = self._candidates(pose)
        shape = t_polygon(pose)
        clear = AGENT_RADIUS + cfg.travel_margin
        ok = np.all((start >= 0) & (start <= WORKSPACE), axis=1)
        ok &= shapely.distance(shape, shapely.points(start)) > clear - 1.0
        if not self.first_push_done:
            centre = pose_to_world(T_KEYPOINTS[-1:], pose)[0]
            to_goal = GOAL_POSE[:2] - centre
            rel = start - centre
            side_ok = np.sign(to_goal[0] * rel[:, 1] - to_goal[1] * rel[:, 0]) == self.side
            if np.any(ok & side_ok):
                ok &= side_ok
        best: list[tuple[float, np.ndarray, list[np.ndarray]]] = []
        for i in np.flatnonzero(ok):
            travel = cfg.travel_cost * float(np.linalg.norm(start[i] - agent))
            for angle in np.deg2rad(cfg.push_angles_deg):
                c, s = np.cos(angle), np.sin(angle)
                inward = -normal[i]
                direction = np.array([c * inward[0] - s * inward[1], s * inward[0] + c * inward[1]])
                for depth in cfg.push_depths:
                    actions = self._push_actions_for(start[i], contact[i], direction, depth)
                    error = self._rollout(start[i], pose, actions)
                    best.append((error + travel, start[i], actions))
        if not best:  # nothing reachable: nudge toward the goal centre and re-plan
            self._push_actions = [np.clip(GOAL_POSE[:2], 0, WORKSPACE)]
            return
        scores = np.array([b[0] for b in best])
        ties = np.flatnonzero(scores <= scores.min() + cfg.tie_tolerance)
        _, self._push_start, self._push_actions = best[int(self.rng.choice(ties))]
        self._push_actions = list(self._push_actions)
        self._path = self._travel_path(agent, self._push_start, shape)
        self._progress = 0.0
        self._travel_steps = 0
        self.first_push_done = True

    def _push_actions_for(self, start, contact, direction, depth) -> list[np.ndarray]:
        end = contact + direction * depth
        length = float(np.dot(end - start, direction))
        n = max(1, int(np.ceil(length / self.config.push_speed)))
        targets = [start + direction * length * (k + 1) / n for k in range(n)]
        targets += [targets[-1]] * 2  # hold so the disc catches up with its target
        return [np.clip(t, 0.0, WORKSPACE) for t in targets]

    def _rollout(self, start: np.ndarray, pose: np.ndarray, actions) -> float:
        sim = self._sim
        sim.set_state(np.array([start[0], start[1], pose[0], pose[1], pose[2]]))
        for action in actions:
            sim.step(action)
        return keypoint_error(sim.block_pose)

    # -- travel ------------------------------------------------------------------------
    def _travel_path(self, agent: np.ndarray, goal: np.ndarray, shape) -> LineString:
        """Shortest path from the disc to the push start that keeps clear of the T."""
        clear = AGENT_RADIUS + self.config.travel_margin
        obstacle = shape.buffer(clear - 1.5, join_style="mitre")
        corners = shape.buffer(clear, join_style="mitre").exterior.coords[:-1]
        nodes = [np.asarray(agent, dtype=np.float64)]
        if obstacle.contains(Point(agent)):  # step straight out of the margin first
            ring = shape.buffer(clear, join_style="mitre").exterior
            nodes.append(np.array(ring.interpolate(ring.project(Point(agent))).coords[0]))
        head = len(nodes) - 1
        points = nodes + [np.asarray(c) for c in corners] + [np.asarray(goal)]
        n, target = len(points), len(points) - 1

        def free(i: int, j: int) -> bool:
            if head == 1 and 0 in (i, j):  # from inside the margin: only the step out
                return 1 in (i, j)
            segment = LineString([points[i], points[j]])
            return segment.intersection(obstacle).length < 1e-6

        # Dijkstra over a dozen nodes: plain lists read more clearly than a heap here.
        dist = np.full(n, np.inf)
        prev = np.full(n, -1)
        dist[0] = 0.0
        done = np.zeros(n, dtype=bool)
        for _ in range(n):
            u = int(np.argmin(np.where(done, np.inf, dist)))
            if not np.isfinite(dist[u]) or u == target:
                break
            done[u] = True
            for v in range(n):
                if done[v] or not free(u, v):
                    continue
                d = dist[u] + float(np.linalg.norm(points[u] - points[v]))
                if d < dist[v]:
                    dist[v], prev[v] = d, u
        if not np.isfinite(dist[target]):
            return LineString([agent, goal])
        route, k = [], target
        while k != -1:
            route.append(points[k])
            k = int(prev[k])
        route.reverse()
        if len(route) == 1:
            route = [agent, goal]
        return LineString(route)

    def _travel_target(self, agent: np.ndarray) -> np.ndarray:
        path = self._path
        self._progress = max(self._progress, path.project(Point(agent)))
        point = path.interpolate(min(self._progress + self.config.carrot, path.length))
        return np.clip(np.array(point.coords[0]), 0.0, WORKSPACE)
