"""Classical room segmentation: distance maxima by dynamic, merging across wide openings, walls shared."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from services.floorplan.classical import classical_rooms
from services.floorplan.evidence import compute_evidence
from services.floorplan.segments import (
    ClassicalSegmenter,
    Segment,
    dedupe,
    dynamic_markers,
    grow_into_walls,
    merge_wide_openings,
    nearest_labelled,
)
from tests.floorplan.synthetic import draw_map, rect

MPP = 0.05


def _room_of(segments, u, v):
    hits = [k for k, seg in enumerate(segments) if seg.mask[v, u]]
    assert len(hits) == 1, (u, v, hits)
    return hits[0]


def test_a_small_room_behind_a_door_keeps_its_own_segment():
    """A 1.4 m wide closet beside a 4 m room, 0.5 m door: the closet stands 0.4 m above the door."""
    rooms = [rect(10, 10, 90, 70), rect(90, 10, 118, 70)]
    image = draw_map((80, 130), rooms, doors=[((90, 35), (90, 45))])
    evidence = compute_evidence(image, MPP)
    segments, polygons = classical_rooms(evidence)
    assert len(segments) == len(polygons) == 2
    assert _room_of(segments, 50, 40) != _room_of(segments, 104, 40)


def test_a_wide_opening_does_not_split_one_room_but_a_door_does():
    """An L-shaped room (no wall at the bend) stays one segment; the room behind a door is another."""
    l_room = np.array([[10, 10], [70, 10], [70, 40], [40, 40], [40, 90], [10, 90]], dtype=np.float64)
    side = rect(70, 10, 120, 40)
    image = draw_map((100, 130), [l_room, side], doors=[((70, 20), (70, 30))])
    segments, _ = classical_rooms(compute_evidence(image, MPP))
    assert len(segments) == 2
    assert _room_of(segments, 55, 25) == _room_of(segments, 25, 75)
    assert _room_of(segments, 95, 25) != _room_of(segments, 25, 75)


def test_dynamic_markers_one_per_room_and_none_for_clutter():
    free = np.zeros((60, 120), bool)
    free[5:55, 5:55] = True
    free[5:55, 65:115] = True
    free[28:32, 55:65] = True  # a 0.2 m door
    free[20, 20] = False  # clutter: a dent in one room
    dist = ndimage.distance_transform_edt(free) * MPP
    markers = dynamic_markers(dist, 0.3)
    assert markers.max() == 2
    assert markers[:, :55].any() and markers[:, 65:].any()


def test_merge_wide_openings_joins_regions_across_a_wide_gap_only():
    dist = np.zeros((10, 30))
    dist[:, :10], dist[:, 10:20], dist[:, 20:] = 1.0, 0.95, 1.0
    dist[:, 19] = 0.2  # narrow neck between regions 2 and 3
    labels = np.zeros((10, 30), int)
    labels[:, :10], labels[:, 10:20], labels[:, 20:] = 1, 2, 3
    merged = merge_wide_openings(labels, dist, 0.8)
    assert merged[0, 0] == merged[0, 15] != merged[0, 25]


def test_rooms_meet_on_the_wall_centre_line():
    labels = np.zeros((5, 11), int)
    labels[:, :4], labels[:, 7:] = 1, 2
    wall = np.zeros_like(labels, bool)
    wall[:, 4:7] = True
    grown = grow_into_walls(labels, wall, 3.0)
    assert (grown[:, 4] == 1).all() and (grown[:, 6] == 2).all() and (grown > 0).all()
    assert (grow_into_walls(labels, wall, 0.0) == labels).all()
    # Another labelling of the same pixels reuses their nearest-pixel transform.
    relabelled = np.where(labels > 0, 3 - labels, 0)
    shared = grow_into_walls(relabelled, wall, 3.0, nearest_labelled(labels))
    assert (shared == grow_into_walls(relabelled, wall, 3.0)).all() and (shared[:, 4] == 2).all()


def test_alternative_partitions_are_named_and_cover_the_rooms():
    rooms = [rect(10, 10, 60, 50), rect(60, 10, 110, 50)]
    image = draw_map((60, 120), rooms, doors=[((60, 25), (60, 35))])
    evidence = compute_evidence(image, MPP)
    parts = ClassicalSegmenter().partitions(evidence)
    names = ["watershed@h0.2m", "watershed@h0.3m", "watershed@h0.45m", "watershed@0.5m"]
    assert [name for name, _ in parts] == names + [f"bridged {n}" for n in names]  # the door is bridged
    assert evidence.virtual[25:36, 58:63].any()
    for _, labels in parts:
        assert labels[30, 35] > 0 and labels[30, 85] > 0 and labels[30, 35] != labels[30, 85]


def test_dedupe_keeps_the_sources_of_the_repeats() -> None:
    mask = np.zeros((40, 40), bool)
    mask[5:30, 5:30] = True
    first, repeat = Segment(mask, source="a"), Segment(mask.copy(), source="b")
    (kept,) = dedupe([first, repeat])
    assert kept is first and kept.sources == {"a", "b"}


def test_segment_area_counts_the_mask_once_in_its_box() -> None:
    mask = np.zeros((40, 50), bool)
    mask[0:3, 45:50] = True  # at the map's corner
    mask[10:20, 5:8] = True
    segment = Segment(mask)
    assert segment.bbox == (5, 0, 50, 20)
    assert segment.area == int(mask.sum()) == 45
    assert Segment(np.zeros((4, 4), bool)).area == 0
