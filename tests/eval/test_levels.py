"""Multi-storey plans are scored level by level: rooms match only rooms of their own level."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from shapely.geometry import box

from services.eval.floorplan import evaluate_plan
from services.floorplan.plan import FloorPlan, Room
from services.floorplan.transform import PixelTransform
from services.sim.scan import ScanSpec
from services.sim.scene import generate_scene

# Level 0: two 4 x 4 m rooms side by side; level 1: one 8 x 4 m room right above them.
ROOMS = [(box(0, 0, 4, 4), 0), (box(4.2, 0, 8.2, 4), 0), (box(0, 0, 8.2, 4), 1)]


def plan(levels: list[int | None]) -> FloorPlan:
    return FloorPlan([Room(polygon, level=level) for (polygon, _), level in zip(ROOMS, levels, strict=True)])


TRUTH = plan([0, 0, 1])


def test_stacked_rooms_match_within_their_level() -> None:
    score = evaluate_plan(plan([0, 0, 1]), TRUTH)
    assert (score.gt_rooms, score.pred_rooms, score.correct_rooms) == (3, 3, 3)
    assert (score.gt_vertices, score.pred_vertices, score.corner_hits, score.angle_hits) == (12, 12, 12, 12)
    assert score.room_ious == pytest.approx([1.0, 1.0, 1.0], abs=0.02)
    assert {k: (s.gt_rooms, s.correct_rooms) for k, s in score.levels.items()} == {0: (2, 2), 1: (1, 1)}
    # Scored as one storey, the big room overlaps both small ones: no prediction is clean.
    flat = evaluate_plan(plan([None, None, None]), plan([None, None, None]))
    assert flat.correct_rooms == 0 and not flat.levels


def test_rooms_on_the_wrong_level_do_not_count() -> None:
    score = evaluate_plan(plan([1, 1, 0]), TRUTH)
    assert (score.gt_rooms, score.pred_rooms, score.correct_rooms, score.corner_hits) == (3, 3, 0, 0)
    assert score.room_ious == [0.0, 0.0, 0.0]


def test_a_level_without_truth_adds_false_rooms_and_an_unlevelled_plan_is_level_0() -> None:
    extra = plan([0, 0, 1])
    extra.rooms.append(Room(box(0, 0, 3, 3), level=2))
    score = evaluate_plan(extra, TRUTH)
    assert (score.gt_rooms, score.pred_rooms, score.correct_rooms) == (3, 4, 3)
    assert (score.levels[2].gt_rooms, score.levels[2].pred_rooms, score.levels[2].pred_vertices) == (0, 1, 4)
    ground_floor = FloorPlan([Room(polygon) for polygon, level in ROOMS if level == 0])
    score = evaluate_plan(ground_floor, TRUTH)
    assert (score.gt_rooms, score.pred_rooms, score.correct_rooms) == (3, 2, 2)
    assert score.room_ious == pytest.approx([1.0, 1.0, 0.0], abs=0.02)


def test_each_level_is_scored_in_its_stored_frame() -> None:
    truth = copy.deepcopy(TRUTH)
    coarse = PixelTransform(-1.0, 5.0, 0.5, 24, 14)  # 0.5 m/px: the 8.2 x 4 m room is about 130 px²
    truth.metadata["levels"] = [{"level": 1, "transform": coarse.to_dict()}]
    score = evaluate_plan(plan([0, 0, 1]), truth, min_area=200.0)
    assert score.levels[0].pred_rooms == 2 and score.levels[1].pred_rooms == 0


def test_simulated_two_storey_truth_scores_itself_perfectly_only_per_level() -> None:
    scene = generate_scene("two-storey", 0, 0, scan=ScanSpec(points=(5_000, 5_000)))
    truth = scene.plan
    levels = [room.level for room in truth.rooms]
    assert sorted(set(levels)) == [0, 1]
    score = evaluate_plan(truth, truth)
    assert score.correct_rooms == score.gt_rooms == len(truth.rooms)
    assert {k: s.gt_rooms for k, s in score.levels.items()} == {k: levels.count(k) for k in (0, 1)}
    assert np.allclose(score.room_ious, 1.0, atol=0.05)
    unlevelled = FloorPlan([Room(r.polygon) for r in truth.rooms], metadata=truth.metadata)
    assert evaluate_plan(unlevelled, unlevelled).correct_rooms == 0  # storeys share one footprint


def test_eval_files_score_geojson_storeys_level_by_level(tmp_path) -> None:
    from services.eval.inputs import evaluate_files
    from services.io.geojson import write_plan

    write_plan(TRUTH, tmp_path / "gt.geojson")
    write_plan(plan([0, 0, 1]), tmp_path / "right.geojson")
    write_plan(plan([1, 1, 0]), tmp_path / "wrong.geojson")
    assert evaluate_files(tmp_path / "right.geojson", tmp_path / "gt.geojson").correct_rooms == 3
    assert evaluate_files(tmp_path / "wrong.geojson", tmp_path / "gt.geojson").correct_rooms == 0
