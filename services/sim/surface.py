"""Surface sampling of a building: points spread evenly over every surface, no stations, no occlusion.

A second scan model beside ray casting (``scan.py``), like a point cloud sampled from a mesh (a CAD
model, or a reconstruction fused from many views): walls carry points on both faces over their whole
height, floors and ceilings are evenly covered, furniture hides nothing. The surfaces are those the
ray caster sees (``scan.build_obstacles``: walls, door lintels, furniture sides; plus the floor, the
ceiling and furniture tops); glass gives no points. Noise is isotropic, ``range_noise_m`` of a point
``NOISE_RANGE_M`` away; outliers and unscanned wall patches as in ``scan.py``.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from services.sim.clutter import Box, place_furniture
from services.sim.plans import Storey
from services.sim.scan import (
    CEILING,
    FLOOR,
    GLASS,
    TOP,
    ScanSpec,
    _colours,
    _dropout_mask,
    _palette,
    build_obstacles,
)

NOISE_RANGE_M = 5.0


def uniform_in(region: BaseGeometry, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, 2) points uniform in ``region`` (metres), by rejection in its bounds."""
    if count <= 0 or region.is_empty or region.area <= 0:
        return np.zeros((0, 2))
    minx, miny, maxx, maxy = region.bounds
    shapely.prepare(region)
    share = region.area / max((maxx - minx) * (maxy - miny), 1e-12)
    found: list[np.ndarray] = []
    total = 0
    while total < count:
        xy = rng.uniform((minx, miny), (maxx, maxy), size=(int((count - total) / share * 1.1) + 16, 2))
        xy = xy[shapely.contains_xy(region, xy[:, 0], xy[:, 1])]
        found.append(xy)
        total += len(xy)
    return np.concatenate(found)[:count]


def sample_storey(storey: Storey, spec: ScanSpec, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) float64 (storey frame, z from its floor) and colours (N, 3) uint8 of one storey: the
    preset's point budget spread over the surfaces in proportion to their area."""
    boxes = place_furniture(storey, rng, spec.furniture_per_room)
    obstacles = build_obstacles(storey, boxes)
    edges = obstacles.edges
    lengths = np.hypot(edges[:, 2] - edges[:, 0], edges[:, 3] - edges[:, 1])
    face_area = np.where(obstacles.kind == GLASS, 0.0, lengths * (obstacles.zhi - obstacles.zlo))
    free = shapely.union_all([*storey.rooms, *(d.polygon for d in storey.doors)])
    footprints = shapely.union_all([b.polygon for b in boxes]) if boxes else Polygon()
    floor = free.difference(footprints)
    total = float(face_area.sum()) + floor.area + free.area + sum(b.polygon.area for b in boxes)
    budget = int(rng.integers(spec.points[0], spec.points[1] + 1))
    density = budget / max(total, 1e-9)  # points per m2

    per_face = rng.poisson(density * face_area)
    which = np.repeat(np.arange(len(edges)), per_face)
    t = rng.random(len(which))[:, None]
    xy = edges[which, :2] + t * (edges[which, 2:] - edges[which, :2])
    z = obstacles.zlo[which] + rng.random(len(which)) * (obstacles.zhi[which] - obstacles.zlo[which])
    parts = [np.column_stack([xy, z])]
    kinds, owners = [obstacles.kind[which]], [which]
    for region, height, kind, owner in _horizontal_surfaces(floor, free, boxes, storey.ceiling_m):
        flat = uniform_in(region, int(rng.poisson(density * region.area)), rng)
        parts.append(np.column_stack([flat, np.full(len(flat), height)]))
        kinds.append(np.full(len(flat), kind))
        owners.append(np.full(len(flat), owner))
    points = np.concatenate(parts)
    kind, owner = np.concatenate(kinds), np.concatenate(owners)
    sigma = spec.range_noise_m[0] + spec.range_noise_m[1] * NOISE_RANGE_M
    points = points + rng.normal(0.0, sigma, points.shape)
    colours = _colours(kind, owner, obstacles, _palette(len(edges), len(boxes), rng), rng)
    if spec.dropout_patches > 0:
        keep = _dropout_mask(points, kind, storey, spec, rng)
        points, colours = points[keep], colours[keep]
    points[:, 2] += storey.floor_z
    return points, colours


def _horizontal_surfaces(floor: BaseGeometry, free: BaseGeometry, boxes: list[Box], ceiling_m: float):
    """(region, height m, kind, owner) of the floor (less furniture footprints), the ceiling and each box top."""
    yield floor, 0.0, FLOOR, -1
    yield free, ceiling_m, CEILING, -1
    for index, item in enumerate(boxes):
        yield item.polygon, item.height, TOP, index
