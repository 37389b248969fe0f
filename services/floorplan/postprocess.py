"""Final solution post-processing (paper l.333): clean room polygons, then convert them to metres.

In pixels: drop spikes (vertices whose two edges enclose less than ``spike_deg``: refinement can
drag a vertex far out along a thin sliver that costs almost no area), merge consecutive vertices
closer than ``merge_px`` (5 px, as the paper), drop straight vertices (turn under ``straight_deg``,
8 degrees: the angle prior already discourages near-flat corners), repair invalid rings (shapely
``make_valid``, ``buffer(0)`` as a fallback, keeping the largest part), snap edges to the dominant
wall directions and square off unsupported slanted edges (``regularise.py``),
complete rooms through unscanned corners (``complete.py``), drop slivers and tiny holes, and cut
overlaps between rooms out of the lower-scored room. Rooms under ``min_score_under_m2`` scoring under
``min_score`` (their own fit, with walls along little of the outline) are dropped first, and so are rooms
under ``min_seen_under_m2`` whose floor the scan saw under ``min_seen`` times as densely as all the rooms'
together. Then map every vertex through the ``PixelTransform`` to metres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.validation import make_valid

from services.floorplan.complete import complete_rooms
from services.floorplan.proposals import signed_area_uv
from services.floorplan.regularise import regularise_rings
from services.floorplan.transform import PixelTransform


@dataclass(frozen=True)
class PostprocessConfig:
    merge_px: float = 5.0
    straight_deg: float = 8.0
    spike_deg: float = 12.0
    min_room_m2: float = 0.4
    min_hole_m2: float = 0.25
    min_thickness_m: float = 1.0
    regularise_deg: float = 20.0
    chamfer_m: float = 0.4
    slant_m: float = 1.5
    overlap_px: float = 1.0  # overlaps left this deep by the final vertex merge are cut again (shallower stay)
    tidy_px: float = 1.5  # vertices that cut leaves closer than this merge (its slivers at a neighbour's corner)
    complete: bool = True
    # Rooms whose own fit (ClassicalMetric.room_scores: interior share and wall support of the outline) is under
    # this are dropped: rooms carved out of open floor with walls along almost none of their outline.
    min_score: float = 0.52
    min_score_under_m2: float = 10.0  # ... if smaller than this: a large floor area is a room even with walls unseen
    # Rooms whose floor the scanner saw this much less than all the rooms' together (``metric.seen_ratios``) go too:
    # wall cavities, shafts and floor outside that walls and bridged openings enclose.
    min_seen: float = 0.5
    min_seen_under_m2: float = 8.0  # ... if smaller than this: a large space that walls enclose is a room, seen or not


def merge_close_vertices(ring: np.ndarray, merge_px: float) -> np.ndarray:
    """Repeatedly replace the closest pair of consecutive vertices nearer than ``merge_px`` by their midpoint."""
    ring = np.asarray(ring, dtype=np.float64)
    while len(ring) > 3:
        gaps = np.linalg.norm(np.roll(ring, -1, axis=0) - ring, axis=1)
        i = int(np.argmin(gaps))
        if gaps[i] >= merge_px:
            break
        j = (i + 1) % len(ring)
        mid = (ring[i] + ring[j]) / 2
        ring = np.delete(ring, j, axis=0)
        ring[i if j > i else i - 1] = mid
    return ring


def drop_spikes(ring: np.ndarray, spike_deg: float) -> np.ndarray:
    """Remove vertices whose two edges enclose less than ``spike_deg`` degrees (one at a time, sharpest first)."""
    ring = np.asarray(ring, dtype=np.float64)
    limit = math.radians(spike_deg)
    while len(ring) > 3:
        back = np.roll(ring, 1, axis=0) - ring
        ahead = np.roll(ring, -1, axis=0) - ring
        cross = back[:, 0] * ahead[:, 1] - back[:, 1] * ahead[:, 0]
        opening = np.abs(np.arctan2(cross, (back * ahead).sum(1)))
        i = int(np.argmin(opening))
        if opening[i] >= limit:
            break
        ring = np.delete(ring, i, axis=0)
    return ring


def drop_straight_vertices(ring: np.ndarray, straight_deg: float) -> np.ndarray:
    """Remove vertices where the ring turns by less than ``straight_deg`` degrees (one at a time, smallest first)."""
    ring = np.asarray(ring, dtype=np.float64)
    limit = math.radians(straight_deg)
    while len(ring) > 3:
        a = ring - np.roll(ring, 1, axis=0)
        b = np.roll(ring, -1, axis=0) - ring
        cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
        dot = (a * b).sum(1)
        turn = np.abs(np.arctan2(cross, dot))
        i = int(np.argmin(turn))
        if turn[i] >= limit:
            break
        ring = np.delete(ring, i, axis=0)
    return ring


def largest_polygon(geometry: shapely.Geometry) -> Polygon | None:
    """The largest Polygon of any geometry (None when it has no area)."""
    if isinstance(geometry, Polygon):
        return geometry if geometry.area > 0 else None
    parts = [g for g in getattr(geometry, "geoms", []) if isinstance(g, (Polygon, MultiPolygon))]
    polys = [p for g in parts for p in (g.geoms if isinstance(g, MultiPolygon) else [g])]
    polys = [p for p in polys if p.area > 0]
    return max(polys, key=lambda p: p.area) if polys else None


def valid_polygon(rings: Sequence[np.ndarray]) -> Polygon | None:
    """A valid shapely polygon from pixel rings (exterior first), repaired if needed."""
    if len(rings[0]) < 3:
        return None
    holes = [r for r in rings[1:] if len(r) >= 3]
    poly = Polygon(rings[0], holes)
    if poly.is_valid:
        return poly if poly.area > 0 else None
    fixed = largest_polygon(make_valid(poly))
    if fixed is None or not fixed.is_valid:
        fixed = largest_polygon(poly.buffer(0))
    return fixed


def clean_rings(rings: Sequence[np.ndarray], config: PostprocessConfig) -> list[np.ndarray]:
    out = []
    for ring in rings:
        ring = drop_spikes(ring, config.spike_deg)
        ring = drop_straight_vertices(merge_close_vertices(ring, config.merge_px), config.straight_deg)
        if len(ring) >= 3:
            out.append(ring)
    return out


def _rings_of(poly: Polygon) -> list[np.ndarray]:
    return [np.asarray(poly.exterior.coords)[:-1], *(np.asarray(r.coords)[:-1] for r in poly.interiors)]


def postprocess(
    rooms: Sequence[Sequence[np.ndarray]],
    scores: Sequence[float],
    transform: PixelTransform,
    config: PostprocessConfig = PostprocessConfig(),
    theta: float | None = None,
    wall: np.ndarray | None = None,
    slanted: Sequence[float] = (),
    seen: Sequence[float] | None = None,
) -> list[tuple[Polygon, int]]:
    """Clean pixel-space rooms (lists of rings) into valid metric polygons; returns (polygon in metres,
    index of the input room) for each room kept, in input order. ``theta``: the walls' dominant
    direction (radians, ``evidence.dominant_angle``); edges within ``regularise_deg`` of it or of
    its normal are snapped onto them (``regularise.py``; None or 0 degrees: off). ``wall`` (H, W)
    bool wall evidence: with ``theta``, rooms are completed through unscanned corners (``complete.py``) and
    slanted edges up to ``slant_m`` long that no wall supports and that follow none of the ``slanted`` wall
    directions (radians modulo 90 degrees, ``Evidence.slanted``) are squared off. ``seen``: per room its
    ``metric.seen_ratios`` (None: all seen)."""
    mpp = transform.metres_per_pixel
    min_area = config.min_room_m2 / mpp**2
    min_hole = config.min_hole_m2 / mpp**2
    cleaned: list[tuple[int, Polygon]] = []
    for i, rings in enumerate(rooms):
        area_m2 = abs(signed_area_uv(rings[0])) * mpp**2
        if scores[i] < config.min_score and area_m2 < config.min_score_under_m2:
            continue
        if seen is not None and seen[i] < config.min_seen and area_m2 < config.min_seen_under_m2:
            continue
        kept = clean_rings(rings, config)
        if not kept:
            continue
        if theta is not None and config.regularise_deg > 0:
            kept = regularise_rings(
                kept,
                theta,
                config.regularise_deg,
                wall=wall,
                chamfer_px=config.chamfer_m / mpp,
                slant_px=config.slant_m / mpp,
                slanted=slanted,
                # Parallel edges closer than merge_px become one: the final clean would merge a shorter jog's two
                # vertices into one and tilt both edges.
                merge_px=config.merge_px,
            )
        poly = valid_polygon(kept)
        if poly is None:
            continue
        holes = [h for h in poly.interiors if Polygon(h).area >= min_hole]
        poly = Polygon(poly.exterior, holes)
        cleaned.append((i, poly))
    if config.complete and wall is not None and theta is not None and cleaned:
        completed = complete_rooms([poly for _, poly in cleaned], wall, theta)
        cleaned = [(i, poly) for (i, _), poly in zip(cleaned, completed, strict=True)]
    # Overlaps: the lower-scored room gives the shared area up; one lying wholly inside better rooms is dropped.
    order = sorted(range(len(cleaned)), key=lambda k: -scores[cleaned[k][0]])
    resolved: list[tuple[int, Polygon | None]] = list(cleaned)
    for rank, k in enumerate(order):
        i, poly = cleaned[k]
        better = [other for b in order[:rank] if (other := resolved[b][1]) is not None]
        resolved[k] = (i, _cut_out(poly, better, simplify_px=0.5))
    kept: list[tuple[int, Polygon]] = []
    for k in order:
        i, poly = resolved[k]
        if poly is None:
            continue
        rings = clean_rings(_rings_of(poly), config)
        poly = valid_polygon(rings) if rings else None
        # Cleaning merges the vertices of a shallow cut (a strip under merge_px deep) back over the better room.
        poly = poly if poly is None else _cut_out(poly, [better for _, better in kept], config.overlap_px)
        poly = poly if poly is None else _tidy(poly, config)
        if poly is None or poly.area < min_area:
            continue
        # Slivers: thinner than min_thickness on average (area / half perimeter).
        if poly.area / (poly.exterior.length / 2) < config.min_thickness_m / mpp / 2:
            continue
        kept.append((i, poly))
    kept.sort(key=lambda item: item[0])
    return [(shapely.transform(poly, lambda uv: transform.to_metres(uv)), i) for i, poly in kept]


def _tidy(poly: Polygon, config: PostprocessConfig) -> Polygon | None:
    """``poly`` without vertices closer than ``tidy_px`` and the straight vertices that leaves."""
    rings = [
        drop_straight_vertices(merge_close_vertices(r, config.tidy_px), config.straight_deg) for r in _rings_of(poly)
    ]
    return valid_polygon(rings) if len(rings[0]) >= 3 else None


def _depth(geometry: shapely.Geometry) -> float:
    """Short side of the minimum rotated rectangle of ``geometry``."""
    box = np.asarray(shapely.minimum_rotated_rectangle(geometry).exterior.coords)
    sides = np.hypot(*np.diff(box[:3], axis=0).T)
    return float(sides.min())


def _cut_out(
    poly: Polygon, others: Sequence[Polygon], depth_px: float = 0.0, simplify_px: float = 0.0
) -> Polygon | None:
    """``poly`` without the parts of ``others`` it overlaps over more than a pixel's area and more than ``depth_px``
    deep (the short side of the overlap's minimum rotated rectangle; 0: any depth), keeping the largest valid
    piece of each cut, simplified by ``simplify_px`` (Douglas-Peucker; 0: not)."""
    for other in others:
        if not poly.intersects(other):
            continue
        shared = poly.intersection(other)
        if shared.area > 1.0 and (depth_px <= 0 or _depth(shared) > depth_px):
            poly = largest_polygon(make_valid(poly.difference(other)))
            if poly is None:
                return None
            if simplify_px:
                poly = poly.simplify(simplify_px)
    return poly
