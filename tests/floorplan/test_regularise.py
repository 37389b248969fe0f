"""Post-processing: room edges snapped to the dominant wall directions, slanted edges to their walls,
corners cut by thick walls restored."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from services.floorplan.regularise import regularise_ring, regularise_rings, wall_direction


def _turns_deg(ring: np.ndarray) -> np.ndarray:
    a = ring - np.roll(ring, 1, axis=0)
    b = np.roll(ring, -1, axis=0) - ring
    return np.degrees(np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], (a * b).sum(1)))


def test_near_manhattan_l_shape_gets_exact_right_angles() -> None:
    ring = np.array([[0, 0], [100, 1.5], [101, 50], [60, 51], [59.5, 80], [-1, 79]], float)
    out = regularise_ring(ring, theta=0.0)
    assert len(out) == 6
    np.testing.assert_allclose(np.abs(_turns_deg(out)), 90.0, atol=1e-6)
    assert np.abs(out - ring).max() < 2.0  # corners move by a pixel or two, not more


def test_rotated_plan_snaps_to_its_own_directions_and_keeps_slanted_walls() -> None:
    theta = math.radians(20.0)
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    # A right-angled room with one wall cut at 45 degrees to the others, then rotated by 20 degrees.
    ring = np.array([[0, 0], [80, 1], [80.5, 40], [50, 70], [0.5, 70]], float) @ rot.T
    out = regularise_ring(ring, theta=theta)
    turns = np.sort(np.abs(_turns_deg(out)))
    np.testing.assert_allclose(turns, [45, 45, 90, 90, 90], atol=0.5)


def test_small_offset_steps_merge_into_one_wall() -> None:
    ring = np.array([[0, 0], [50, 0.5], [100, 1.0], [100, 50], [0, 50]], float)
    assert len(regularise_ring(ring, theta=0.0)) == 4


def test_room_is_kept_when_snapping_would_change_it_much() -> None:
    # A thin sliver whose snapped edges collapse it: the original comes back untouched.
    ring = np.array([[0, 0], [100, 3], [0, 5]], float)
    assert regularise_rings([ring], theta=0.0)[0] is ring


def test_slanted_edge_takes_the_direction_of_its_wall() -> None:
    wall = np.zeros((120, 120), np.uint8)
    cv2.line(wall, (10, 100), (100, 40), 1, 3)  # a wall at atan(60 / 90) = 33.7 degrees
    a, b = np.array([12.0, 97.0]), np.array([98.0, 43.5])  # an edge along it, 1.6 degrees off
    direction = wall_direction(a, b, wall > 0)
    assert direction is not None
    assert math.degrees(math.atan2(-direction[1], direction[0])) == pytest.approx(33.69, abs=0.5)
    assert wall_direction(a, b, np.zeros_like(wall, bool)) is None  # no wall under it: no change


def test_a_one_pixel_diagonal_wall_covers_the_edge_along_it() -> None:
    # A digital line at 45 degrees has a pixel every 1.41 px of its length: it still covers the whole edge.
    wall = np.zeros((60, 60), bool)
    wall[np.arange(10, 50), np.arange(10, 50)] = True
    a, b = np.array([10.0, 10.0]), np.array([49.0, 49.0])
    assert wall_direction(a, b, wall, band_px=2.0, min_support=0.8) is not None
    wall[25:35] = False  # a quarter of it missing
    assert wall_direction(a, b, wall, band_px=2.0, min_support=0.8) is None


def test_corner_cut_off_by_a_thick_wall_comes_back() -> None:
    # A 40-degree wedge whose tip is cut by a 6 px edge: the two long edges meet again.
    tip = np.array([100.0, 50.0])
    left = tip + 90 * np.array([-math.cos(math.radians(20)), -math.sin(math.radians(20))])
    right = tip + 90 * np.array([-math.cos(math.radians(20)), math.sin(math.radians(20))])
    cut = [tip + 9 * (left - tip) / 90, tip + 9 * (right - tip) / 90]
    ring = np.array([left, cut[0], cut[1], right], float)
    out = regularise_ring(ring, theta=0.0, chamfer_px=8.0)
    assert len(out) == 3
    assert np.min(np.linalg.norm(out - tip, axis=1)) < 1e-6
    assert len(regularise_ring(ring, theta=0.0)) == 4  # off by default
    step = np.array([[0, 0], [100, 0], [100, 40], [60, 40], [60, 46], [0, 46]], float)
    assert len(regularise_ring(step, theta=0.0, chamfer_px=8.0)) == 6  # a step between parallel walls stays


def test_the_pipeline_default_squares_a_jog_drawn_as_a_slanted_short_edge() -> None:
    """Douglas-Peucker on a staircase contour draws a small jog's step 15 degrees off; the pipeline's default
    tolerance squares it (8 degrees, the earlier default, left a 75 / 105 degree pair of corners)."""
    from services.floorplan.pipeline import FloorplanOptions

    step = math.tan(math.radians(15.0)) * 12  # the jog's 12 px step, drawn 15 degrees off the vertical
    ring = np.array([[0, 0], [100, 0], [100, 40], [60, 40], [60 - step, 52], [0, 52]], float)
    squared = regularise_ring(ring, theta=0.0, tolerance_deg=FloorplanOptions().regularise_deg)
    np.testing.assert_allclose(np.abs(_turns_deg(squared)), 90.0, atol=1e-6)
    kept = regularise_ring(ring, theta=0.0, tolerance_deg=8.0)
    assert np.abs(np.abs(_turns_deg(kept)) - 90.0).max() > 10.0


# A 100 x 60 px room whose top-right corner the contour cut diagonally (20 px legs: furniture in the corner).
CUT_CORNER = np.array([[0, 0], [80, 0], [100, 20], [100, 60], [0, 60]], float)
NO_WALLS = np.zeros((80, 120), bool)


def test_unsupported_diagonal_across_a_corner_is_squared_off() -> None:
    out = regularise_ring(CUT_CORNER, theta=0.0, wall=NO_WALLS, slant_px=40.0)
    assert len(out) == 4
    np.testing.assert_allclose(np.abs(_turns_deg(out)), 90.0, atol=1e-6)
    assert np.min(np.linalg.norm(out - [100.0, 0.0], axis=1)) < 1e-6  # the corner it cut is back


def test_diagonal_on_a_wall_along_a_slanted_direction_or_long_stays() -> None:
    wall = NO_WALLS.copy()
    wall[np.arange(1, 20), np.arange(81, 100)] = True  # a wall under the diagonal
    assert len(regularise_ring(CUT_CORNER, theta=0.0, wall=wall, slant_px=40.0)) == 5
    # No wall under it, but the scene has walls at 45 degrees: a slanted wall the scan missed.
    assert len(regularise_ring(CUT_CORNER, theta=0.0, wall=NO_WALLS, slant_px=40.0, slanted=[math.pi / 4])) == 5
    assert len(regularise_ring(CUT_CORNER, theta=0.0, wall=NO_WALLS, slant_px=20.0)) == 5  # 28 px: too long
    assert len(regularise_ring(CUT_CORNER, theta=0.0, slant_px=40.0)) == 5  # without wall evidence: off


def test_unsupported_slanted_step_between_parallel_walls_becomes_a_right_angled_step() -> None:
    # The wall steps down by 12 px at u = 60; the contour drew the step 40 degrees off the vertical.
    ring = np.array([[0, 0], [100, 0], [100, 40], [65, 40], [55, 52], [0, 52]], float)
    out = regularise_ring(ring, theta=0.0, tolerance_deg=20.0, wall=NO_WALLS, slant_px=40.0)
    assert len(out) == 6
    np.testing.assert_allclose(np.abs(_turns_deg(out)), 90.0, atol=1e-6)
    step = out[np.isclose(out[:, 0], 60.0)]  # the step's connector passes through the slanted edge's middle
    assert sorted(step[:, 1].tolist()) == pytest.approx([40.0, 52.0])
    # Two parallel walls within merge_px: the slanted piece between them goes and they become one.
    shallow = np.array([[0, 0], [100, 0], [100, 40], [65, 40], [58, 41.5], [0, 41.5]], float)
    assert len(regularise_ring(shallow, theta=0.0, tolerance_deg=5.0, wall=NO_WALLS, slant_px=40.0)) == 4
