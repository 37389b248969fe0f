"""Hand-made scenes with known answers for the room / corner / angle metric."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from services.errors import InputError, LimitExceeded
from services.eval.angles import corner_angles
from services.eval.floorplan import (
    ROOMFORMER_FILTER,
    aggregate,
    evaluate_masks,
    evaluate_plan,
    evaluate_scene,
    fit_transform,
)
from services.eval.masks import rasterise
from services.floorplan.plan import FloorPlan, Room
from services.floorplan.transform import PixelTransform


def box(x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


# three rooms sharing walls (their masks share one pixel row, which the 5 x 5 erosion removes)
PLAN = [box(20, 20, 120, 100), box(120, 20, 220, 100), box(20, 100, 220, 200)]


def test_perfect_plan_scores_one() -> None:
    score = evaluate_scene(PLAN, PLAN)
    assert (score.correct_rooms, score.corner_hits, score.angle_hits) == (3, 12, 12)
    assert score.room_precision == score.room_recall == 1.0
    assert score.corner_precision == score.angle_recall == 1.0
    assert score.mean_iou == pytest.approx(1.0)


def test_closed_and_open_rings_score_the_same() -> None:
    closed = [np.vstack([ring, ring[:1]]) for ring in PLAN]
    assert evaluate_scene(closed, PLAN) == evaluate_scene(PLAN, PLAN)


def test_one_missing_room() -> None:
    score = evaluate_scene(PLAN[:2], PLAN)
    assert (score.room_precision, score.room_recall) == (1.0, pytest.approx(2 / 3))
    assert (score.corner_precision, score.corner_recall) == (1.0, pytest.approx(8 / 12))
    assert score.room_ious[2] == 0.0 and score.mean_iou == pytest.approx(2 / 3)


def test_one_extra_room() -> None:
    score = evaluate_scene([*PLAN, box(225, 210, 250, 250)], PLAN)
    assert (score.room_precision, score.room_recall) == (0.75, 1.0)
    assert (score.corner_precision, score.corner_recall) == (12 / 16, 1.0)


def test_overlap_disqualifies_both_predictions() -> None:
    # the third prediction has a tab reaching 20 px into the first room: both lose, the second stays
    intruder = np.array([[20, 80], [60, 80], [60, 100], [220, 100], [220, 200], [20, 200]])
    score = evaluate_scene([PLAN[0], PLAN[1], intruder], PLAN)
    assert score.correct_rooms == 1
    assert score.room_ious == pytest.approx([1.0, 1.0, score.room_ious[2]])  # matched, yet not correct
    assert score.room_ious[2] > 0.5
    assert (score.corner_hits, score.pred_vertices) == (4, 14)


def test_overlap_of_a_shared_wall_row_is_not_an_overlap() -> None:
    a, b = rasterise([PLAN[0]], (256, 256)), rasterise([PLAN[1]], (256, 256))
    assert a.intersection(b) == 81  # the shared column x = 120
    assert a.eroded(5).intersection(b.eroded(5)) == 0


@pytest.mark.parametrize(("shift", "hits"), [(9, 4), (11, 3)])
def test_corner_distance_threshold_is_10_px(shift: int, hits: int) -> None:
    gt = box(40, 40, 140, 140)
    pred = gt.copy()
    pred[2] += [shift, 0]
    score = evaluate_scene([pred], [gt])
    assert score.correct_rooms == 1
    assert score.corner_hits == hits


@pytest.mark.parametrize(("shift", "degrees", "angle_hits"), [(4, 4.01, 4), (6, 6.01, 2)])
def test_angle_threshold_is_5_degrees(shift: int, degrees: float, angle_hits: int) -> None:
    # moving (77, 77) left by `shift` tilts the right edge by atan(shift / 57): two corners change
    gt = box(20, 20, 77, 77)
    pred = gt.copy()
    pred[2, 0] -= shift
    assert np.degrees(np.arctan(shift / 57)) == pytest.approx(degrees, abs=0.01)
    score = evaluate_scene([pred], [gt])
    assert (score.corner_hits, score.angle_hits) == (4, angle_hits)


def test_reflex_corner_never_matches_a_convex_one() -> None:
    gt = box(20, 20, 100, 100)
    pred = np.array([[20, 20], [100, 20], [100, 100], [115, 100], [115, 115], [20, 115]])  # (100, 100) is reflex
    assert np.sign(corner_angles(pred)).tolist() == [1, 1, -1, 1, 1, 1]
    score = evaluate_scene([pred], [gt])
    assert score.correct_rooms == 1
    assert (score.corner_hits, score.angle_hits) == (3, 2)  # (20, 100) is 15 px from (20, 115)
    assert score.corner_precision == pytest.approx(3 / 6) and score.angle_recall == pytest.approx(2 / 4)


def test_room_with_a_hole() -> None:
    room = [box(20, 20, 120, 120), box(50, 50, 90, 90)]
    mask = rasterise(room, (256, 256))
    assert mask.area == 101 * 101 - 39 * 39  # hole boundary stays in the room, its interior does not
    assert not mask.full((256, 256))[70, 70] and mask.full((256, 256))[50, 70]
    same = evaluate_scene([room], [room])
    assert (same.correct_rooms, same.gt_vertices, same.corner_hits, same.angle_hits) == (1, 8, 8, 8)
    filled = evaluate_scene([room[0]], [room])
    assert filled.correct_rooms == 1 and filled.room_ious[0] == pytest.approx(8680 / 10201)
    assert (filled.corner_hits, filled.corner_recall) == (4, 0.5)
    only_hole = evaluate_scene([box(51, 51, 89, 89)], [room])
    assert only_hole.correct_rooms == 0


def test_shapely_polygons_are_accepted() -> None:
    room = Polygon(box(20, 20, 120, 120), [box(50, 50, 90, 90)])
    assert evaluate_scene([room], [room]).angle_hits == 8


def test_ground_truth_rooms_share_a_prediction_but_it_counts_once() -> None:
    score = evaluate_scene([PLAN[0]], [PLAN[0], PLAN[0]])
    assert (score.correct_rooms, score.room_precision, score.room_recall) == (1, 1.0, 0.5)
    assert score.room_ious == pytest.approx([1.0, 1.0])


def test_iou_has_plus_one_in_the_denominator_and_is_strict() -> None:
    gt = np.zeros((40, 40), dtype=bool)
    gt[5:15, 5:15] = True  # 100 px
    for extra, matched in ((99, False), (98, True)):
        pred = gt.copy()
        pred[20:40, :].flat[:extra] = True  # union 100 + extra: 100 / (199 + 1) = 0.5 is not > 0.5
        assert evaluate_masks([pred], [gt]).correct_rooms == int(matched)


def test_no_predictions_scores_zero() -> None:
    score = evaluate_scene([], PLAN)
    assert (score.room_precision, score.room_recall, score.corner_precision, score.angle_recall) == (0, 0, 0, 0)


def test_roomformer_filter_drops_triangles_and_small_rooms() -> None:
    triangle = np.array([[150, 210], [250, 210], [200, 250]])
    tiny = box(5, 5, 13, 13)  # 64 px²
    score = evaluate_scene([*PLAN, triangle, tiny], PLAN, **ROOMFORMER_FILTER)
    assert score.pred_rooms == 3 and score.room_precision == 1.0
    assert evaluate_scene([*PLAN, triangle, tiny], PLAN).pred_rooms == 5


def test_aggregate_averages_scenes_then_takes_f1() -> None:
    perfect, half = evaluate_scene(PLAN, PLAN), evaluate_scene(PLAN[:1], PLAN[:2])
    report = aggregate([perfect, half])
    assert report.room.precision == 1.0 and report.room.recall == pytest.approx(0.75)
    assert report.room.f1 == pytest.approx(2 * 0.75 / 1.75)
    assert report.totals["gt_rooms"] == 5 and report.totals["corner_hits"] == 16
    assert report.mean_iou == pytest.approx((1.0 + 0.5) / 2)


def test_plans_in_metres_through_a_transform() -> None:
    transform = PixelTransform(origin_x=-1.0, origin_y=12.0, metres_per_pixel=0.05, width=256, height=256)
    gt = FloorPlan([Room(Polygon(transform.to_metres(ring.astype(float)))) for ring in PLAN])
    gt.metadata["transform"] = transform.to_dict()
    pred = FloorPlan(gt.rooms[:2])
    score = evaluate_plan(pred, gt)
    assert (score.correct_rooms, score.gt_rooms, score.corner_hits) == (2, 3, 8)
    fitted = fit_transform(gt)
    assert (fitted.width, fitted.height) == (256, 256)
    corners = fitted.to_pixels(np.array([room.polygon.bounds for room in gt.rooms]).reshape(-1, 2))
    assert corners.min() > 10 and corners.max() < 245  # the plan sits inside with a margin
    assert evaluate_plan(gt, FloorPlan(gt.rooms)).angle_hits == 12  # no stored transform: fitted frame


@pytest.mark.parametrize(
    "bad",
    [[np.array([[0, 0], [10, 0]])], [np.array([[0, 0], [10, np.nan], [0, 10]])], [np.zeros((4, 3))], [[[0, 0], [1]]]],
)
def test_bad_polygons_are_input_errors(bad: list) -> None:
    with pytest.raises(InputError):
        evaluate_scene(bad, PLAN)


def test_empty_ground_truth_is_an_input_error() -> None:
    with pytest.raises(InputError, match="no rooms"):
        evaluate_scene(PLAN, [])


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.integers(8, 40), min_size=1, max_size=5),
    st.lists(st.integers(8, 40), min_size=1, max_size=4),
    st.randoms(use_true_random=False),
)
def test_any_grid_plan_scores_one_against_itself_in_any_order(widths, heights, rng) -> None:
    xs, ys = np.cumsum([10, *widths]), np.cumsum([10, *heights])
    rooms = [box(x0, y0, x1, y1) for x0, x1 in pairwise(xs) for y0, y1 in pairwise(ys)]
    shuffled = rooms[:]
    rng.shuffle(shuffled)
    score = evaluate_scene(shuffled, rooms)
    assert score.room_precision == score.room_recall == 1.0
    assert score.corner_hits == score.angle_hits == score.gt_vertices == 4 * len(rooms)


def test_limits_are_explicit() -> None:
    with pytest.raises(LimitExceeded, match="frame exceeds"):
        evaluate_scene(PLAN, PLAN, size=(100_000, 100_000))
    with pytest.raises(LimitExceeded, match="rooms in one scene"):
        evaluate_scene([box(0, 0, 5, 5)] * 2_001, PLAN)
    with pytest.raises(InputError, match="at least 1 x 1"):
        evaluate_scene(PLAN, PLAN, size=(0, 256))
