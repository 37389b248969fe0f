"""Simulated floor plans: determinism and the properties each preset promises."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from shapely.geometry import Polygon

from services.errors import InputError
from services.sim import PRESETS, get_preset, scene_rng, simulate_building, simulate_plan
from services.sim.plans import MAX_GAP_M, PlanSpec, generate_building, neighbours
from services.sim.sources import structured3d_building

PLANS = 12  # per preset; a plan takes ~20 ms
GENERATED = ["s3d-like", "nonmanhattan", "hard", "large", "rings", "two-storey"]


def buildings(preset: str, count: int = PLANS):
    return [simulate_building(preset, scene_rng(preset, 7, i, 0)) for i in range(count)]


def edge_angles(polygon: Polygon) -> np.ndarray:
    """Direction (degrees mod 180) of every edge longer than 0.3 m, over all rings."""
    angles = []
    for ring in (polygon.exterior, *polygon.interiors):
        xy = np.asarray(ring.coords)
        d = np.diff(xy, axis=0)
        keep = np.hypot(d[:, 0], d[:, 1]) > 0.3
        angles.append(np.degrees(np.arctan2(d[keep, 1], d[keep, 0])) % 180)
    return np.concatenate(angles)


def test_plans_are_deterministic_and_differ_between_scenes() -> None:
    first = simulate_plan("s3d-like", scene_rng("s3d-like", 0, 3, 0))
    again = simulate_plan("s3d-like", scene_rng("s3d-like", 0, 3, 0))
    other = simulate_plan("s3d-like", scene_rng("s3d-like", 0, 4, 0))
    assert [r.polygon.wkt for r in first.rooms] == [r.polygon.wkt for r in again.rooms]
    assert [r.polygon.wkt for r in first.rooms] != [r.polygon.wkt for r in other.rooms]


@pytest.mark.parametrize("preset", ["s3d-like", "rings", "nonmanhattan"])
def test_generated_plans_do_not_depend_on_whether_the_real_data_is_there(preset: str, tmp_path) -> None:
    """A machine without ../shared/real_data must simulate the same scenes (the benches and tests pick scenes by
    index): the real-footprint draw is made either way."""
    spec = get_preset(preset).plan
    assert spec.real_footprint == 0
    for index in range(3):
        without = generate_building(spec, scene_rng(preset, 0, index, 0), real_data=None)
        with_folder = generate_building(spec, scene_rng(preset, 0, index, 0), real_data=tmp_path)
        assert [r.wkt for r in without.storeys[0].rooms] == [r.wkt for r in with_folder.storeys[0].rooms]


@pytest.mark.parametrize("preset", GENERATED)
def test_rooms_counts_areas_and_no_overlap(preset: str) -> None:
    spec = get_preset(preset).plan
    for building in buildings(preset):
        for storey in building.storeys:
            assert spec.rooms[0] <= len(storey.rooms) <= spec.rooms[1]
            for room in storey.rooms:
                assert room.is_valid and 2.0 <= room.area <= 80.0
            for a, b in itertools.combinations(storey.rooms, 2):
                assert a.intersection(b).area < 1e-6
            assert spec.ceiling_m[0] <= storey.ceiling_m <= spec.ceiling_m[1]


@pytest.mark.parametrize("preset", GENERATED)
def test_walls_are_gaps_of_the_stated_thickness(preset: str) -> None:
    spec = get_preset(preset).plan
    for building in buildings(preset, 6):
        for storey in building.storeys:
            assert spec.wall_interior_m[0] <= storey.wall_interior_m <= spec.wall_interior_m[1]
            assert spec.wall_exterior_m[0] <= storey.wall_exterior_m <= spec.wall_exterior_m[1]
            assert 0.08 <= storey.wall_interior_m <= storey.wall_exterior_m <= 0.35
            gaps = [storey.rooms[i].distance(storey.rooms[j]) for i, j in neighbours(storey.rooms)]
            assert gaps, "every plan has neighbouring rooms"
            assert min(gaps) >= storey.wall_interior_m - 1e-6  # no two rooms closer than a wall
            assert max(gaps) <= MAX_GAP_M


def test_s3d_like_is_axis_aligned_with_concave_rooms_and_doors() -> None:
    concave = 0
    for building in buildings("s3d-like", 20):
        storey = building.storeys[0]
        for room in storey.rooms:
            angles = edge_angles(room)
            assert np.allclose(np.minimum(angles % 90, 90 - angles % 90), 0, atol=1e-6)
            concave += room.convex_hull.area > 1.05 * room.area
        assert len(storey.doors) >= len(storey.rooms) - 1  # a spanning tree at least
    assert concave >= 5  # L, T, U and merged rooms appear across the preset


def test_every_nonmanhattan_plan_has_a_slanted_wall() -> None:
    for building in buildings("nonmanhattan", 20):
        rooms = building.storeys[0].rooms
        reference = edge_angles(max(rooms, key=lambda r: r.area))[0]  # the plan may be rotated
        relative = np.concatenate([(edge_angles(r) - reference) % 90 for r in rooms])
        assert np.any((relative > 25) & (relative < 65)), "no wall at 30-60 degrees"


def test_rotated_presets_are_rotated_by_arbitrary_angles() -> None:
    rotations = [b.metadata.get("rotation_deg") for b in buildings("large", 12)]
    angles = [r for r in rotations if r is not None]
    assert angles and any(abs(a % 90) > 5 and abs(a % 90) < 85 for a in angles)


def test_rings_have_rooms_with_holes_and_reachable_rooms() -> None:
    for building in buildings("rings"):
        storey = building.storeys[0]
        holed = [room for room in storey.rooms if room.interiors]
        assert holed, "a ring corridor or a light well is a room with a hole"
        kinds = [k for room, k in zip(storey.rooms, storey.kinds, strict=True) if room.interiors]
        assert "corridor" in kinds or any(r.area > 20 for r in holed)
        reached, frontier = {0}, [0]
        while frontier:
            i = frontier.pop()
            for door in storey.doors:
                if i in door.rooms:
                    j = door.rooms[1] if door.rooms[0] == i else door.rooms[0]
                    if j not in reached:
                        reached.add(j)
                        frontier.append(j)
        assert len(reached) == len(storey.rooms)


def test_two_storey_plans_have_two_levels_stacked_with_a_slab() -> None:
    for building in buildings("two-storey", 6):
        plan = building.floorplan()
        assert {room.level for room in plan.rooms} == {0, 1}
        lower, upper = building.storeys
        assert upper.floor_z == pytest.approx(lower.ceiling_m + building.slab_m)
        assert 0.2 <= building.slab_m <= 0.4
        footprint = [np.array(s.rooms[0].bounds) for s in building.storeys]
        assert np.abs(footprint[0] - footprint[1]).max() < 20  # same building, not side by side


def test_unknown_preset_and_invalid_spec_are_input_errors() -> None:
    with pytest.raises(InputError, match="known: s3d-like"):
        simulate_plan("nope", np.random.default_rng(0))
    assert set(GENERATED) <= set(PRESETS)
    spec = PlanSpec(rooms=(1, 1))
    plan = generate_building(spec, np.random.default_rng(0)).floorplan()
    assert len(plan.rooms) == 1 and 2.0 <= plan.rooms[0].area_m2 <= 80.0


def test_s3d_plans_need_their_folder(tmp_path) -> None:
    with pytest.raises(InputError, match="absent"):
        structured3d_building(0, get_preset("s3d-plans").plan, np.random.default_rng(0), folder=tmp_path / "no")


@pytest.mark.real_data
def test_s3d_plans_become_metric_buildings(real_data) -> None:
    plan = simulate_plan("s3d-plans", np.random.default_rng(0), index=5)
    minx, miny, maxx, maxy = plan.rooms[0].polygon.bounds
    every = np.array([r.polygon.bounds for r in plan.rooms])
    extent = max(every[:, 2].max() - every[:, 0].min(), every[:, 3].max() - every[:, 1].min())
    assert 9.0 <= extent <= 18.0 + 1e-6
    assert plan.metadata["source_scene"] == "03255"
    building = simulate_building("s3d-plans", np.random.default_rng(0), index=5)
    assert building.storeys[0].doors and math.isfinite(building.storeys[0].wall_interior_m)
