"""A ring corridor around two rooms, end to end: simulated scan -> pipeline -> plan -> GeoJSON.

What a user relies on when a corridor runs all around a block of rooms: one room with an interior
ring (the corridor) whose hole holds the two inner rooms, the inner rooms found as rooms of their
own, the corridor's ``area_m2`` net of its hole, and GeoJSON with exterior rings counter-clockwise
and holes clockwise. Two scenes: a small plan built here (the corridor alone around the block,
scanned from its four corners and from each inner room), and a scene of the simulator's ``rings``
preset (rooms all around the corridor, some behind full-height openings).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from shapely.geometry import Polygon, box

from services.eval.floorplan import evaluate_plan
from services.eval.masks import rasterise
from services.floorplan.pipeline import FloorplanOptions, run_floorplan
from services.floorplan.plan import FloorPlan
from services.io.geojson import write_plan
from services.sim.clutter import place_furniture
from services.sim.plans import PlanSpec, building_from_rooms
from services.sim.scan import ScanSpec, build_obstacles, cast
from services.sim.scene import generate_scene

MIN_IOU = 0.7
AREA_TOLERANCE = 0.1  # relative error of the corridor's net area
RINGS_SCENE = ("rings", 0, 22)  # preset, seed, index: 14 rooms around a ring corridor, every part of it scanned
OPTIONS = {"classical": {"method": "classical"}, "full": {"method": "full", "iterations": 40}}


def ring_plan(seed: int = 0) -> tuple[np.ndarray, FloorPlan]:
    """A 9 x 7 m storey: a 1.5 m ring corridor (39 m2 net) around two 2.8 x 3.7 m rooms, 0.15 m walls,
    one door from the corridor into each room; scanned from the corridor's four corners and each room
    (the scanner's line of sight does not turn corners). Returns points (N, 3) metres and the truth."""
    corridor = Polygon(box(0, 0, 9, 7).exterior.coords, [box(1.5, 1.5, 7.5, 5.5).exterior.coords])
    rooms = [corridor, box(1.65, 1.65, 4.425, 5.35), box(4.575, 1.65, 7.35, 5.35)]
    rng = np.random.default_rng(seed)
    spec = PlanSpec(window=0.0, door_extra=0.0, opening=0.0, ceiling_m=(2.7, 2.7))
    building = building_from_rooms(rooms, spec, rng, family="rings", kinds=["corridor", "room", "room"])
    storey = building.storeys[0]
    scan = ScanSpec()
    boxes = place_furniture(storey, rng, per_room=1.0)
    obstacles = build_obstacles(storey, boxes)
    stations = [(0.75, 0.75), (8.25, 0.75), (8.25, 6.25), (0.75, 6.25), (3.0, 3.5), (6.0, 3.5)]
    elevations = 300_000 // (len(stations) * scan.azimuths)
    points = [
        cast(np.array([x, y, 1.5]), obstacles, boxes, storey.ceiling_m, scan, elevations, rng)[0] for x, y in stations
    ]
    return np.concatenate(points).astype(np.float32), building.floorplan()


def corridor_and_core(truth: FloorPlan) -> tuple[int, list[int]]:
    """Index of the truth's ring corridor and of the rooms inside its hole."""
    rings = [i for i, r in enumerate(truth.rooms) if r.properties.get("kind") == "corridor" and r.polygon.interiors]
    assert len(rings) == 1, "the scene must have one ring corridor"
    hole = Polygon(truth.rooms[rings[0]].polygon.interiors[0])
    core = [i for i, r in enumerate(truth.rooms) if i != rings[0] and hole.contains(r.polygon.representative_point())]
    assert len(core) == 2, "the ring corridor must run around two rooms"
    return rings[0], core


def iou(a: Polygon, b: Polygon) -> float:
    return float(a.intersection(b).area / a.union(b).area)


def signed_area(ring: list[list[float]]) -> float:
    """Shoelace area of a GeoJSON ring (closed list of [x, y]): > 0 counter-clockwise."""
    xy = np.asarray(ring, dtype=np.float64)
    return float(np.sum(xy[:-1, 0] * xy[1:, 1] - xy[1:, 0] * xy[:-1, 1]) / 2)


def check_ring_corridor(result, truth: FloorPlan, tmp_path) -> None:
    """The assertions a user relies on (module doc), with messages that say what went wrong."""
    ring_i, core = corridor_and_core(truth)
    gt_ring = truth.rooms[ring_i]
    pred = result.plan.rooms
    assert pred, "no rooms found"
    summary = [(round(r.area_m2, 1), len(r.polygon.interiors)) for r in pred]
    best = [max(range(len(pred)), key=lambda k: iou(pred[k].polygon, truth.rooms[i].polygon)) for i in [ring_i, *core]]
    corridor = pred[best[0]]
    assert corridor.polygon.interiors, f"the room best matching the corridor has no hole; rooms (m2, holes): {summary}"
    hole = Polygon(corridor.polygon.interiors[0])
    for i in core:
        inside = hole.intersection(truth.rooms[i].polygon).area / truth.rooms[i].polygon.area
        assert inside > 0.9, f"inner room {i} lies {inside:.0%} inside the corridor's hole"
    assert len(set(best)) == 3, f"corridor and inner rooms share predictions {best}; rooms (m2, holes): {summary}"

    score = evaluate_plan(result.plan, truth)  # rasterises holes: a corridor drawn solid would score ~0.6
    for i in [ring_i, *core]:
        assert score.room_ious[i] >= MIN_IOU, f"room {i} (truth {truth.rooms[i].area_m2:.1f} m2): IoU {score.room_ious}"

    gross = Polygon(corridor.polygon.exterior).area
    assert corridor.area_m2 == pytest.approx(gross - sum(Polygon(h).area for h in corridor.polygon.interiors))
    assert corridor.area_m2 == pytest.approx(gt_ring.area_m2, rel=AREA_TOLERANCE), (
        f"corridor area {corridor.area_m2:.1f} m2 vs truth {gt_ring.area_m2:.1f} m2 net ({summary})"
    )

    path = tmp_path / "plan.geojson"
    write_plan(result.plan, path)
    features = json.loads(path.read_text())["features"]
    holed = [f for f in features if len(f["geometry"]["coordinates"]) > 1]
    assert holed, "the GeoJSON has no polygon with an interior ring"
    for feature in features:
        exterior, *holes = feature["geometry"]["coordinates"]
        assert signed_area(exterior) > 0, "exterior ring not counter-clockwise"
        assert all(signed_area(h) < 0 for h in holes), "hole not clockwise"
    written = features[best[0]]["properties"]["area_m2"]
    assert written == pytest.approx(corridor.area_m2, abs=1e-3)
    assert written < 0.8 * gross, "area_m2 includes the hole"  # the hole is over a third of the corridor's outline


@pytest.mark.parametrize("method", ["classical", "full"])
def test_ring_corridor_around_two_rooms(method, tmp_path):
    points, truth = ring_plan()
    result = run_floorplan(points, FloorplanOptions(**OPTIONS[method]))
    check_ring_corridor(result, truth, tmp_path)
    score = evaluate_plan(result.plan, truth)
    assert (score.pred_rooms, score.correct_rooms) == (3, 3), [round(r.area_m2, 1) for r in result.plan.rooms]


@pytest.mark.parametrize("method", ["classical", "full"])
def test_ring_corridor_of_the_rings_preset(method, tmp_path):
    preset, seed, index = RINGS_SCENE
    scene = generate_scene(preset, seed, index)
    result = run_floorplan(scene.points, FloorplanOptions(**OPTIONS[method]))
    ring_i, _ = corridor_and_core(scene.plan)
    corridor = scene.plan.rooms[ring_i].polygon
    # Precondition on the simulator, not the pipeline: its scan reaches (nearly) all of the corridor.
    transform = result.density.transform
    outline = (corridor.exterior, *corridor.interiors)
    rings = [np.rint(transform.to_pixels(np.asarray(r.coords)[:-1, :2])) for r in outline]
    mask = rasterise(rings, result.evidence.shape).full(result.evidence.shape)
    covered = (mask & result.evidence.footprint).sum() / mask.sum()
    assert covered > 0.9, f"the simulated scan covers only {covered:.0%} of the corridor"
    check_ring_corridor(result, scene.plan, tmp_path)
