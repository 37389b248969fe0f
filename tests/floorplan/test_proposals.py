"""Segments and Douglas-Peucker proposals on synthetic masks and maps."""

from __future__ import annotations

import cv2
import numpy as np

from services.floorplan.evidence import compute_evidence
from services.floorplan.proposals import DP_LEVELS, segment_proposals, signed_area_uv
from services.floorplan.segments import ClassicalSegmenter, Segment, merge_overlapping
from tests.floorplan.synthetic import L_SHAPE, draw_map, rect


def _mask(shape, *polygons, holes=()):
    mask = np.zeros(shape, np.uint8)
    for p in polygons:
        cv2.fillPoly(mask, [np.round(p).astype(np.int32)], 1)
    for h in holes:
        cv2.fillPoly(mask, [np.round(h).astype(np.int32)], 0)
    return mask.astype(bool)


def test_l_shaped_segment_gives_six_vertex_proposal_and_dedups_levels():
    seg = Segment(_mask((80, 80), L_SHAPE))
    props = segment_proposals(seg, 0)
    counts = [p.vertex_counts for p in props]
    assert len(set(counts)) == len(counts), "proposals with the same vertex count must be deduplicated"
    assert [p.d for p in props] == sorted((p.d for p in props), reverse=True)
    assert {p.d for p in props} <= set(DP_LEVELS)
    # A clean L-shape: every DP level finds its 6 corners, so only the first (coarsest) survives.
    assert counts == [(6,)]
    ring = props[0].rings[0]
    for corner in L_SHAPE:
        assert np.min(np.linalg.norm(ring - corner, axis=1)) <= 1.5
    assert signed_area_uv(ring) > 0, "exteriors are counter-clockwise in the y-up frame"


def test_noisy_segment_gives_several_levels():
    rng = np.random.default_rng(0)
    outline = np.array([[10, 10], [90, 10], [90, 60], [50, 60], [50, 90], [10, 90]], float)
    ends = np.roll(outline, -1, 0)
    dense = np.concatenate([np.linspace(a, b, 30, endpoint=False) for a, b in zip(outline, ends, strict=True)])
    dense += rng.normal(0, 1.2, dense.shape)
    seg = Segment(_mask((100, 100), dense))
    props = segment_proposals(seg, 3)
    assert len(props) >= 2
    assert all(p.segment == 3 for p in props)
    counts = [sum(p.vertex_counts) for p in props]
    assert counts == sorted(counts), "finer DP levels give more vertices"


def test_segment_with_hole_gives_proposals_with_holes():
    outer = rect(10, 10, 90, 90)
    hole = rect(35, 35, 65, 65)
    seg = Segment(_mask((100, 100), outer, holes=[hole]))
    props = segment_proposals(seg, 0)
    assert props and all(len(p.rings) == 2 for p in props)
    exterior, inner = props[0].rings
    assert len(exterior) == 4 and len(inner) == 4
    assert signed_area_uv(exterior) > 0 > signed_area_uv(inner), "holes are clockwise in the y-up frame"


def test_classical_segmenter_separates_rooms_at_doors_and_offers_alternatives():
    rooms = [rect(10, 10, 60, 50), rect(60, 10, 110, 50), rect(10, 50, 110, 80)]
    image = draw_map((96, 128), rooms, doors=[((35, 50), (45, 50)), ((85, 50), (95, 50))])
    segments = ClassicalSegmenter()(compute_evidence(image, 0.05))
    areas = sorted(s.area for s in segments)
    # The three rooms (about 45x37, 45x37, 95x27 free pixels) are among the segments ...
    for room in rooms:
        target = _mask((96, 128), room)
        assert max((s.mask & target).sum() / (s.mask | target).sum() for s in segments) > 0.8
    # ... and so is at least one under-segmented alternative covering several rooms.
    assert areas[-1] > 1.5 * max(areas[:3])


def test_merge_adds_union_of_overlapping_segments_and_keeps_originals():
    a = Segment(_mask((60, 60), rect(5, 5, 35, 35)))
    b = Segment(_mask((60, 60), rect(25, 5, 55, 35)))
    c = Segment(_mask((60, 60), rect(5, 45, 20, 55)))
    merged = merge_overlapping([a, b, c])
    assert len(merged) == 4
    assert merged[0] is a and merged[1] is b and merged[2] is c
    assert (merged[3].mask == (a.mask | b.mask)).all()
