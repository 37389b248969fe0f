"""End-to-end runs on real scans (../shared/real_data; research/non-commercial licences, see its README).

Point clouds have no floor plan: the checks are what a user can rely on without one (valid closed
polygons in metres, plausible areas inside the scan's footprint). Occupancy maps have human room
segmentations: one small map is scored with the evaluator (its number is reported, not tuned).
"""

from __future__ import annotations

import numpy as np
import pytest

from services.floorplan.pipeline import FloorplanOptions, run_floorplan

pytestmark = [pytest.mark.real_data, pytest.mark.slow]


def _check_plan(result, max_room_m2: float) -> None:
    plan = result.plan
    assert plan.rooms, "at least one room"
    for room in plan.rooms:
        poly = room.polygon
        assert poly.is_valid and poly.geom_type == "Polygon"
        assert np.allclose(poly.exterior.coords[0], poly.exterior.coords[-1])
        assert 0.4 <= room.area_m2 <= max_room_m2
    transform = result.density.transform
    w = transform.width * transform.metres_per_pixel
    h = transform.height * transform.metres_per_pixel
    assert plan.area_m2 <= w * h


@pytest.mark.parametrize("name, max_room", [("scannet_scene0000_00.bin", 60.0), ("pcl_room_scan1.pcd", 80.0)])
def test_real_point_clouds_give_valid_plans(real_data, name, max_room):
    path = real_data / "pointclouds" / name
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    result = run_floorplan(path, FloorplanOptions(method="mcts", iterations=60))
    _check_plan(result, max_room)
    assert result.plan.metadata["transform"]["metres_per_pixel"] > 0


def test_real_occupancy_map_rooms_match_the_human_segmentation(real_data):
    import cv2

    from services.eval.floorplan import evaluate_masks
    from services.eval.masks import room_labels_from_png

    folder = real_data / "occupancy_maps"
    path, truth = folder / "Freiburg52_scan.png", folder / "Freiburg52_scan_gt_segmentation.png"
    if not path.is_file() or not truth.is_file():
        pytest.skip(f"{path} is absent")
    result = run_floorplan(path, FloorplanOptions(method="mcts", iterations=60))
    _check_plan(result, 200.0)
    labels = room_labels_from_png(truth)
    masks = []
    for room in result.plan.rooms:
        mask = np.zeros(labels.shape, np.uint8)
        rings = [room.polygon.exterior, *room.polygon.interiors]
        pts = [np.round(result.density.transform.to_pixels(np.asarray(r.coords))).astype(np.int32) for r in rings]
        cv2.fillPoly(mask, pts, 1)
        masks.append(mask.astype(bool))
    score = evaluate_masks(masks, labels)
    assert score.room_recall >= 0.5 and score.room_precision >= 0.5, score
