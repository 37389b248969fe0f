"""Tiny synthetic scenes drawn with cv2 for the learned parts' tests (no simulator needed)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from models.scenes import Scene


def synthetic_scene(seed: int, size: int = 96) -> Scene:
    """A rectangle split into 2-5 rooms by walls with door gaps; density: walls 1, floor faint noise."""
    rng = np.random.default_rng(seed)
    x0, y0 = rng.integers(6, 16, size=2)
    x1, y1 = size - 1 - rng.integers(6, 16, size=2)
    cut_u = int(rng.integers(x0 + 15, x1 - 15))
    cut_v = int(rng.integers(y0 + 15, y1 - 15))
    boxes = [(x0, y0, cut_u, cut_v), (cut_u, y0, x1, cut_v), (x0, cut_v, x1, y1)]
    if rng.random() < 0.5:
        boxes[2:] = [(x0, cut_v, cut_u, y1), (cut_u, cut_v, x1, y1)]
    rooms = [np.array([[a, b], [c, b], [c, d], [a, d]], dtype=np.float64) for a, b, c, d in boxes]
    density = (rng.random((size, size)) * 0.15).astype(np.float32)
    for room in rooms:
        cv2.polylines(density, [room.astype(np.int32).reshape(-1, 1, 2)], True, 1.0, 2)
    for a, _b, c, d in boxes:  # a door in each room's lower wall
        mid = (a + c) // 2
        density[d - 1 : d + 2, mid - 3 : mid + 3] = 0.1
    inset = [r + np.sign(r.mean(0) - r) * 2 for r in rooms]  # rooms end at the wall's inner face
    return Scene(density, inset, 0.06, name=f"synthetic-{seed}")


@pytest.fixture
def scenes() -> list[Scene]:
    return [synthetic_scene(seed) for seed in range(6)]
