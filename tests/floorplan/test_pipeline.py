"""MonteFloor end to end on synthetic maps: rooms, a ring corridor (holes), GeoJSON, methods."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.eval.floorplan import evaluate_scene
from services.floorplan.pipeline import FloorplanOptions, render_preview, run_floorplan
from services.io.geojson import plan_to_geojson
from tests.floorplan.synthetic import draw_map, rect

MPP = 0.05


def three_rooms():
    rooms = [rect(10, 10, 60, 50), rect(60, 10, 110, 50), rect(10, 50, 110, 80)]
    image = draw_map((96, 128), rooms, doors=[((35, 50), (45, 50)), ((85, 50), (95, 50))])
    truth = [rect(12, 12, 58, 48), rect(62, 12, 108, 48), rect(12, 52, 108, 78)]  # wall inner faces
    return image, truth


def ring_corridor():
    """A 1.5 m corridor all around a block of two rooms (4.5 x 3.5 m each), 0.7 m doors from the corridor."""
    walls = [rect(10, 10, 230, 140), rect(42, 42, 198, 108)]
    image = draw_map((150, 240), walls, doors=[((60, 42), (70, 42)), ((150, 108), (160, 108))])
    cv2.line(image, (120, 42), (120, 108), 1.0, 2)
    return image


def pixel_rooms(result):
    transform = result.density.transform
    out = []
    for room in result.plan.rooms:
        rings = [room.polygon.exterior, *room.polygon.interiors]
        out.append([transform.to_pixels(np.asarray(r.coords)[:-1]) for r in rings])
    return out


@pytest.mark.parametrize("method", ["classical", "mcts", "full"])
def test_every_method_finds_the_three_rooms(method):
    image, truth = three_rooms()
    result = run_floorplan(image, FloorplanOptions(method=method, iterations=30, resolution_m=MPP))
    score = evaluate_scene(pixel_rooms(result), truth, size=image.shape)
    assert score.correct_rooms == 3 and score.pred_rooms == 3, method
    assert score.corner_hits >= 10, method
    assert set(result.timings) >= {"density", "segments", "postprocess", "total"}


def test_dp_method_selects_without_search():
    image, _ = three_rooms()
    result = run_floorplan(image, FloorplanOptions(method="dp", resolution_m=MPP))
    assert result.stats["iterations"] == 0 and result.plan.rooms
    assert all(room.polygon.is_valid for room in result.plan.rooms)


def test_full_method_puts_corners_on_the_wall_faces():
    image, truth = three_rooms()
    result = run_floorplan(image, FloorplanOptions(iterations=60, resolution_m=MPP))
    for rings in pixel_rooms(result):
        ring = rings[0]
        assert len(ring) == 4
        errors = [min(np.abs(ring - corner).max(axis=1)) for t in truth for corner in t]
        assert sorted(errors)[:4][-1] < 2.0


def test_ring_corridor_gives_a_room_with_a_hole_in_geojson():
    from shapely.geometry import Point, Polygon

    image = ring_corridor()
    result = run_floorplan(image, FloorplanOptions(method="mcts", iterations=60, resolution_m=MPP))
    data = plan_to_geojson(result.plan)
    holed = [i for i, f in enumerate(data["features"]) if len(f["geometry"]["coordinates"]) > 1]
    assert len(holed) == 1, [f["properties"] for f in data["features"]]
    ring = result.plan.rooms[holed[0]]
    assert ring.polygon.is_valid and ring.area_m2 > 10.0
    # The hole is the block of rooms the corridor runs around (centre at pixel (120, 75)).
    centre = Point(result.density.transform.to_metres(np.array([120.0, 75.0])))
    hole = Polygon(ring.polygon.interiors[0])
    assert hole.contains(centre)
    assert not ring.polygon.contains(centre)


def test_geojson_properties_and_metadata():
    image, _ = three_rooms()
    result = run_floorplan(image, FloorplanOptions(method="mcts", iterations=30, resolution_m=MPP, seed=3))
    data = plan_to_geojson(result.plan)
    meta = data["montescan"]
    assert meta["transform"]["metres_per_pixel"] == MPP
    assert meta["settings"]["method"] == "mcts" and meta["settings"]["seed"] == 3
    assert meta["units"] == "m"
    for feature in data["features"]:
        props = feature["properties"]
        assert feature["geometry"]["type"] == "Polygon"
        assert 0.0 <= props["score"] <= 1.0
        assert props["area_m2"] > 1.0 and props["vertices"] >= 3
    # Rooms in metres: the 46 x 36 px room is about 2.3 m x 1.8 m.
    areas = sorted(r.area_m2 for r in result.plan.rooms)
    assert 3.0 < areas[0] < 5.5
    png = render_preview(result)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_progress_and_cancellation():
    from services.errors import Cancelled

    image, _ = three_rooms()
    stages = []
    options = FloorplanOptions(method="mcts", iterations=20, resolution_m=MPP)
    run_floorplan(image, options, progress=lambda p: stages.append(p.stage))
    assert stages[0] == "density" and stages[-1] == "done" and "search" in stages
    with pytest.raises(Cancelled):
        run_floorplan(image, options, cancelled=lambda: True)


@pytest.mark.parametrize(
    "source, options, message",
    [
        (np.zeros((64, 64)), FloorplanOptions(), "empty"),
        (np.full((64, 64), np.nan), FloorplanOptions(), "non-finite"),
        (np.zeros((4,)), FloorplanOptions(), "unsupported"),
        (np.ones((64, 64)), FloorplanOptions(method="magic"), "unknown method"),
        (np.ones((64, 64)), FloorplanOptions(iterations=0), "iterations"),
        (np.ones((64, 64)), FloorplanOptions(threads=0), "threads"),
        (np.ones((64, 64)), FloorplanOptions(regularise_deg=50.0), "regularise_deg"),
    ],
)
def test_bad_inputs_raise_input_errors(source, options, message):
    from services.errors import InputError

    with pytest.raises(InputError, match=message):
        run_floorplan(source, options)


def test_run_restores_the_callers_torch_threads():
    import torch

    image, _ = three_rooms()
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        result = run_floorplan(image, FloorplanOptions(method="mcts", iterations=10, resolution_m=MPP, threads=1))
        assert result.plan.rooms and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_search_never_returns_less_than_the_classical_solution():
    """One iteration cannot find the three rooms; the search's result is compared with the classical
    partition's solution under the same objective, and that one is kept."""
    image, truth = three_rooms()
    options = FloorplanOptions(method="mcts", iterations=1, min_group_iterations=1, resolution_m=MPP)
    result = run_floorplan(image, options)
    assert result.stats["classical_kept"] >= 1
    score = evaluate_scene(pixel_rooms(result), truth, size=image.shape)
    assert score.correct_rooms == 3
