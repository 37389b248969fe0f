"""The surface scan model: every surface sampled evenly, no stations, no occlusion."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import shapely
from shapely.geometry import box

from services.sim import get_preset, scan_plan, scene_rng, simulate_building
from services.sim.plans import Building
from services.sim.scan import ScanSpec
from services.sim.surface import uniform_in
from tests.sim.test_scan import free_space, two_rooms

SURFACE = ScanSpec(points=(60_000, 60_000), outliers=0.0, furniture_per_room=0.0, model="surface")


def surface_scan(building: Building, spec: ScanSpec = SURFACE, seed: int = 0):
    return scan_plan(building, np.random.default_rng(seed), replace(get_preset("s3d-like"), scan=spec))


def test_both_faces_of_a_wall_are_sampled_over_its_whole_height() -> None:
    storey = two_rooms(door=False)  # rooms x 0-4 and 4.15-8: a 0.15 m wall between them
    xyz, rgb = surface_scan(Building([storey], "test"))
    assert xyz.dtype == np.float32 and rgb.shape == xyz.shape and 50_000 < len(xyz) < 70_000
    mid = (xyz[:, 1] > 0.5) & (xyz[:, 1] < 3.5)
    left, right = mid & (np.abs(xyz[:, 0] - 4.0) < 0.02), mid & (np.abs(xyz[:, 0] - 4.15) < 0.02)
    assert left.sum() > 500 and right.sum() > 500
    assert abs(int(left.sum()) - int(right.sum())) < 0.2 * left.sum()  # no station: both faces alike
    for face in (left, right):
        heights = np.histogram(xyz[face, 2], bins=4, range=(0.0, storey.ceiling_m))[0]
        assert heights.min() > 0.5 * heights.max()  # evenly over the height
    inside_wall = (xyz[:, 0] > 4.03) & (xyz[:, 0] < 4.12)
    assert inside_wall.mean() < 0.001


def test_floor_and_ceiling_are_covered_evenly_and_nothing_lies_outside() -> None:
    storey = two_rooms(door=True)
    xyz, _ = surface_scan(Building([storey], "test"))
    floor = xyz[np.abs(xyz[:, 2]) < 0.02]
    ceiling = xyz[np.abs(xyz[:, 2] - storey.ceiling_m) < 0.02]
    for flat in (floor, ceiling):
        counts = np.histogram2d(flat[:, 0], flat[:, 1], bins=(8, 4), range=((0.2, 7.8), (0.2, 3.8)))[0]
        assert counts.min() > 0.5 * counts.mean()
    solid = free_space(storey).buffer(0.03)
    assert (~shapely.contains_xy(solid, xyz[:, 0], xyz[:, 1])).mean() < 0.002


def test_surface_scans_are_deterministic_and_differ_from_ray_casting() -> None:
    building = simulate_building("s3d-like", scene_rng("s3d-like", 0, 0, 0))
    a, b = surface_scan(building, seed=3), surface_scan(building, seed=3)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    rays, _ = scan_plan(building, np.random.default_rng(3), get_preset("s3d-like"))
    assert not np.array_equal(a[0][:100], rays[:100])


def test_an_unknown_scan_model_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown scan model"):
        surface_scan(Building([two_rooms(door=False)], "test"), replace(SURFACE, model="lidar"))


def test_uniform_in_stays_inside_and_fills_the_region() -> None:
    region = box(0, 0, 4, 1).union(box(0, 0, 1, 4))  # an L
    xy = uniform_in(region, 5_000, np.random.default_rng(0))
    assert xy.shape == (5_000, 2)
    assert shapely.contains_xy(region, xy[:, 0], xy[:, 1]).all()
    assert abs((xy[:, 0] > 1).mean() - 3 / 7) < 0.03  # area share of the L's long arm beyond x = 1
