"""Building footprints and polygon helpers for the plan simulator (metres, local frame).

Footprints are the outer faces of the exterior walls: rectangles, L, T and U shapes (Manhattan)
and the same with corners cut at 30-60 degrees (non-Manhattan). Real room outlines
(Matterport3D layouts) can serve as footprints when the real-data folder is present.
"""

from __future__ import annotations

import json
import math
import zipfile
from functools import lru_cache
from pathlib import Path

import numpy as np
from shapely import affinity
from shapely.geometry import LineString, MultiPolygon, Polygon, box
from shapely.geometry.polygon import orient
from shapely.ops import split

MITRE = {"join_style": "mitre", "mitre_limit": 10.0}


def rectangle(width: float, depth: float) -> Polygon:
    return box(0.0, 0.0, width, depth)


def manhattan_footprint(rng: np.random.Generator, area_m2: float, kind: str | None = None) -> Polygon:
    """A rectangle, L, T or U footprint of about ``area_m2`` (corner at the origin, axis-aligned)."""
    kind = kind or str(rng.choice(["rect", "L", "T", "U"], p=[0.3, 0.35, 0.15, 0.2]))
    aspect = float(rng.uniform(1.0, 1.9))
    removed = {"rect": 0.0, "L": 0.2, "T": 0.25, "U": 0.2}[kind]
    gross = area_m2 / (1.0 - removed)
    width = math.sqrt(gross * aspect)
    depth = gross / width
    outline = rectangle(width, depth)
    if kind == "L":
        nw, nd = width * rng.uniform(0.3, 0.5), depth * rng.uniform(0.3, 0.5)
        outline = outline.difference(box(width - nw, depth - nd, width + 1, depth + 1))
    elif kind == "T":
        nw, nd = width * rng.uniform(0.2, 0.32), depth * rng.uniform(0.3, 0.45)
        outline = outline.difference(box(-1, depth - nd, nw, depth + 1)).difference(
            box(width - nw, depth - nd, width + 1, depth + 1)
        )
    elif kind == "U":
        nw, nd = width * rng.uniform(0.25, 0.4), depth * rng.uniform(0.3, 0.5)
        left = width * rng.uniform(0.3, 0.7) - nw / 2
        outline = outline.difference(box(left, depth - nd, left + nw, depth + 1))
    return clean(outline)


def chamfer(outline: Polygon, rng: np.random.Generator, cuts: int = 1) -> Polygon:
    """Cut ``cuts`` convex corners of ``outline`` by lines at 30-60 degrees to the axes."""
    corners = _convex_corners(outline)
    rng.shuffle(corners)
    for x, y, dx, dy in corners[:cuts]:
        angle = math.radians(rng.uniform(30.0, 60.0))
        leg = float(rng.uniform(1.5, 3.5))
        a = (x + dx * leg, y)
        b = (x, y + dy * leg * math.tan(angle))
        cut = Polygon([(x, y), a, b])
        candidate = clean(outline.difference(cut.buffer(1e-9)))
        if isinstance(candidate, Polygon) and candidate.area > 0.7 * outline.area:
            outline = candidate
    return outline


def _convex_corners(outline: Polygon) -> list[tuple[float, float, float, float]]:
    """(x, y, dx, dy) of the convex right-angle corners, with unit steps into the polygon along the edges."""
    coords = np.asarray(orient(outline).exterior.coords)[:-1]
    corners = []
    for i, (x, y) in enumerate(coords):
        px, py = coords[i - 1]
        nx, ny = coords[(i + 1) % len(coords)]
        cross = (x - px) * (ny - y) - (y - py) * (nx - x)
        if cross <= 0:
            continue
        ex, ey = np.sign(nx - x), np.sign(ny - y)
        fx, fy = np.sign(px - x), np.sign(py - y)
        dx, dy = (ex if ex else fx), (ey if ey else fy)
        if dx and dy:
            corners.append((float(x), float(y), float(dx), float(dy)))
    return corners


def split_polygon(polygon: Polygon, point: tuple[float, float], angle: float) -> list[Polygon]:
    """Pieces of ``polygon`` cut by the line through ``point`` at ``angle`` radians."""
    reach = 4.0 * math.sqrt(polygon.area) + polygon.length
    dx, dy = math.cos(angle) * reach, math.sin(angle) * reach
    line = LineString([(point[0] - dx, point[1] - dy), (point[0] + dx, point[1] + dy)])
    return [clean(piece) for piece in split(polygon, line).geoms if piece.area > 1e-6]


def clean(geometry) -> Polygon:
    """Drop collinear vertices and slivers; the largest part when the geometry falls apart."""
    geometry = geometry.buffer(0)
    if isinstance(geometry, MultiPolygon):
        geometry = max(geometry.geoms, key=lambda part: part.area)
    if not isinstance(geometry, Polygon) or geometry.is_empty:
        return Polygon()
    return orient(geometry.simplify(1e-6, preserve_topology=True), sign=1.0)


def min_width(polygon: Polygon) -> float:
    """Short side of the minimum rotated rectangle (a cheap proxy for the narrowest width)."""
    rect = polygon.minimum_rotated_rectangle
    coords = np.asarray(rect.exterior.coords)
    sides = np.hypot(*np.diff(coords[:3], axis=0).T)
    return float(sides.min())


def is_thin(polygon: Polygon, width: float) -> bool:
    """True when some part of ``polygon`` is narrower than ``width`` (erosion splits or empties it)."""
    eroded = polygon.buffer(-width / 2, **MITRE)
    if eroded.is_empty or isinstance(eroded, MultiPolygon):
        return True
    return eroded.buffer(width / 2, **MITRE).area < 0.9 * polygon.area


def transform_plan_geometry(geometry, angle_deg: float, offset: tuple[float, float]):
    """Rotate about the origin by ``angle_deg`` then translate by ``offset`` (metres)."""
    rotated = affinity.rotate(geometry, angle_deg, origin=(0.0, 0.0))
    return affinity.translate(rotated, offset[0], offset[1])


@lru_cache(maxsize=2)
def matterport_outlines(zip_path: str) -> tuple[Polygon, ...]:
    """Room outlines (metres, x and -z of the layout corners) of the Matterport3D layout archive.

    Real, often non-cuboid room shapes (``layoutPoints.points[].xyz``, y up); invalid ones skipped.
    """
    outlines: list[Polygon] = []
    with zipfile.ZipFile(zip_path) as archive:
        for name in sorted(archive.namelist()):
            if not name.endswith(".json"):
                continue
            try:
                data = json.loads(archive.read(name))
                xyz = np.array([p["xyz"] for p in data["layoutPoints"]["points"]], dtype=float)
            except (KeyError, TypeError, ValueError):
                continue
            if len(xyz) < 4:
                continue
            outline = Polygon(np.column_stack([xyz[:, 0], -xyz[:, 2]]))
            if outline.is_valid and outline.area > 4.0:
                outlines.append(orient(outline, sign=1.0))
    return tuple(outlines)


def real_footprint(rng: np.random.Generator, zip_path: Path, area_m2: float) -> Polygon | None:
    """A real Matterport3D room outline scaled to ``area_m2``, or None when none is usable."""
    outlines = matterport_outlines(str(zip_path)) if zip_path.is_file() else ()
    if not outlines:
        return None
    outline = outlines[int(rng.integers(len(outlines)))]
    scale = math.sqrt(area_m2 / outline.area)
    outline = affinity.scale(outline, scale, scale, origin=(0, 0))
    minx, miny, _, _ = outline.bounds
    return clean(affinity.translate(outline, -minx, -miny))
