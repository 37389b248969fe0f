"""Simulated scans: walls dense, nothing inside walls, occlusion, heights, noise, determinism."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import shapely
from shapely.geometry import box

from services.floorplan.density import density_map
from services.sim import get_preset, scan_plan, scene_rng, simulate_building, simulate_plan
from services.sim.plans import Building, PlanSpec, Storey, add_openings
from services.sim.scan import ScanSpec, build_obstacles, cast

SMALL = replace(get_preset("s3d-like").scan, points=(40_000, 50_000), azimuths=384)
CLEAN = replace(SMALL, outliers=0.0, misregistration=(0.0, 0.0))


def small_preset(name: str, scan: ScanSpec):
    return replace(get_preset(name), scan=scan)


def scanned(preset: str, index: int, scan: ScanSpec = CLEAN):
    building = simulate_building(preset, scene_rng(preset, 1, index, 0))
    xyz, rgb = scan_plan(building, np.random.default_rng(index), small_preset(preset, scan))
    return building, xyz, rgb


def free_space(storey: Storey):
    return shapely.union_all([*storey.rooms, *(d.polygon for d in storey.doors)])


def test_scan_is_deterministic_and_typed() -> None:
    building = simulate_building("s3d-like", scene_rng("s3d-like", 0, 0, 0))
    a = scan_plan(building, np.random.default_rng(5), small_preset("s3d-like", SMALL))
    b = scan_plan(building, np.random.default_rng(5), small_preset("s3d-like", SMALL))
    assert a[0].dtype == np.float32 and a[0].shape[1] == 3 and a[1].dtype == np.uint8 and a[1].shape == a[0].shape
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert 30_000 < len(a[0]) < 60_000


@pytest.mark.parametrize("preset", ["s3d-like", "nonmanhattan", "rings"])
def test_no_points_inside_walls_and_heights_within_the_storey(preset: str) -> None:
    for index in range(3):
        building, xyz, _ = scanned(preset, index)
        storey = building.storeys[0]
        solid = free_space(storey).buffer(0.03)  # noise is a few millimetres
        inside_walls = ~shapely.contains_xy(solid, xyz[:, 0], xyz[:, 1])
        assert inside_walls.mean() < 0.002
        assert xyz[:, 2].min() > -0.05 and xyz[:, 2].max() < storey.ceiling_m + 0.05
        assert np.quantile(xyz[:, 2], 0.999) == pytest.approx(storey.ceiling_m, abs=0.05)


def test_walls_are_the_densest_structures_of_the_map() -> None:
    building, xyz, _ = scanned("s3d-like", 1)
    storey = building.storeys[0]
    faces = shapely.union_all([room.boundary for room in storey.rooms])
    near_wall = shapely.dwithin(faces, shapely.points(xyz[:, :2]), 0.04)
    assert near_wall.mean() > 0.25  # walls are a sliver of the area but a large share of the points
    dmap = density_map(xyz, size=256, z_bin_m=0.1)
    uv = np.argwhere(dmap.image > 0.5)[:, ::-1]
    centres = dmap.transform.to_metres(uv.astype(float))
    bright_on_walls = shapely.dwithin(faces, shapely.points(centres), 1.5 * dmap.transform.metres_per_pixel)
    assert bright_on_walls.mean() > 0.8


def two_rooms(door: bool) -> Storey:
    rooms = [box(0, 0, 4, 4), box(4.15, 0, 8, 4)]
    storey = Storey(rooms, ["room", "room"], ceiling_m=2.8, wall_interior_m=0.15)
    if door:
        add_openings(storey, PlanSpec(window=0.0, opening=0.0), np.random.default_rng(0))
        assert len(storey.doors) == 1
    return storey


@pytest.mark.parametrize("door", [False, True])
def test_line_of_sight_stops_at_walls_and_passes_doors(door: bool) -> None:
    storey = two_rooms(door)
    station = np.array([2.0, 2.0, 1.5])
    points, kinds, _ = cast(
        station, build_obstacles(storey, []), [], storey.ceiling_m, CLEAN, 64, np.random.default_rng(0)
    )
    beyond = points[:, 0] > 4.15 + 0.02
    if door:
        assert beyond.sum() > 100  # the other room is seen through the door, below the lintel only
        top = storey.doors[0].height
        _, y0, _, y1 = storey.doors[0].polygon.bounds
        face = np.abs(points[:, 0] - 4.0) < 0.02
        wall = face & (points[:, 2] > 0.05) & (points[:, 2] < storey.ceiling_m - 0.05)
        in_door = (points[:, 1] > y0 + 0.05) & (points[:, 1] < y1 - 0.05)
        assert (wall & ~in_door).sum() > 100  # the wall beside the door
        assert (wall & in_door & (points[:, 2] < top - 0.05)).sum() == 0  # no wall in the opening
        assert (wall & in_door & (points[:, 2] > top + 0.05)).sum() > 0  # the lintel above it
    else:
        assert beyond.sum() == 0


def test_density_falls_with_range_and_noise_grows_with_it() -> None:
    storey = Storey([box(0, 0, 12, 12)], ["room"], ceiling_m=3.0)
    spec = replace(CLEAN, range_noise_m=(0.002, 0.004))
    station = np.array([6.0, 6.0, 1.5])
    points, kinds, _ = cast(station, build_obstacles(storey, []), [], 3.0, spec, 200, np.random.default_rng(1))
    floor = points[np.abs(points[:, 2]) < 0.2]
    r = np.hypot(floor[:, 0] - 6, floor[:, 1] - 6)
    near = ((r > 1) & (r < 2)).sum() / (np.pi * (4 - 1))
    far = ((r > 4) & (r < 5)).sum() / (np.pi * (25 - 16))
    assert near > 4 * far
    wall = points[(points[:, 0] < 0.3) & (points[:, 2] > 0.3) & (points[:, 2] < 2.7)]
    assert 0.005 < np.std(wall[:, 0]) < 0.05  # sigma = 2 mm + 4 mm per metre at ~6-8 m


def test_clutter_outliers_and_misregistration_are_present_in_hard_scans() -> None:
    hard = replace(get_preset("hard").scan, points=(40_000, 50_000))
    building, xyz, _ = scanned("hard", 2, hard)
    solid = free_space(building.storeys[0]).buffer(0.03)
    outside = ~shapely.contains_xy(solid, xyz[:, 0], xyz[:, 1])
    assert outside.mean() > 0.002  # outliers and misregistered stations
    furniture_height = (xyz[:, 2] > 0.3) & (xyz[:, 2] < 2.0)
    assert furniture_height.any()


def test_two_storey_scan_stacks_the_levels() -> None:
    building = simulate_building("two-storey", scene_rng("two-storey", 0, 0, 0))
    xyz, _ = scan_plan(building, np.random.default_rng(0), small_preset("two-storey", CLEAN))
    lower, upper = building.storeys
    assert xyz[:, 2].max() == pytest.approx(upper.floor_z + upper.ceiling_m, abs=0.05)
    in_slab = (xyz[:, 2] > lower.ceiling_m + 0.05) & (xyz[:, 2] < upper.floor_z - 0.05)
    assert in_slab.mean() < 0.001
    assert (xyz[:, 2] < lower.ceiling_m).mean() > 0.2 and (xyz[:, 2] > upper.floor_z).mean() > 0.2


def test_a_bare_floor_plan_can_be_scanned() -> None:
    plan = simulate_plan("s3d-like", scene_rng("s3d-like", 0, 2, 0))
    xyz, _ = scan_plan(plan, np.random.default_rng(0), small_preset("s3d-like", CLEAN))
    rooms = shapely.union_all([r.polygon for r in plan.rooms])
    assert shapely.contains_xy(rooms.buffer(0.05), xyz[:, 0], xyz[:, 1]).mean() > 0.95
    assert isinstance(Building, type)
