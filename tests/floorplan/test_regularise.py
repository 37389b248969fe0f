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
