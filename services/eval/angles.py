"""Signed corner angles of a polygon ring, as the published floor-plan evaluator computes them.

Each edge becomes a homogeneous line; its normal is oriented towards the side of the line where
the image origin (0, 0) lies; the corner's magnitude is the angle between the two normals. The
sign is + where the vertex turns the same way as the ring as a whole (convex), - where it turns
the other way (reflex), 0 at a straight or repeated vertex. The published code normalises with
``norm + 1e-4`` twice and divides by ``c + 1e-4``; far from the origin this pulls angles slightly
towards 90 degrees. It is mirrored here because published digits depend on it.
"""

from __future__ import annotations

import numpy as np

EPS = 1e-4


def _oriented_normals(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Unit normals (n, 2) of the lines through ``start`` -> ``end`` (n, 2), oriented towards the origin."""
    ones = np.ones((len(start), 1))
    line = -np.cross(np.hstack([start, ones]), np.hstack([end, ones]))
    line = line / (np.linalg.norm(line, axis=1, keepdims=True) + EPS)
    normal = line[:, :2] / (line[:, 2:3] + EPS)
    return normal / (np.linalg.norm(normal, axis=1, keepdims=True) + EPS)


def corner_angles(ring: np.ndarray) -> np.ndarray:
    """Signed corner angles in degrees (n,) of an open ring (n, 2) of pixel vertices (x, y)."""
    point = np.asarray(ring, dtype=np.float64)
    if len(point) < 3:
        return np.zeros(len(point))
    previous = np.roll(point, 1, axis=0)
    following = np.roll(point, -1, axis=0)
    n_in = _oriented_normals(previous, point)
    n_out = _oriented_normals(point, following)
    magnitude = np.degrees(np.arccos(np.clip(np.sum(n_in * n_out, axis=1), -1.0, 1.0)))
    into, out = point - previous, following - point
    turn = np.sign(into[:, 0] * out[:, 1] - into[:, 1] * out[:, 0])
    signed = magnitude * turn
    return signed * np.sign(signed.sum())
