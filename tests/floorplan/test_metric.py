"""ClassicalMetric's shape checks on the segments the pipeline feeds it."""

from __future__ import annotations

from dataclasses import fields, replace

import cv2
import numpy as np
import pytest
import torch

from services.floorplan.evidence import compute_evidence
from services.floorplan.metric import (
    ClassicalMetric,
    between_floor,
    face_evidence,
    one_lobe,
    room_side,
    seen_ratios,
    soft_edges,
)
from services.floorplan.segments import ClassicalSegmenter
from tests.floorplan.synthetic import WALL, draw_map, rect


@pytest.fixture(scope="module")
def stub_scene():
    """Two 3.4 x 4.9 m rooms split by a wall stub that leaves a 2 m opening (bridged by a virtual wall)."""
    image = draw_map((120, 160), [rect(10, 10, 150, 110)], wall_px=6)
    cv2.line(image, (80, 110), (80, 50), WALL, 6)
    evidence = compute_evidence(image, 0.05)
    assert evidence.bridged
    segments = ClassicalSegmenter()(evidence)
    return evidence, segments


def _inner_walls(metric: ClassicalMetric, mask: np.ndarray) -> float:
    h, w = mask.shape
    return metric.shape_penalties(torch.tensor(mask.astype(np.float32)), (0, 0, w, h))[1]


def test_rooms_on_either_side_of_a_bridged_opening_have_no_inner_walls(stub_scene):
    evidence, segments = stub_scene
    metric = ClassicalMetric(evidence)
    left = [s for s in segments if s.mask[60, 40] and not s.mask[60, 120]]
    right = [s for s in segments if s.mask[60, 120] and not s.mask[60, 40]]
    merged = [s for s in segments if s.mask[60, 40] and s.mask[60, 120]]
    assert left and right and merged
    # The virtual wall lies on the stub's face, the segments meet on its centre line: no penalty.
    assert max(_inner_walls(metric, s.mask) for s in left + right) < 0.03
    # The room drawn across the stub and the opening keeps its penalty.
    assert min(_inner_walls(metric, s.mask) for s in merged) > 0.2


def test_a_virtual_wall_deep_inside_a_room_is_penalised(stub_scene):
    evidence, _ = stub_scene
    metric = ClassicalMetric(evidence)
    across_opening = np.zeros(evidence.shape, bool)
    across_opening[12:50, 12:149] = True  # the strip above the stub: only the virtual wall crosses it
    assert _inner_walls(metric, across_opening) > 0.05


def test_only_a_wall_that_parts_the_room_is_an_inner_wall():
    """An outline 0.25 m off into the room's own thick wall takes in a band of that wall along a whole side,
    with floor on one side only: no inner wall. Drawn across the wall between two rooms it is one."""
    image = draw_map((100, 170), [rect(10, 10, 85, 90), rect(85, 10, 160, 90)], wall_px=8)
    evidence = compute_evidence(image, 0.05)
    metric = ClassicalMetric(evidence)
    assert evidence.wall[50, 81:90].all() and evidence.interior[50, 15:81].all() and evidence.interior[50, 90]
    left = np.zeros(evidence.shape, bool)
    left[15:86, 15:81] = True  # the left room up to its walls' faces
    off = left.copy()
    off[15:86, 81:86] = True  # ... its right side 5 px into the middle wall
    across = left.copy()
    across[15:86, 81:130] = True  # ... and on across the middle wall into the right room
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    assert (cv2.erode(off.astype(np.uint8), disc) * metric._real_np).sum() > 150  # wall pixels inside it
    assert _inner_walls(metric, left) == 0.0
    assert _inner_walls(metric, off) == 0.0
    assert _inner_walls(metric, across) > 0.2
    thick = replace(metric, inner_sides_m=0.1)  # a 0.45 m wall has floor 0.1 m away on one side at most
    assert _inner_walls(thick, across) < 0.05


