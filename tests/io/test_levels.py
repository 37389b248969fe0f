"""Up-axis detection, floor and ceiling, and storeys from the height histogram."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.floorplan.levels import (
    HeightHistogram,
    detect_storeys,
    find_slabs,
    floor_and_ceiling,
    iter_storey_points,
    storey_mask,
)
from services.io.pointcloud import UP_AXES, detect_up_axis, iter_points, read_points, up_axis_rotation
from tests.io.helpers import box_room, box_surface, two_storeys


def _in_file_frame(xyz_z_up: np.ndarray, up_axis: str) -> np.ndarray:
    """The cloud as a file with ``up_axis`` up would store it (the inverse of the reader's rotation)."""
    return xyz_z_up @ up_axis_rotation(up_axis)


@pytest.mark.parametrize("up", ["-x", "-y", "-z"])
def test_upside_down_room_without_strong_evidence_keeps_the_positive_axis(up: str) -> None:
    # A table and a cabinet put only slightly more points in the lower half: the axis is found,
    # the sign stays positive (a wrong flip would mirror the plan); --up-axis settles it.
    room = box_room(np.random.default_rng(5), size=(5.0, 4.0, 2.6), per_m2=80.0)
    assert detect_up_axis(_in_file_frame(room, up).astype(np.float32)) == up[-1]


def test_upside_down_room_with_strong_evidence_is_flipped() -> None:
    rng = np.random.default_rng(6)
    room = box_room(rng, size=(5.0, 4.0, 2.6), per_m2=80.0, furniture=False)
    clutter = rng.uniform([0.2, 0.2, 0.05], [4.8, 3.8, 0.9], (len(room), 3))  # dense low furniture
    assert detect_up_axis(_in_file_frame(np.concatenate([room, clutter]), "-z").astype(np.float32)) == "-z"


@pytest.mark.parametrize("index", [3, 7, 16])
def test_simulated_scans_keep_their_up_axis(index: int) -> None:
    # 3 and 7: door openings thin the walls' lower half (not flipped); 16: three small rooms in a
    # row whose long exterior wall is a stronger slab than the floor (not turned to y up). The
    # same scans stored y up are still found.
    from services.sim.scene import generate_scene

    points = generate_scene("s3d-like", 0, index).points
    assert detect_up_axis(points) == "z"
    if index != 16:  # a narrow row of rooms is ambiguous on its own: its y-up file needs --up-axis
        assert detect_up_axis(_in_file_frame(points.astype(np.float64), "y").astype(np.float32)) == "y"


@pytest.mark.parametrize("up", UP_AXES)
def test_rotation_is_proper_and_sends_up_axis_to_z(up: str) -> None:
    rotation = up_axis_rotation(up)
    assert np.isclose(np.linalg.det(rotation), 1.0)
    axis = np.zeros(3)
    axis["xyz".index(up[-1])] = -1.0 if up.startswith("-") else 1.0
    np.testing.assert_allclose(rotation @ axis, [0, 0, 1])


@pytest.mark.parametrize("up", ["x", "y", "z"])
def test_up_axis_detected_on_a_rotated_box_room(up: str, tmp_path: Path) -> None:
    room = box_room(np.random.default_rng(5), size=(5.0, 4.0, 2.6), per_m2=80.0)
    file_xyz = _in_file_frame(room, up).astype(np.float32)
    assert detect_up_axis(file_xyz) == up
    np.save(tmp_path / "room.npy", file_xyz)
    pc = read_points(tmp_path / "room.npy")
    assert pc.up_axis == up
    np.testing.assert_allclose(pc.xyz, room, atol=1e-4)  # back in the room's own frame, z up
    streamed = np.concatenate(list(iter_points(tmp_path / "room.npy", chunk_size=5000)))
    np.testing.assert_allclose(streamed, room, atol=1e-4)


def test_y_up_phone_export_becomes_z_up(tmp_path: Path) -> None:
    room = box_room(np.random.default_rng(6), size=(7.0, 5.0, 2.5), per_m2=60.0)
    x, y, z = room.T
    np.save(tmp_path / "phone.npy", np.column_stack([x, z, -y]).astype(np.float32))  # OpenGL: y up
    pc = read_points(tmp_path / "phone.npy")
    assert pc.up_axis == "y"
    height = pc.xyz[:, 2].max() - pc.xyz[:, 2].min()
    assert 2.45 < height < 2.6


def test_histogram_streams_like_a_single_pass() -> None:
    z = np.random.default_rng(7).normal(1.0, 2.0, 10_000)
    whole = HeightHistogram.from_heights(z, 0.05)
    parts = HeightHistogram(0.05)
    for chunk in np.array_split(z, 7):
        parts.add(chunk)
    assert parts.offset == whole.offset
    np.testing.assert_array_equal(parts.counts, whole.counts)
    assert parts.total == len(z)


def test_single_storey_has_exactly_one_storey_with_floor_and_ceiling() -> None:
    room = box_room(np.random.default_rng(8), size=(6.0, 4.5, 2.7), z0=-1.3)
    storeys = detect_storeys(room[:, 2])
    assert len(storeys) == 1
    storey = storeys[0]
    assert storey.floor_detected and storey.ceiling_detected
    assert abs(storey.floor_z + 1.3) < 0.03 and abs(storey.ceiling_z - 1.4) < 0.03
    assert floor_and_ceiling(room[:, 2]) == storey
    kinds = {round(s.z, 1): s.kind for s in find_slabs(room[:, 2])}
    assert kinds[-1.3] == "floor" and kinds[1.4] == "ceiling"


def test_storey_without_scanned_ceiling_ends_at_its_highest_points() -> None:
    room = box_room(np.random.default_rng(9), size=(6.0, 4.5, 2.5), ceiling=False)
    (storey,) = detect_storeys(room[:, 2])
    assert storey.floor_detected and not storey.ceiling_detected
    assert abs(storey.ceiling_z - 2.5) < 0.05


def test_two_storey_stack_gives_two_storeys() -> None:
    stack = two_storeys(np.random.default_rng(10))
    storeys = detect_storeys(stack[:, 2])
    assert len(storeys) == 2
    expected = [(0.0, 2.8), (3.1, 5.9)]
    for storey, (floor, ceiling) in zip(storeys, expected, strict=True):
        assert storey.floor_detected and storey.ceiling_detected
        assert abs(storey.floor_z - floor) < 0.03 and abs(storey.ceiling_z - ceiling) < 0.03
    assert [s.index for s in storeys] == [0, 1]


def test_three_storeys_with_a_thin_slab_and_streamed_histogram() -> None:
    rng = np.random.default_rng(11)
    stack = np.concatenate([box_room(rng, (8.0, 5.0, 3.0), z0=z) for z in (0.0, 3.2, 6.4)])
    hist = HeightHistogram()
    for chunk in np.array_split(stack[:, 2], 9):
        hist.add(chunk)
    floors = [round(s.floor_z, 1) for s in detect_storeys(hist)]
    assert floors == [0.0, 3.2, 6.4]


def test_storey_masks_separate_the_storeys() -> None:
    stack = two_storeys(np.random.default_rng(12))
    lower, upper = detect_storeys(stack[:, 2])
    in_lower = storey_mask(stack[:, 2], lower)
    in_upper = storey_mask(stack[:, 2], upper)
    assert not (in_lower & in_upper).any()
    assert (in_lower | in_upper).mean() > 0.99
    between = storey_mask(stack[:, 2], lower, exclude_slabs=True)
    assert between.sum() < in_lower.sum()
    assert (stack[between, 2] > lower.floor_z + 0.1).all() and (stack[between, 2] < lower.ceiling_z - 0.1).all()
    chunks = list(iter_storey_points(np.array_split(stack, 5), upper))
    assert sum(len(c) for c in chunks) == int(in_upper.sum())


@pytest.mark.parametrize("up", UP_AXES)
def test_up_axis_without_a_scanned_ceiling(up: str) -> None:
    room = box_room(np.random.default_rng(13), size=(8.0, 6.0, 3.0), per_m2=60.0, ceiling=False, noise=0.01)
    assert detect_up_axis(_in_file_frame(room, up)) == up


@pytest.mark.parametrize("up", ["x", "y", "z"])
def test_up_axis_of_walls_only(up: str) -> None:
    """Extruded walls without floor or ceiling: no slab across the shortest axis, which is up."""
    rng = np.random.default_rng(14)
    rooms = [box_surface([i * 4.1, j * 3.6, 0], [i * 4.1 + 4, j * 3.6 + 3.5, 2.7], 60.0, rng, ("x0", "x1", "y0", "y1"))
             for i in range(3) for j in range(2)]  # fmt: skip
    walls = np.concatenate(rooms)
    walls += rng.normal(0, 0.005, walls.shape)
    assert detect_up_axis(_in_file_frame(walls, up)) == up


def test_stray_points_far_below_do_not_make_a_storey() -> None:
    rng = np.random.default_rng(15)
    room = box_room(rng, size=(6.0, 4.5, 2.7))
    stray = np.column_stack([rng.random(40) * 6, rng.random(40) * 4.5, -6.0 + rng.random(40)])  # mirror ghosts
    storeys = detect_storeys(np.concatenate([room, stray])[:, 2])
    assert len(storeys) == 1 and abs(storeys[0].floor_z) < 0.03
