"""Snap room outlines to the building's two dominant wall directions (a post-processing step).

Douglas-Peucker on a raster contour and gradient refinement leave edges a degree or two off the
walls they follow, and the short edge of a small jog or a staircase contour (a wall at an angle to the
pixel grid) tens of degrees; a corner between two such edges is then off too. Each edge
within ``tolerance_deg`` of a dominant direction (``evidence.dominant_angle``: theta and
theta + 90 degrees) is turned onto it about its midpoint. Other edges (slanted walls) take the
direction of the wall they lie on when a wall mask is given and the wall supports them
(``wall_direction``: principal axis of the wall pixels along the edge), else keep their own.
Edges shorter than ``chamfer_px`` that cut a corner between two other edges are dropped (a thick
wall fills the tip of an acute corner). A slanted edge up to ``slant_px`` long between two snapped
edges that no wall supports and that follows none of the scene's slanted wall directions (``slanted``)
is squared off (``_square_slants``): furniture or an unscanned corner made the contour cut a right-angled
corner or a wall's step diagonally, and the walls say which. Vertices become the intersections of
consecutive edge lines; consecutive snapped edges that end up parallel are merged when their lines are within
``merge_px`` of each other, and joined by a connector across the two lines (itself a dominant
direction) otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from shapely.geometry import Polygon

SLANTED_TOLERANCE_DEG = 10.0  # an edge this close to a slanted wall direction follows it
# A slanted edge is on a wall when wall pixels within LOOSE_BAND_PX of it cover LOOSE_SUPPORT of its middle
# (``wall_direction``): stricter than the fit's band, which a wall junction beside a short edge can satisfy.
LOOSE_BAND_PX = 2.0
LOOSE_SUPPORT = 0.8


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


def wall_direction(
    a: np.ndarray,
    b: np.ndarray,
    wall: np.ndarray,
    band_px: float = 3.0,
    min_support: float = 0.5,
    max_turn_deg: float = 10.0,
) -> np.ndarray | None:
    """Unit direction of the wall under the edge ``a`` -> ``b`` ((2,) pixels (u, v)): the principal axis
    of the ``wall`` (H, W) pixels within ``band_px`` of the edge's middle 70%, when they cover
    ``min_support`` of that length and turn the edge by at most ``max_turn_deg``; else None."""
    d = b - a
    length = float(np.hypot(*d))
    h, w = wall.shape
    u0, v0 = max(int(min(a[0], b[0]) - band_px), 0), max(int(min(a[1], b[1]) - band_px), 0)
    u1, v1 = min(int(max(a[0], b[0]) + band_px) + 2, w), min(int(max(a[1], b[1]) + band_px) + 2, h)
    if length < 1e-9 or u1 <= u0 or v1 <= v0:
        return None
    vs, us = np.nonzero(wall[v0:v1, u0:u1])
    points = np.stack([us + u0, vs + v0], axis=1).astype(np.float64)
    t = d / length
    # A digital line along t has one pixel per 1 / max(|t_u|, |t_v|) of its length (1.41 at 45 degrees).
    pitch = max(abs(t[0]), abs(t[1]))
    along = (points - a) @ t
    middle = (along >= 0.15 * length) & (along <= 0.85 * length)
    centre, axis = a, t
    for _ in range(3):  # fit, then fit again in a band around the fitted line
        across = (points - centre) @ np.array([-axis[1], axis[0]])
        keep = middle & (np.abs(across) <= band_px)
        if np.unique(np.round(along[keep] * pitch)).size < min_support * 0.7 * length * pitch:
            return None
        centre = points[keep].mean(axis=0)
        _, vectors = np.linalg.eigh((points[keep] - centre).T @ (points[keep] - centre))
        axis = vectors[:, -1] if vectors[:, -1] @ t > 0 else -vectors[:, -1]
    if float(axis @ t) < math.cos(math.radians(max_turn_deg)):
        return None
    return axis


def regularise_ring(
    ring: np.ndarray,
    theta: float,
    tolerance_deg: float = 8.0,
    merge_px: float = 2.0,
    wall: np.ndarray | None = None,
    chamfer_px: float = 0.0,
    slant_px: float = 0.0,
    slanted: Sequence[float] = (),
) -> np.ndarray:
    """``ring`` (N, 2) pixels with near-dominant edges snapped and, given ``wall`` (H, W) bool, slanted
    edges turned onto their walls; edges shorter than ``chamfer_px`` that cut a corner are dropped
    (``_drop_chamfers``); given ``wall``, unsupported slanted edges up to ``slant_px`` long that follow none
    of the ``slanted`` wall directions (radians modulo 90 degrees, ``Evidence.slanted``) are squared off
    (``_square_slants``; module doc); (M, 2), M may differ from N."""
    ring = np.asarray(ring, dtype=np.float64)
    n = len(ring)
    if n < 3:
        return ring
    tolerance = math.radians(tolerance_deg)
    slanted_tolerance = math.radians(SLANTED_TOLERANCE_DEG)
    lines: list[tuple[np.ndarray, np.ndarray, bool, float]] = []  # (point, unit direction, snapped, length)
    loose: list[bool] = []  # slanted, on no wall and along no slanted wall direction
    for i in range(n):
        a, b = ring[i], ring[(i + 1) % n]
        d = b - a
        length = float(np.hypot(*d))
        if length < 1e-9:
            continue
        angle, snapped = _snap(math.atan2(d[1], d[0]), theta, tolerance)
        direction = np.array([math.cos(angle), math.sin(angle)])
        fitted = None
        if not snapped and wall is not None:
            fitted = wall_direction(a, b, wall)
            direction = direction if fitted is None else fitted
        lines.append(((a + b) / 2, direction, snapped, length))
        loose.append(
            slant_px > 0
            and wall is not None
            and not snapped
            and not any(_snap(angle, axis, slanted_tolerance)[1] for axis in slanted)
            and (fitted is None or wall_direction(a, b, wall, band_px=LOOSE_BAND_PX, min_support=LOOSE_SUPPORT) is None)
        )
    lines = _square_slants(lines, loose, slant_px, merge_px)
    merged = _drop_chamfers(_merge_parallel(lines, merge_px), chamfer_px)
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


def _square_slants(lines: list, loose: list[bool], slant_px: float, merge_px: float, min_turn_deg: float = 45) -> list:
    """Square off ``loose`` edges up to ``slant_px`` long between two snapped edges. When those two turn by
    ``min_turn_deg`` at least and meet within the edge's length of its middle, the edge is dropped (the corner
    it cut comes back); when they are parallel, it becomes a connector across them through its middle (a step;
    dropped when the two lie within ``merge_px`` of each other, which then merge)."""
    lines, loose = list(lines), list(loose)
    min_sin = math.sin(math.radians(min_turn_deg))
    changed = slant_px > 0
    while changed and len(lines) > 4:
        changed = False
        for k, (point, _, _, length) in enumerate(lines):
            (p, u, snapped_p, _), (q, v, snapped_q, _) = lines[k - 1], lines[(k + 1) % len(lines)]
            if not loose[k] or length > slant_px or not (snapped_p and snapped_q):
                continue
            cross = abs(u[0] * v[1] - u[1] * v[0])
            normal = np.array([-u[1], u[0]])
            if cross < 1e-6 and abs(float(np.dot(q - p, normal))) > merge_px:
                lines[k], loose[k] = (point, normal, True, length), False
            elif cross < 1e-6 or (cross >= min_sin and _near(_intersect(p, u, q, v), point, length)):
                del lines[k], loose[k]
            else:
                continue
            changed = True
            break
    return lines


def _near(corner: np.ndarray | None, point: np.ndarray, distance: float) -> bool:
    return corner is not None and float(np.hypot(*(corner - point))) <= distance


def _drop_chamfers(lines: list, chamfer_px: float, min_turn_deg: float = 20.0) -> list:
    """Drop edges shorter than ``chamfer_px`` whose neighbours meet (turning by ``min_turn_deg`` at least)
    within twice ``chamfer_px`` of them: the corner a thick wall cut off, above all an acute one, comes back."""
    lines = list(lines)
    min_sin = math.sin(math.radians(min_turn_deg))
    changed = chamfer_px > 0
    while changed and len(lines) > 3:
        changed = False
        for k in sorted(range(len(lines)), key=lambda i: lines[i][3]):
            if lines[k][3] >= chamfer_px:
                break
            (p, u, _, _), (q, v, _, _) = lines[k - 1], lines[(k + 1) % len(lines)]
            if abs(u[0] * v[1] - u[1] * v[0]) < min_sin:
                continue
            corner = _intersect(p, u, q, v)
            if corner is None or np.hypot(*(corner - lines[k][0])) > 2 * chamfer_px:
                continue
            del lines[k]
            changed = True
            break
    return lines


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
    rings: list[np.ndarray],
    theta: float,
    tolerance_deg: float = 8.0,
    max_area_change: float = 0.05,
    wall: np.ndarray | None = None,
    chamfer_px: float = 0.0,
    slant_px: float = 0.0,
    slanted: Sequence[float] = (),
    merge_px: float = 2.0,
) -> list[np.ndarray]:
    """Every ring of a room regularised (``wall``, ``chamfer_px``, ``slant_px``, ``slanted``, ``merge_px``: see
    ``regularise_ring``); the room is kept as it was when the result is not a valid polygon or its area
    changes by more than ``max_area_change`` (relative)."""
    snapped = [
        regularise_ring(
            r, theta, tolerance_deg, merge_px, wall=wall, chamfer_px=chamfer_px, slant_px=slant_px, slanted=slanted
        )
        for r in rings
    ]
    if any(len(r) < 3 for r in snapped):
        return rings
    before = Polygon(rings[0], [r for r in rings[1:] if len(r) >= 3])
    after = Polygon(snapped[0], snapped[1:])
    if not after.is_valid or before.area <= 0 or abs(after.area - before.area) > max_area_change * before.area:
        return rings
    return snapped
