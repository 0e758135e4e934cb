"""A scripted UR3 block-push demonstrator: one block, then the other, either order.

Per block, a closed-loop pushing controller on the observed positions:

1. **Assign.** The first block is drawn 50/50 from the episode seed (the mode of the
   demonstration); it goes to the goal nearer to it, the other block to the other goal.
2. **Approach.** Go to a stand-off point behind the block on the line from goal through
   block, around any block in the way (a side waypoint clear of it).
3. **Push.** Move along the block-to-goal direction at a fixed speed, steering the tip
   back onto the line behind the block's centre as the block drifts, and re-approach if
   it slips too far sideways.
4. **Leave.** When the block is on its goal, back off toward the robot (-y), then turn to
   the next block.

Every move is limited to ``speed`` metres per step, so the commanded path is smooth.
Timing varies with the seeded tie-breaks (stand-off distance, speed), so demos of one
order are not one trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imle_gym.envs.ur3.env import BLOCK_HALF, GOALS, WORKSPACE_HIGH, WORKSPACE_LOW

PUSHER_RADIUS = 0.012
CLEARANCE = BLOCK_HALF * np.sqrt(2) + PUSHER_RADIUS + 0.012  # centre distance that never touches


@dataclass
class UR3ExpertConfig:
    speed: float = 0.02  # metres per step while travelling
    push_speed: float = 0.015  # metres per step while pushing
    standoff: float = 0.03  # gap behind the block before a push
    on_goal: float = 0.012  # a block this close to its goal is done
    max_lateral: float = 0.012  # sideways slip that calls for a re-approach
    retreat: float = 0.05


class UR3BlockPushExpert:
    """Scripted expert for ``imle/UR3BlockPush-v0``; acts on the ``state`` observation."""

    env_id = "imle/UR3BlockPush-v0"

    def __init__(self, config: UR3ExpertConfig | None = None) -> None:
        self.config = config or UR3ExpertConfig()
        self.reset(seed=0)

    def reset(self, seed: int | None = None, first: int | None = None) -> None:
        """New episode: ``seed`` draws the first block (or pass ``first`` = 0 / 1)."""
        self.rng = np.random.default_rng(seed)
        drawn = int(self.rng.integers(2))
        self.first = drawn if first is None else int(first)
        cfg = self.config
        self.speed = cfg.speed * self.rng.uniform(0.8, 1.2)
        self.standoff = cfg.standoff * self.rng.uniform(0.8, 1.3)
        self.assignment: dict[int, int] | None = None
        self.queue: list[int] = []
        self.phase = "approach"
        self.retreat_from: np.ndarray | None = None

    @property
    def strategy(self) -> str:
        """The mode of this episode: which block is pushed first."""
        return f"block_{self.first}_first"

    def act(self, state: np.ndarray) -> np.ndarray:
        state = np.asarray(state, dtype=np.float64)
        tip, blocks = state[:2], state[2:6].reshape(2, 2)
        if self.assignment is None:
            self._assign(blocks)
        while self.queue and self._done(self.queue[0], blocks):
            self.queue.pop(0)
            self.phase = "retreat"
            self.retreat_from = tip.copy()
        if self.phase == "retreat":
            away = tip - self.retreat_from
            if np.linalg.norm(away) < self.config.retreat:
                return self._move(tip, tip + np.array([0.0, -1.0]) * self.speed)
            self.phase = "approach"
        if not self.queue:  # both placed: hold still
            return self._clip(tip)
        block = self.queue[0]
        b, goal = blocks[block], GOALS[self.assignment[block]]
        u = (goal - b) / max(np.linalg.norm(goal - b), 1e-9)
        behind = b - u * (CLEARANCE + self.standoff)
        contact = b - u * (BLOCK_HALF + PUSHER_RADIUS)
        rel = tip - b  # the tip in the push frame: along u, and sideways
        along, lateral = rel @ u, rel @ np.array([-u[1], u[0]])
        if self.phase == "push":
            if abs(lateral) > self.config.max_lateral or along > -BLOCK_HALF:
                self.phase = "approach"
            else:
                return self._move(tip, contact + u * self.config.push_speed)
        # approach: to the stand-off point, around blocks in the way
        if np.linalg.norm(tip - behind) < 0.008:
            self.phase = "push"
            return self._clip(tip + u * self.config.push_speed)
        return self._move(tip, self._waypoint(tip, behind, blocks))

    # -- helpers ---------------------------------------------------------------------
    def _assign(self, blocks: np.ndarray) -> None:
        first, second = self.first, 1 - self.first
        goal = int(np.argmin(np.linalg.norm(GOALS - blocks[first], axis=1)))
        self.assignment = {first: goal, second: 1 - goal}
        self.queue = [first, second]

    def _done(self, block: int, blocks: np.ndarray) -> bool:
        goal = GOALS[self.assignment[block]]
        return np.linalg.norm(blocks[block] - goal) < self.config.on_goal

    def _waypoint(self, tip: np.ndarray, goal: np.ndarray, blocks: np.ndarray) -> np.ndarray:
        """``goal``, or a point beside the first block the straight path would touch."""
        seg = goal - tip
        length = np.linalg.norm(seg)
        if length < 1e-9:
            return goal
        direction = seg / length
        for centre in blocks:
            s = np.clip((centre - tip) @ direction, 0.0, length)
            closest = tip + direction * s
            gap = np.linalg.norm(closest - centre)
            if gap < CLEARANCE and np.linalg.norm(goal - centre) > CLEARANCE * 0.9:
                side = closest - centre
                if np.linalg.norm(side) < 1e-6:
                    side = np.array([-direction[1], direction[0]])
                side /= np.linalg.norm(side)
                return centre + side * (CLEARANCE + 0.02)
        return goal

    def _move(self, tip: np.ndarray, goal: np.ndarray) -> np.ndarray:
        step = goal - tip
        norm = np.linalg.norm(step)
        if norm > self.speed:
            step *= self.speed / norm
        return self._clip(tip + step)

    @staticmethod
    def _clip(target: np.ndarray) -> np.ndarray:
        return np.clip(target, WORKSPACE_LOW, WORKSPACE_HIGH).astype(np.float32)
