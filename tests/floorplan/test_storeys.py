"""Several storeys: one floor plan per level of a multi-storey scan, merged into one GeoJSON."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from shapely.ops import unary_union

from cli.main import main
from services.errors import InputError
from services.eval.floorplan import evaluate_plan
from services.floorplan.classical import classical_rooms
from services.floorplan.density import density_map, points_bounds, sampling_rate
from services.floorplan.evidence import compute_evidence, upper_band, vertical_extent
from services.floorplan.levels import building_storeys, detect_storeys, floor_and_ceiling, storey_mask
from services.floorplan.metric import ClassicalMetric
from services.floorplan.pipeline import (
    SMALL_SCENE_M,
    FloorplanOptions,
    coarsening_for,
    render_preview,
    run_floorplan,
)
from services.floorplan.postprocess import postprocess
from services.io.geojson import geojson_to_plan, plan_to_geojson
from services.sim.scan import ScanSpec
from services.sim.scene import generate_scene
from tests.io.helpers import box_room, two_storeys

FAST_SCAN = ScanSpec(points=(60_000, 60_000), vary=0.5)  # per storey; the preset scans 200-320 k


@pytest.fixture(scope="module")
def building():
    """Scene 0 of the two-storey preset (6 rooms on each storey) and its classical reconstruction."""
    scene = generate_scene("two-storey", 0, 0, scan=FAST_SCAN)
    messages: list[str] = []
    result = run_floorplan(
        scene.points, FloorplanOptions(method="classical"), progress=lambda p: messages.append(p.message)
    )
    return scene, result, messages


def test_two_storeys_give_two_levels_at_the_storey_heights(building) -> None:
    scene, result, _ = building
    assert [lv.level for lv in result.levels] == [0, 1]
    for level, truth in zip(result.levels, scene.plan.metadata["storeys"], strict=True):
        assert abs(level.floor_z - truth["floor_z"]) < 0.1
        assert abs(level.ceiling_z - (truth["floor_z"] + truth["ceiling_m"])) < 0.1
    assert result.stats["levels"] == 2
    assert result.stats["rooms"] == len(result.plan.rooms) == sum(len(lv.plan.rooms) for lv in result.levels)


def test_each_level_is_mapped_from_its_own_storey_points(building) -> None:
    scene, result, _ = building
    z = scene.points[:, 2].astype(np.float64)
    storeys = building_storeys(z)
    for level, storey in zip(result.levels, storeys, strict=True):
        inside = storey_mask(z, storey)
        assert level.density.points == int(inside.sum())
        pts = scene.points[inside].astype(np.float64)
        xmin, ymin, xmax, ymax = points_bounds(pts)
        small = max(xmax - xmin, ymax - ymin) <= SMALL_SCENE_M  # the pipeline's framing rule
        framed = density_map(pts, size=256) if small else density_map(pts, resolution_m=0.05)
        coarsening = coarsening_for(sampling_rate(framed.counts))  # sparse storeys get coarser maps
        expected = (
            framed
            if coarsening == 1.0
            else density_map(pts, resolution_m=framed.transform.metres_per_pixel * coarsening)
        )
        assert level.density.transform == expected.transform
    assert result.density is result.levels[0].density


def test_rooms_carry_their_level_and_lie_in_that_storeys_footprint(building) -> None:
    scene, result, _ = building
    for level in result.levels:
        assert level.plan.rooms and all(room.level == level.level for room in level.plan.rooms)
        footprint = unary_union([r.polygon for r in scene.plan.rooms if r.level == level.level]).buffer(0.4)
        for room in level.plan.rooms:
            assert room.polygon.difference(footprint).area < 0.05 * room.area_m2
    assert [room.level for room in result.plan.rooms] == [lv.level for lv in result.levels for _ in lv.plan.rooms]


def test_each_level_finds_most_of_its_rooms(building) -> None:
    scene, result, _ = building
    score = evaluate_plan(result.plan, scene.plan)
    assert set(score.levels) == {0, 1}
    for level, part in score.levels.items():
        assert part.gt_rooms == sum(1 for r in scene.plan.rooms if r.level == level)
        assert part.correct_rooms >= part.gt_rooms / 2, (level, part)
    assert score.correct_rooms == sum(part.correct_rooms for part in score.levels.values())


def test_progress_names_the_level(building) -> None:
    _, _, messages = building
    assert any(m.startswith("level 0:") for m in messages) and any(m.startswith("level 1:") for m in messages)
    assert "2 levels" in messages[-1]


def test_geojson_keeps_levels_and_lists_the_storeys(building) -> None:
    _, result, _ = building
    data = json.loads(json.dumps(plan_to_geojson(result.plan)))
    assert sorted({f["properties"]["level"] for f in data["features"]}) == [0, 1]
    listed = data["montescan"]["levels"]
    assert [entry["level"] for entry in listed] == [0, 1]
    for entry, level in zip(listed, result.levels, strict=True):
        assert entry["floor_z"] == level.floor_z and entry["ceiling_z"] == level.ceiling_z
        assert entry["transform"] == level.density.transform.to_dict()
    back = geojson_to_plan(data)
    assert [room.level for room in back.rooms] == [room.level for room in result.plan.rooms]
    assert [round(room.area_m2, 3) for room in back.rooms] == [round(room.area_m2, 3) for room in result.plan.rooms]


def test_one_preview_per_level(building) -> None:
    _, result, _ = building
    images = [cv2.imdecode(np.frombuffer(render_preview(result, level=k), np.uint8), cv2.IMREAD_COLOR) for k in (0, 1)]
    assert all(image is not None for image in images)
    assert all(image.shape[0] >= lv.density.image.shape[0] for image, lv in zip(images, result.levels, strict=True))
    assert render_preview(result) == render_preview(result, level=0)
    assert not np.array_equal(images[0], images[1])
    with pytest.raises(InputError, match="no level 2"):
        render_preview(result, level=2)


def test_cli_writes_one_preview_per_level_and_summarises_each(tmp_path, capsys) -> None:
    scene = generate_scene("two-storey", 0, 3, scan=FAST_SCAN)
    scan = tmp_path / "building.npy"
    np.save(scan, scene.points)
    out, png = tmp_path / "plan.geojson", tmp_path / "plan.png"
    code = main(["floorplan", str(scan), "-o", str(out), "--preview", str(png), "--method", "classical", "--quiet"])
    assert code == 0
    assert not png.exists()
    for k in (0, 1):
        assert (tmp_path / f"plan_L{k}.png").read_bytes()[:4] == b"\x89PNG"
    features = json.loads(out.read_text())["features"]
    assert sorted({f["properties"]["level"] for f in features}) == [0, 1]
    printed = capsys.readouterr().out
    for k in (0, 1):
        count = sum(1 for f in features if f["properties"]["level"] == k)
        assert f"level {k}: floor" in printed and f"rooms: {count} " in printed
    assert "plan_L1.png" in printed


def test_job_runner_stores_the_first_level_as_preview_and_one_per_level(tmp_path) -> None:
    from services.jobs.registry import RunContext
    from services.jobs.runners import PREVIEW, run_floorplan_job

    scan = tmp_path / "building.npy"
    np.save(scan, generate_scene("two-storey", 0, 0, scan=FAST_SCAN).points)
    stages: list[str] = []
    ctx = RunContext(scan, {"method": "classical"}, tmp_path, lambda s, f, m: stages.append(m), lambda: False)
    output = run_floorplan_job(ctx)
    assert list(output.artifacts) == [PREVIEW, "preview_L0.png", "preview_L1.png"]
    assert (tmp_path / PREVIEW).read_bytes() == (tmp_path / "preview_L0.png").read_bytes()
    assert (tmp_path / "preview_L1.png").read_bytes() != (tmp_path / PREVIEW).read_bytes()
    features = json.loads((tmp_path / output.result_name).read_text())["features"]
    assert sorted({f["properties"]["level"] for f in features}) == [0, 1]


def _main_storey_plan(points: np.ndarray, mpp: float) -> list:
    """The single-storey recipe as it was before levels: the main storey's points, walls from the points
    between its floor and ceiling that reach its top band, the pixels holding floor or ceiling points,
    classical rooms."""
    xyz = points.astype(np.float64)
    storey = floor_and_ceiling(xyz[:, 2])
    pts = xyz[storey_mask(xyz[:, 2], storey)]
    inner = pts[storey_mask(pts[:, 2], storey, exclude_slabs=True)]
    lo, hi = upper_band(storey.floor_z, storey.ceiling_z)
    upper = inner[(inner[:, 2] >= lo) & (inner[:, 2] < hi)]
    dmap = density_map(pts, resolution_m=mpp)
    evidence = compute_evidence(
        dmap.image,
        mpp,
        wall_extent=vertical_extent(inner, dmap.transform, float(inner[:, 2].min())),
        upper_extent=vertical_extent(upper, dmap.transform, float(upper[:, 2].min())),
        slab_seen=dmap.counts > density_map(inner, transform=dmap.transform).counts,
    )
    _, rooms = classical_rooms(evidence)
    cleaned = postprocess(rooms, ClassicalMetric(evidence).room_scores(rooms), dmap.transform)
    return [polygon for polygon, _ in cleaned]


def test_single_storey_scan_is_one_level_without_level_properties() -> None:
    scene = generate_scene("s3d-like", 0, 3, scan=ScanSpec(points=(60_000, 60_000), vary=0.5))
    result = run_floorplan(scene.points, FloorplanOptions(method="classical", resolution_m=0.05, regularise_deg=0.0))
    assert len(result.levels) == 1 and result.levels[0].level == 0
    assert result.plan.rooms == result.levels[0].plan.rooms and result.density is result.levels[0].density
    data = plan_to_geojson(result.plan)
    assert data["features"] and all("level" not in f["properties"] for f in data["features"])
    assert set(data["montescan"]) == {"coordinates", "units", "transform", "settings", "objective_score",
                                      "segments", "proposals"}  # fmt: skip
    assert "levels" not in result.stats
    expected = _main_storey_plan(scene.points, 0.05)
    assert len(result.plan.rooms) == len(expected)
    for room, polygon in zip(result.plan.rooms, expected, strict=True):
        assert room.polygon.equals(polygon)


def test_building_storeys_keeps_real_storeys_only() -> None:
    rng = np.random.default_rng(3)
    assert [s.index for s in building_storeys(two_storeys(rng)[:, 2])] == [0, 1]
    three = np.concatenate([box_room(rng, (8.0, 5.0, 3.0), z0=z) for z in (0.0, 3.2, 6.4)])
    assert [round(s.floor_z, 1) for s in building_storeys(three[:, 2])] == [0.0, 3.2, 6.4]
    # A storey seen only in glimpses (a sixth of the main storey's points) is a storey but no level.
    glimpse = np.concatenate([box_room(rng, (6.0, 4.5, 2.8)), box_room(rng, (6.0, 4.5, 2.8), per_m2=25.0, z0=3.1)])
    assert len(detect_storeys(glimpse[:, 2])) == 2
    (storey,) = building_storeys(glimpse[:, 2])
    assert storey.index == 0 and abs(storey.floor_z) < 0.05
