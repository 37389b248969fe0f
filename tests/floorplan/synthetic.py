"""Tiny synthetic density maps drawn with cv2: floor = faint, walls = dense lines."""

from __future__ import annotations

import cv2
import numpy as np

FLOOR = 0.15
WALL = 1.0


def draw_map(size: tuple[int, int], rooms: list[np.ndarray], wall_px: int = 2, doors: list[tuple] = ()) -> np.ndarray:
    """Density (H, W) float32: every room polygon (pixels (u, v)) filled with floor, outlined with walls.

    ``doors``: ((u0, v0), (u1, v1)) segments erased from the walls (drawn as floor).
    """
    h, w = size
    image = np.zeros((h, w), np.float32)
    for room in rooms:
        cv2.fillPoly(image, [np.round(room).astype(np.int32)], FLOOR)
    for room in rooms:
        cv2.polylines(image, [np.round(room).astype(np.int32)], True, WALL, wall_px)
    for a, b in doors:
        cv2.line(image, a, b, FLOOR, wall_px + 2)
    return image


def rect(u0: float, v0: float, u1: float, v1: float) -> np.ndarray:
    return np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], dtype=np.float64)


L_SHAPE = np.array([[10, 10], [70, 10], [70, 40], [40, 40], [40, 70], [10, 70]], dtype=np.float64)