def _whole_window_penalties(metric: ClassicalMetric, labels: np.ndarray, window: tuple) -> tuple[float, float]:
    """The shape checks with every erosion on the whole window (the definition ``shape_penalties`` crops)."""
    u0, v0, u1, v1 = window
    real, virtual = metric._real_np[v0:v1, u0:u1], metric._virtual_np[v0:v1, u0:u1]
    floor = metric.evidence.interior[v0:v1, u0:u1].astype(np.uint8)
    mpp = metric.evidence.metres_per_pixel
    disc = lambda r: cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))  # noqa: E731
    r_in = max(2, int(round(metric.inner_m / mpp)))
    neck = disc(max(1, int(round(metric.neck_m / 2 / mpp))))
    inner, inner_virtual = disc(r_in), disc(max(r_in, int(round(metric.virtual_inner_m / mpp))))
    count = int(labels.max())
    if count == 0:
        return 0.0, 0.0
    necked = walls = 0.0
    for k in range(1, count + 1):
        mask = (labels == k).astype(np.uint8)
        if not mask.any():
            continue
        core = cv2.erode(mask, inner)
        parted = between_floor(core * floor, max(1, int(round(metric.inner_sides_m / mpp))))
        inside = int((core * real * parted).sum())
        inside += int((cv2.erode(mask, inner_virtual) * virtual).sum())
        outline = int(mask.sum()) - int(cv2.erode(mask, np.ones((3, 3), np.uint8)).sum())
        walls += min(1.0, inside / max(outline, 1))
        if mask.sum() >= 2 * metric.lobe_m2 / mpp**2:
            _, _, stats, _ = cv2.connectedComponentsWithStats(cv2.erode(mask, neck), connectivity=4)
            necked += float(int((stats[1:, cv2.CC_STAT_AREA] >= metric.lobe_m2 / mpp**2).sum()) > 1)
    return necked / count, walls / count


def test_shape_penalties_on_room_boxes_equal_whole_window_erosions(stub_scene):
    evidence, segments = stub_scene
    metric = ClassicalMetric(evidence)
    rng = np.random.default_rng(0)
    h, w = evidence.shape
    plans = [np.zeros((h, w), np.int32) for _ in range(6)]
    for labels in plans:
        for k, segment in enumerate(rng.permutation(len(segments))[:3], start=1):
            labels[segments[segment].mask & (labels == 0)] = k
        labels[rng.integers(0, h) :, : rng.integers(1, w)] *= rng.integers(0, 2)  # rooms cut at the window's edge
        if rng.random() < 0.5:
            labels[labels == 1] = 0  # an index with no room
    plans.append(np.where(np.add.outer(np.arange(h), np.arange(w)) % 37 < 20, 1, 2).astype(np.int32))  # necked
    for labels in plans:
        for window in [(0, 0, w, h), (30, 20, w - 5, h - 10)]:
            u0, v0, u1, v1 = window
            crop = labels[v0:v1, u0:u1]
            got = metric.shape_penalties(torch.tensor(crop, dtype=torch.float32), window)
            assert got == pytest.approx(_whole_window_penalties(metric, crop, window), abs=1e-12)


def _lobes(mask: np.ndarray, kernel_px: int, min_px: int = 1) -> int:
    eroded = cv2.erode(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kernel_px, kernel_px)))
    _, _, stats, _ = cv2.connectedComponentsWithStats(eroded, connectivity=4)
    return int((stats[1:, cv2.CC_STAT_AREA] >= min_px).sum())


def test_one_lobe_skips_convex_rooms_only():
    room = np.zeros((120, 160), np.uint8)
    cv2.fillPoly(room, [np.array([[10, 12], [150, 8], [146, 110], [14, 104]])], 1)
    assert one_lobe(room, 27) and _lobes(room, 27) == 1
    strays = room.copy()
    cv2.line(strays, (0, 116), (159, 116), 1, 1)  # F passing this room's index along another room's border
    assert one_lobe(strays, 27)
    blob = room.copy()
    cv2.rectangle(blob, (0, 0), (3, 100), 1, -1)
    assert one_lobe(blob, 27)  # 4 px wide: the erosion removes it
    wide = np.zeros((120, 200), np.uint8)
    wide[:, :160] = room
    wide[20:60, 165:200] = 1
    assert not one_lobe(wide, 27) and _lobes(wide, 27) == 2
    dumbbell = np.zeros((80, 200), np.uint8)
    dumbbell[10:70, 10:90] = dumbbell[10:70, 110:190] = dumbbell[35:50, 90:110] = 1
    assert not one_lobe(dumbbell, 27) and _lobes(dumbbell, 27) == 2
    holed = room.copy()
    holed[40:80, 50:110] = 0
    assert not one_lobe(holed, 27)


