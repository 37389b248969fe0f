"""Complete rooms through unscanned corners: a room whose outline is its bounding rectangle (in the
walls' dominant direction) but for a notch that no wall explains becomes that rectangle.

Tall furniture and occluded corners leave parts of a room without floor points. The segment then
stops at the edge of the scanned floor, its polygon gets a notch and extra corners, and neither
the wall evidence nor the search can put them back. A notch made by walls (an L-shaped room) is
outlined by walls; a notch made by missing data is not. So a room is completed when its outline
inside the rectangle (the notch's sides) lies on walls for less than ``max_backed`` of its length,
the room already fills ``min_fill`` of the rectangle, and the rectangle takes no other room's area.
All in pixels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import shapely
from shapely.affinity import rotate
from shapely.geometry import LineString, MultiLineString, Polygon, box


@dataclass(frozen=True)
class CompletionConfig:
    """``min_fill``: room area / rectangle area; ``max_backed``: share of the notch's sides on walls;
    ``margin_px``: outline this close to the rectangle's sides counts as on them; ``wall_reach_px``:
    how far from a wall pixel an outline point still lies on it; ``max_overlap``: share of the added
    area another room may hold."""

    min_fill: float = 0.8
    max_backed: float = 0.3
    margin_px: float = 3.0
    wall_reach_px: int = 2
    max_overlap: float = 0.05


def bounding_rectangle(poly: Polygon, theta: float) -> Polygon:
    """The smallest rectangle with sides along ``theta`` and ``theta + pi/2`` (radians) holding ``poly``."""
    turned = rotate(poly, -theta, origin=(0.0, 0.0), use_radians=True)
    return rotate(box(*turned.bounds), theta, origin=(0.0, 0.0), use_radians=True)


def _lines(geometry: shapely.Geometry) -> list[LineString]:
    if isinstance(geometry, LineString):
        return [geometry] if geometry.length > 0 else []
    if isinstance(geometry, MultiLineString):
        return [g for g in geometry.geoms if g.length > 0]
    return [g for g in getattr(geometry, "geoms", []) if isinstance(g, LineString) and g.length > 0]


def backed_share(lines: Sequence[LineString], near_wall: np.ndarray) -> float:
    """Share of the total length of ``lines`` (pixels) whose points lie on ``near_wall`` (H, W) bool."""
    points = [shapely.get_coordinates(line.interpolate(np.arange(0.0, line.length + 1e-9, 1.0))) for line in lines]
    if not points:
        return 1.0
    uv = np.round(np.concatenate(points)).astype(int)
    h, w = near_wall.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    hits = np.zeros(len(uv), bool)
    hits[inside] = near_wall[uv[inside, 1], uv[inside, 0]]
    return float(hits.mean())


def complete_rooms(
    rooms: Sequence[Polygon], wall: np.ndarray, theta: float, config: CompletionConfig = CompletionConfig()
) -> list[Polygon]:
    """``rooms`` (pixel polygons) with each one completed to its bounding rectangle where the module's
    rule allows; ``wall`` (H, W) bool wall evidence, ``theta`` the walls' dominant direction (radians)."""
    reach = 2 * config.wall_reach_px + 1
    near_wall = cv2.dilate(np.asarray(wall, np.uint8), np.ones((reach, reach), np.uint8)) > 0
    out = list(rooms)
    for k, poly in enumerate(rooms):
        rect = bounding_rectangle(Polygon(poly.exterior), theta)
        if rect.area <= 0 or poly.area < config.min_fill * rect.area:
            continue
        added = rect.difference(Polygon(poly.exterior))
        if added.area < config.margin_px**2:
            continue
        notch = _lines(poly.exterior.difference(rect.exterior.buffer(config.margin_px)))
        if not notch or backed_share(notch, near_wall) > config.max_backed:
            continue
        taken = sum(added.intersection(other).area for j, other in enumerate(out) if j != k)
        if taken > config.max_overlap * added.area:
            continue
        holes = [h for h in poly.interiors if rect.contains(Polygon(h))]
        out[k] = Polygon(rect.exterior, holes)
    return out
