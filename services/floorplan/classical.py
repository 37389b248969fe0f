"""Classical baseline: free space -> distance-transform watershed -> Douglas-Peucker, no learning, no search.

One watershed threshold (``threshold_m``) gives one partition of the free space into rooms; each
room segment is polygonised once (``eps = d * perimeter``). This is the reference the full method
(MCTS with refinement over several segmentations and DP levels) has to beat.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.floorplan.evidence import Evidence
from services.floorplan.proposals import segment_proposals
from services.floorplan.segments import ClassicalSegmenter, Segment


@dataclass(frozen=True)
class ClassicalConfig:
    threshold_m: float = 0.5
    d: float = 0.02


def classical_rooms(evidence: Evidence, config: ClassicalConfig = ClassicalConfig()) -> tuple[list[Segment], list]:
    """Segments of one watershed partition and one DP polygon (list of pixel rings) per segment."""
    segmenter = ClassicalSegmenter(thresholds_m=(config.threshold_m,))
    segments = segmenter(evidence)
    rooms: list[list[np.ndarray]] = []
    kept: list[Segment] = []
    for i, seg in enumerate(segments):
        props = segment_proposals(seg, i, levels=(config.d,))
        if props:
            rooms.append(props[0].rings)
            kept.append(seg)
    return kept, rooms
