"""Room proposals: Douglas-Peucker polygonisations of each room segment (paper l.293).

Each segment's contour is simplified with ``eps = d * L`` (``L`` the ring's perimeter) for every
``d`` in D = {0.04, 0.02, 0.01}, at most ``MAX_EPS_M`` (the paper's rooms fill a 256 px map; a
corridor of a 60 m office floor would otherwise be cut down to a few chords); two polygons of
the same segment with the same vertex counts are duplicates and only the first is kept. Segments
with holes (ring corridors, courtyards) give proposals with holes: every ring is simplified.
Coordinates are pixels (u, v), pixel centres at integers; exteriors counter-clockwise and holes
clockwise *as seen with y up* (the metric frame).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from services.floorplan.segments import Segment

DP_LEVELS: tuple[float, ...] = (0.04, 0.02, 0.01)
MAX_EPS_M = 0.5


@dataclass
class RoomProposal:
    """A polygon proposal of one segment: ``rings[0]`` the exterior, the rest holes, each (n, 2) float (u, v)."""

    segment: int
    d: float
    rings: list[np.ndarray]

    @property
    def vertex_counts(self) -> tuple[int, ...]:
        return tuple(len(r) for r in self.rings)


def signed_area_uv(ring: np.ndarray) -> float:
    """Shoelace area in (u, v) pixel coordinates (v down): > 0 means clockwise on screen,
    i.e. counter-clockwise in the y-up metric frame."""
    u, v = ring[:, 0], ring[:, 1]
    return -0.5 * float(np.dot(u, np.roll(v, -1)) - np.dot(np.roll(u, -1), v))


def orient_ring(ring: np.ndarray, exterior: bool) -> np.ndarray:
    """Exterior counter-clockwise, holes clockwise in the y-up frame."""
    ccw = signed_area_uv(ring) > 0
    return ring if ccw == exterior else ring[::-1].copy()


def segment_rings(mask: np.ndarray, min_hole_px: float = 16.0) -> list[np.ndarray]:
    """Contours of ``mask`` (H, W) bool as pixel-centre rings: the largest outer contour, then its holes."""
    contours, hierarchy = cv2.findContours(mask.astype(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return []
    hierarchy = hierarchy[0]
    outers = [i for i, h in enumerate(hierarchy) if h[3] < 0]
    outer = max(outers, key=lambda i: cv2.contourArea(contours[i]))
    rings = [contours[outer][:, 0, :].astype(np.float64)]
    child = hierarchy[outer][2]
    while child >= 0:
        if cv2.contourArea(contours[child]) >= min_hole_px:
            rings.append(contours[child][:, 0, :].astype(np.float64))
        child = hierarchy[child][0]
    return rings


def douglas_peucker(ring: np.ndarray, d: float, max_eps_px: float | None = None) -> np.ndarray:
    """``cv2.approxPolyDP`` of a closed ring with ``eps = min(d * perimeter, max_eps_px)``; (m, 2) float."""
    contour = ring.reshape(-1, 1, 2).astype(np.float32)
    eps = d * cv2.arcLength(contour, True)
    if max_eps_px is not None:
        eps = min(eps, max_eps_px)
    return cv2.approxPolyDP(contour, eps, True)[:, 0, :].astype(np.float64)


def segment_proposals(
    segment: Segment,
    index: int,
    levels: Sequence[float] = DP_LEVELS,
    min_hole_px: float = 16.0,
    max_eps_px: float | None = None,
) -> list[RoomProposal]:
    """The DP proposals of one segment, deduplicated by vertex counts (holes too small or degenerate are
    dropped); ``max_eps_px``: the cap on eps in pixels (``MAX_EPS_M`` over the map's resolution)."""
    rings = segment_rings(segment.mask, min_hole_px)
    if not rings or len(rings[0]) < 3:
        return []
    proposals: list[RoomProposal] = []
    seen: set[tuple[int, ...]] = set()
    for d in levels:
        simplified = []
        for k, ring in enumerate(rings):
            poly = douglas_peucker(ring, d, max_eps_px)
            if len(poly) < 3 or abs(signed_area_uv(poly)) < (min_hole_px if k else 4.0):
                if k == 0:
                    break
                continue
            simplified.append(orient_ring(poly, exterior=k == 0))
        if not simplified:
            continue
        counts = tuple(len(r) for r in simplified)
        if counts in seen:
            continue
        seen.add(counts)
        proposals.append(RoomProposal(index, d, simplified))
    return proposals


def generate_proposals(
    segments: Sequence[Segment], levels: Sequence[float] = DP_LEVELS, max_eps_px: float | None = None
) -> list[list[RoomProposal]]:
    """Per segment, its list of room proposals (``max_eps_px``: see ``segment_proposals``)."""
    return [segment_proposals(seg, i, levels, max_eps_px=max_eps_px) for i, seg in enumerate(segments)]
