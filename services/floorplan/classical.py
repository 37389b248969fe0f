"""Classical baseline: free space -> distance-transform watershed -> Douglas-Peucker, no learning, no search.

One marker set gives one partition of the free space (cut along the virtual walls across wall
openings, when the evidence has them) into rooms: the distance maxima of dynamic
at least ``dynamic_m`` (``segments.dynamic_markers``), or, when ``threshold_m`` is set, the parts
of the free space farther than it from any wall. Each room segment is polygonised once
(``eps = d * perimeter``). This is the reference the full method (MCTS with refinement over
several segmentations and DP levels) has to beat.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.floorplan.evidence import Evidence
from services.floorplan.proposals import MAX_EPS_M, segment_proposals
from services.floorplan.segments import ClassicalSegmenter, Segment, partition_source


@dataclass(frozen=True)
class ClassicalConfig:
    """``dynamic_m``: marker dynamic (metres); ``threshold_m``: a distance threshold instead (metres)."""

    dynamic_m: float = 0.3
    threshold_m: float | None = None
    d: float = 0.02


def partition_name(evidence: Evidence, config: ClassicalConfig = ClassicalConfig()) -> str:
    """The ``Segment.source`` of the classical partition's segments (``ClassicalSegmenter``'s naming)."""
    tag = "bridged " if evidence.bridged else ""
    return partition_source(tag, dynamic_m=config.dynamic_m, threshold_m=config.threshold_m)


def classical_rooms(evidence: Evidence, config: ClassicalConfig = ClassicalConfig()) -> tuple[list[Segment], list]:
    """Segments of one watershed partition and one DP polygon (list of pixel rings) per segment."""
    if config.threshold_m is None:
        segmenter = ClassicalSegmenter(thresholds_m=(), dynamics_m=(config.dynamic_m,), free_spaces=("bridged",))
    else:
        segmenter = ClassicalSegmenter(thresholds_m=(config.threshold_m,), dynamics_m=(), free_spaces=("bridged",))
    segments = segmenter(evidence)
    rooms: list[list[np.ndarray]] = []
    kept: list[Segment] = []
    for i, seg in enumerate(segments):
        props = segment_proposals(seg, i, levels=(config.d,), max_eps_px=MAX_EPS_M / evidence.metres_per_pixel)
        if props:
            rooms.append(props[0].rings)
            kept.append(seg)
    return kept, rooms