def test_one_lobe_is_never_wrong_on_random_polygons():
    rng = np.random.default_rng(5)
    skipped = 0
    for _ in range(300):
        n = int(rng.integers(3, 12))
        angles = np.sort(rng.uniform(0, 2 * np.pi, n))
        radii = rng.uniform(15, 60, n) if rng.random() < 0.5 else np.full(n, rng.uniform(15, 60))
        points = np.round(np.array([64, 64]) + radii[:, None] * np.stack([np.cos(angles), np.sin(angles)], 1))
        mask = np.zeros((128, 128), np.uint8)
        cv2.fillPoly(mask, [points.astype(np.int32)], 1)
        if one_lobe(mask, 27):
            skipped += 1
            assert _lobes(mask, 27, min_px=20) <= 1  # the neck test counts lobes of 0.5 m2, 139 px at 0.06 m/px
    assert skipped >= 100  # the convex ones (about half) are skipped


def test_a_room_runs_up_to_its_wall_face():
    """The region term is best for the outline through the first wall pixel off the floor (where the scan's wall
    points lie), below it for the outline on the floor's edge or across the whole wall."""
    evidence = compute_evidence(draw_map((80, 100), [rect(10, 10, 90, 70)], wall_px=5), 0.05)
    floor = evidence.interior
    face = room_side(floor, evidence.wall, 1)
    across = room_side(floor, evidence.wall, 4)
    assert (face & ~floor).any() and (across & ~face).any() and not (face & ~floor & ~evidence.wall).any()

    def region(metric: ClassicalMetric, mask: np.ndarray) -> float:
        return float(metric.region(torch.tensor(mask, dtype=torch.float32), (0, 0, 100, 80)))

    metric = ClassicalMetric(evidence)
    assert region(metric, face) == pytest.approx(1.0)
    assert region(metric, face) > region(metric, floor) + 0.01
    assert region(metric, face) > region(metric, across) + 0.05
    plain = ClassicalMetric(evidence, face_px=0)
    assert region(plain, floor) == pytest.approx(1.0) and region(plain, face) < 1.0
    # An occupancy map draws the wall itself: its rooms end on the free cells.
    image = draw_map((80, 100), [rect(10, 10, 90, 70)], wall_px=5)
    occupancy = compute_evidence(image, 0.05, known_free=image < 0.5)
    assert not occupancy.faces
    assert region(ClassicalMetric(occupancy), occupancy.interior) == pytest.approx(1.0)


def test_seen_ratios_compare_rooms_with_the_scan_as_a_whole():
    """A room scanned as sparsely as the others scores about 1 at any sampling density; one with no floor point
    scores 0; without floor evidence every room scores 1. Rooms are (u, v) rings on a (rows = v, cols = u) map."""
    rooms = [[rect(10, 10, 60, 60)], [rect(70, 10, 120, 60)], [rect(130, 10, 150, 60)]]
    for step in (1, 3, 7):
        seen = np.zeros((80, 160), bool)
        seen[::step, :125:step] = True  # the first two rooms sampled alike, the third never
        ratios = seen_ratios(rooms, seen)
        assert ratios[0] == pytest.approx(ratios[1], rel=0.15) and 0.8 < ratios[0] < 2.0
        assert ratios[2] == 0.0
    seen = np.zeros((80, 160), bool)
    seen[:, 100:] = True  # columns (u) from 100 on: the second room's right part and the third room
    first, second, third = seen_ratios(rooms, seen)
    # Filled outlines eroded by one pixel: 49 x 49, 49 x 49 (20 columns seen) and 19 x 49 pixels (all seen).
    reference = (20 * 49 + 19 * 49) / (2 * 49 * 49 + 19 * 49)
    assert first == 0.0
    assert second == pytest.approx(20 / 49 / reference)
    assert third == pytest.approx(1 / reference)
    assert seen_ratios(rooms, None) == [1.0, 1.0, 1.0]
    assert seen_ratios(rooms, np.zeros((80, 160), bool)) == [1.0, 1.0, 1.0]


