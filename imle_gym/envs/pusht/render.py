"""Drawing Push-T scenes into numpy images with OpenCV (anti-aliased, sub-pixel exact).

The original draws a 512x512 pygame surface and shrinks it; drawing straight at the
target size with cv2's fixed-point polygons is ~10x cheaper and needs no display.
Image rows grow with world y, so the picture matches the world coordinates directly.
"""

from __future__ import annotations

import cv2
import numpy as np

from imle_gym.envs.pusht.physics import AGENT_RADIUS, BAR, STEM, WORKSPACE, pose_to_world

BACKGROUND = (255, 255, 255)
GOAL_COLOR = (144, 238, 144)  # LightGreen, as the original
BLOCK_COLOR = (119, 136, 153)  # LightSlateGray
AGENT_COLOR = (65, 105, 225)  # RoyalBlue
ACTION_COLOR = (255, 0, 0)

_SHIFT = 4  # fractional bits for cv2's sub-pixel coordinates
_ONE = 1 << _SHIFT


def _fixed(points: np.ndarray, scale: float) -> np.ndarray:
    return np.round(points * scale * _ONE).astype(np.int32)


def draw_t(img: np.ndarray, pose: np.ndarray, color, scale: float) -> None:
    for part in (BAR, STEM):
        pts = _fixed(pose_to_world(np.asarray(part, dtype=np.float64), pose), scale)
        cv2.fillConvexPoly(img, pts, color, lineType=cv2.LINE_AA, shift=_SHIFT)


def draw_scene(
    size: int,
    agent_pos: np.ndarray,
    block_pose: np.ndarray,
    goal_pose: np.ndarray,
    action: np.ndarray | None = None,
) -> np.ndarray:
    """An RGB uint8 image (size, size, 3) of the scene; ``action`` adds a target marker."""
    scale = size / WORKSPACE
    img = np.full((size, size, 3), BACKGROUND, dtype=np.uint8)
    draw_t(img, goal_pose, GOAL_COLOR, scale)
    draw_t(img, block_pose, BLOCK_COLOR, scale)
    centre = tuple(_fixed(np.asarray(agent_pos, dtype=np.float64), scale))
    radius = int(round(AGENT_RADIUS * scale * _ONE))
    cv2.circle(img, centre, radius, AGENT_COLOR, -1, lineType=cv2.LINE_AA, shift=_SHIFT)
    if action is not None:
        marker = max(2, int(round(8 * scale)))
        x, y = (np.asarray(action, dtype=np.float64) * scale).round().astype(int)
        cv2.drawMarker(img, (int(x), int(y)), ACTION_COLOR, cv2.MARKER_CROSS, 2 * marker,
                       max(1, size // 256))
    return img
