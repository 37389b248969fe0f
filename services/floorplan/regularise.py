"""Snap room outlines to the building's two dominant wall directions (a post-processing step).

Douglas-Peucker on a raster contour and gradient refinement leave edges a degree or two off the
walls they follow; a corner between two such edges is then a few degrees off too. Each edge
within ``tolerance_deg`` of a dominant direction (``evidence.dominant_angle``: theta and
theta + 90 degrees) is turned onto it about its midpoint; other edges (slanted walls) keep their
own direction. Vertices become the intersections of consecutive edge lines; consecutive snapped
edges that end up parallel are merged when their lines are within ``merge_px`` of each other, and
joined by a connector across the two lines (itself a dominant direction) otherwise.
"""

from __future__ import annotations

import math

import numpy as np
from shapely.geometry import Polygon


def _fold(angle: float) -> float:
    """An undirected line angle in [0, pi)."""
    return angle % math.pi


def _snap(direction: float, theta: float, tolerance: float) -> tuple[float, bool]:
    """``direction`` (radians, undirected) moved onto theta or theta + pi/2 when within ``tolerance``."""
    for axis in (theta, theta + math.pi / 2):
        delta = (_fold(direction) - _fold(axis) + math.pi / 2) % math.pi - math.pi / 2
        if abs(delta) <= tolerance:
            return _fold(axis), True
    return _fold(direction), False


def _intersect(p: np.ndarray, u: np.ndarray, q: np.ndarray, v: np.ndarray) -> np.ndarray | None:
    """The intersection of lines p + s u and q + t v, None when (nearly) parallel."""
    cross = u[0] * v[1] - u[1] * v[0]
    if abs(cross) < 1e-6:
        return None
    s = ((q[0] - p[0]) * v[1] - (q[1] - p[1]) * v[0]) / cross
    return p + s * u


def regularise_ring(ring: np.ndarray, theta: float, tolerance_deg: float = 8.0, merge_px: float = 2.0) -> np.ndarray:
    """``ring`` (N, 2) pixels with near-dominant edges snapped (module doc); (M, 2), M may differ from N."""
    ring = np.asarray(ring, dtype=np.float64)
    n = len(ring)
    if n < 3:
        return ring
    tolerance = math.radians(tolerance_deg)
    lines: list[tuple[np.ndarray, np.ndarray, bool, float]] = []  # (point, unit direction, snapped, length)
    for i in range(n):
        a, b = ring[i], ring[(i + 1) % n]
        d = b - a
        length = float(np.hypot(*d))
        if length < 1e-9:
            continue
        angle, snapped = _snap(math.atan2(d[1], d[0]), theta, tolerance)
        lines.append(((a + b) / 2, np.array([math.cos(angle), math.sin(angle)]), snapped, length))
    merged = _merge_parallel(lines, merge_px)
    if len(merged) < 3:
        return ring
    out: list[np.ndarray] = []
    for k in range(len(merged)):
        p, u, _, _ = merged[k - 1]
        q, v, _, _ = merged[k]
        corner = _intersect(p, u, q, v)
        if corner is None:  # parallel lines farther apart than merge_px: a connector across both
            out.append(p + np.dot(q - p, u) * u)
            out.append(q)
        else:
            out.append(corner)
    return np.asarray(out)


def _merge_parallel(lines: list, merge_px: float) -> list:
    """Consecutive snapped lines of one direction within ``merge_px`` become one (length-weighted)."""
    lines = list(lines)
    changed = True
    while changed and len(lines) > 3:
        changed = False
        for k in range(len(lines)):
            (p, u, su, lu), (q, v, sv, lv) = lines[k - 1], lines[k]
            if not (su and sv) or abs(u[0] * v[1] - u[1] * v[0]) > 1e-6:
                continue
            normal = np.array([-u[1], u[0]])
            if abs(float(np.dot(q - p, normal))) > merge_px:
                continue
            point = (p * lu + q * lv) / (lu + lv)
            lines[k - 1] = (point, u, True, lu + lv)
            del lines[k]
            changed = True
            break
    return lines


def regularise_rings(
    rings: list[np.ndarray], theta: float, tolerance_deg: float = 8.0, max_area_change: float = 0.05
) -> list[np.ndarray]:
    """Every ring of a room regularised; the room is kept as it was when the result is not a valid
    polygon or its area changes by more than ``max_area_change`` (relative)."""
    snapped = [regularise_ring(r, theta, tolerance_deg) for r in rings]
    if any(len(r) < 3 for r in snapped):
        return rings
    before = Polygon(rings[0], [r for r in rings[1:] if len(r) >= 3])
    after = Polygon(snapped[0], snapped[1:])
    if not after.is_valid or before.area <= 0 or abs(after.area - before.area) > max_area_change * before.area:
        return rings
    return snapped