def test_a_thin_wall_between_two_rooms_stays_wall():
    """Where floor lies on both sides of a one-pixel wall, no room owns it: a room across it still pays."""
    interior = np.ones((20, 40), bool)
    wall = np.zeros((20, 40), bool)
    for column, width in ((10, 1), (25, 3)):
        wall[:, column : column + width] = True
    interior &= ~wall
    side = room_side(interior, wall, 1)
    assert not side[:, 10].any()  # the one-pixel wall
    assert side[:, 25].all() and not side[:, 26].any() and side[:, 27].all()  # two faces and the core


def test_outlines_read_the_wall_evidence_where_they_lie():
    """Mirroring or transposing the map and the plan together leaves the boundary term and the room scores as they
    were: each soft outline reads the wall evidence between the two pixels it parts. (Reading the pixel to its
    left or above instead pulled every room's right and bottom edges half a pixel outward in refinement.)"""
    h, w = 80, 100
    evidence = compute_evidence(draw_map((h, w), [rect(10, 10, 55, 70), rect(55, 10, 90, 70)], wall_px=3), 0.05)
    index = torch.zeros(h, w)
    index[12:68, 12:54] = 1.0
    index[68, 12:54] = 0.6  # sub-pixel edges, as the soft rasteriser draws them
    index[12:68, 54] = 0.3
    index[12:68, 56:88] = 2.0
    index[12:68, 88] = 1.2
    rooms = [[rect(12, 12, 54, 68)], [rect(56, 12, 88, 68)]]

    def scored(image_turn, ring_turn) -> tuple[float, list[float]]:
        arrays = {
            f.name: np.ascontiguousarray(image_turn(torch.as_tensor(getattr(evidence, f.name).copy())).numpy())
            for f in fields(evidence)
            if isinstance(getattr(evidence, f.name), np.ndarray)
        }
        metric = ClassicalMetric(replace(evidence, **arrays))
        image = image_turn(index)
        window = (0, 0, image.shape[1], image.shape[0])
        boundary = float(metric.boundary(soft_edges(image), window))
        return boundary, metric.room_scores([[ring_turn(ring) for ring in room] for room in rooms])

    boundary, scores = scored(lambda t: t, lambda r: r)
    assert 0.05 < boundary < 0.95
    turns = {
        "mirror u": (lambda t: t.flip(-1), lambda r: np.c_[w - 1 - r[:, 0], r[:, 1]]),
        "mirror v": (lambda t: t.flip(-2), lambda r: np.c_[r[:, 0], h - 1 - r[:, 1]]),
        "transpose": (lambda t: t.transpose(-1, -2), lambda r: r[:, ::-1].copy()),
    }
    for name, (image_turn, ring_turn) in turns.items():
        other, other_scores = scored(image_turn, ring_turn)
        assert other == pytest.approx(boundary, rel=1e-5), name
        assert other_scores == pytest.approx(scores, rel=1e-5), name


def test_face_evidence_peaks_on_the_faces_of_a_shared_wall():
    """A wall 5 pixels or more thick between two rooms (10 cm at 2 cm a pixel): the evidence reads 1 on each
    face and under a half in the wall's core; a virtual wall reads its weight."""
    evidence = compute_evidence(draw_map((60, 80), [rect(5, 5, 40, 55), rect(40, 5, 75, 55)], wall_px=5), 0.05)
    row = np.nonzero(evidence.wall[30, 30:50])[0] + 30
    assert len(row) >= 5
    left, right = row.min(), row.max()
    faces = face_evidence(evidence, blur_px=1.0, virtual_weight=0.5)
    assert faces[30, left] == pytest.approx(1.0, abs=0.05) and faces[30, right] == pytest.approx(1.0, abs=0.05)
    assert faces[30, (left + right) // 2] < 0.5
    virtual = np.zeros_like(evidence.wall)
    virtual[20:40, 20] = True
    bridged = face_evidence(replace(evidence, virtual=virtual), blur_px=1.0, virtual_weight=0.5)
    assert bridged[30, 20] == pytest.approx(0.5, abs=0.02)
