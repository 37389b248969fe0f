"""Bad point-cloud input gives an InputError or LimitExceeded naming the problem, never a traceback."""

from __future__ import annotations

from pathlib import Path

import laspy
import numpy as np
import pye57
import pytest
from plyfile import PlyData, PlyElement

from services.errors import InputError, LimitExceeded
from services.io.pointcloud import NonFinitePointsWarning, iter_points, read_points, scan_stats
from services.io.sniff import sniff_format
from tests.io.helpers import box_room, write_pcd


@pytest.fixture(scope="module")
def room() -> np.ndarray:
    return box_room(np.random.default_rng(2), per_m2=15.0).astype(np.float32)


def _cut(path: Path, keep: float) -> Path:
    data = path.read_bytes()
    cut = path.with_name("cut_" + path.name)
    cut.write_bytes(data[: int(len(data) * keep)])
    return cut


def _write_las(path: Path, xyz: np.ndarray) -> None:
    las = laspy.LasData(laspy.LasHeader(point_format=0, version="1.2"))
    las.header.scales = np.array([0.001] * 3)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.write(str(path))


def test_missing_and_empty_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        read_points(tmp_path / "absent.ply")
    (tmp_path / "empty.ply").write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        read_points(tmp_path / "empty.ply")


def test_no_points(tmp_path: Path) -> None:
    vertex = np.empty(0, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    PlyData([PlyElement.describe(vertex, "vertex")]).write(str(tmp_path / "none.ply"))
    with pytest.raises(InputError, match="no points"):
        read_points(tmp_path / "none.ply")
    with pytest.raises(InputError, match="no points"):
        list(iter_points(tmp_path / "none.ply", up_axis="z"))


def test_non_finite_points_are_dropped_and_counted(tmp_path: Path, room: np.ndarray) -> None:
    xyz = room.copy()
    xyz[::10, 0] = np.nan
    xyz[5::50, 2] = np.inf
    bad = int((~np.isfinite(xyz).all(axis=1)).sum())
    np.save(tmp_path / "nan.npy", xyz)
    with pytest.warns(NonFinitePointsWarning, match=f"dropped {bad:,} of {len(xyz):,}"):
        pc = read_points(tmp_path / "nan.npy", up_axis="z")
    assert len(pc) == len(xyz) - bad and pc.n_nonfinite == bad and np.isfinite(pc.xyz).all()
    with pytest.warns(NonFinitePointsWarning):
        assert scan_stats(tmp_path / "nan.npy").n_nonfinite == bad


def test_all_non_finite_is_an_error(tmp_path: Path) -> None:
    np.save(tmp_path / "allnan.npy", np.full((100, 3), np.nan, np.float32))
    with pytest.raises(InputError, match="all 100 points have NaN"):
        read_points(tmp_path / "allnan.npy")


def test_single_plane_is_an_error(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    flat = np.column_stack([rng.random(2000) * 5, rng.random(2000) * 4, np.full(2000, 1.2)]).astype(np.float32)
    np.save(tmp_path / "flat.npy", flat)
    with pytest.raises(InputError, match="single plane.*no floor, ceiling or walls"):
        read_points(tmp_path / "flat.npy")
    with pytest.raises(InputError, match="single plane"):
        list(iter_points(tmp_path / "flat.npy", up_axis="z"))
    tilted = flat @ np.array([[1, 0, 0], [0, 0.6, 0.8], [0, -0.8, 0.6]], np.float32)  # a sloping plane
    np.save(tmp_path / "tilted.npy", tilted)
    with pytest.raises(InputError, match="single plane"):
        scan_stats(tmp_path / "tilted.npy")


def test_unrecognised_content_and_lying_suffix(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    (tmp_path / "noise.las").write_bytes(bytes(rng.integers(0, 256, 5000, dtype=np.uint8)))
    with pytest.raises(InputError, match="unrecognised format"):
        read_points(tmp_path / "noise.las")
    (tmp_path / "prose.xyz").write_text("this is not\na point cloud at all\n")
    with pytest.raises(InputError, match="unrecognised format"):
        read_points(tmp_path / "prose.xyz")
    (tmp_path / "doc.ply").write_bytes(b"PK\x03\x04" + bytes(200))
    with pytest.raises(InputError, match="zip"):
        read_points(tmp_path / "doc.ply")


def test_image_is_not_a_point_cloud(tmp_path: Path) -> None:
    import cv2

    cv2.imwrite(str(tmp_path / "map.png"), np.zeros((10, 10), np.uint8))
    (tmp_path / "map.png").rename(tmp_path / "map.ply")
    assert sniff_format(tmp_path / "map.ply") == "png"
    with pytest.raises(InputError, match="png file is not a point cloud"):
        read_points(tmp_path / "map.ply")


def test_truncated_binary_ply(tmp_path: Path, room: np.ndarray) -> None:
    vertex = np.empty(len(room), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    vertex["x"], vertex["y"], vertex["z"] = room.T
    PlyData([PlyElement.describe(vertex, "vertex")]).write(str(tmp_path / "r.ply"))
    with pytest.raises(InputError, match="PLY"):
        read_points(_cut(tmp_path / "r.ply", 0.6), up_axis="z")
    with pytest.raises(InputError, match="end_header"):
        read_points(_cut(tmp_path / "r.ply", 0.001), up_axis="z")


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_truncated_las_and_laz(tmp_path: Path, room: np.ndarray, suffix: str) -> None:
    _write_las(tmp_path / f"r{suffix}", room)
    with pytest.raises(InputError, match="truncated|malformed"):
        read_points(_cut(tmp_path / f"r{suffix}", 0.5), up_axis="z")
    with pytest.raises(InputError, match="LAS"):
        read_points(_cut(tmp_path / f"r{suffix}", 0.02), up_axis="z")


@pytest.mark.parametrize("data", ["ascii", "binary", "binary_compressed"])
def test_truncated_pcd(tmp_path: Path, room: np.ndarray, data: str) -> None:
    write_pcd(tmp_path / "r.pcd", room[:3000], None, data)
    with pytest.raises(InputError, match="PCD|truncated|line"):
        read_points(_cut(tmp_path / "r.pcd", 0.7), up_axis="z")


def test_pcd_header_without_data_line(tmp_path: Path) -> None:
    (tmp_path / "h.pcd").write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n")
    with pytest.raises(InputError, match="no DATA line"):
        read_points(tmp_path / "h.pcd")


def test_truncated_e57(tmp_path: Path, room: np.ndarray) -> None:
    e57 = pye57.E57(str(tmp_path / "r.e57"), mode="w")
    e57.write_scan_raw({"cartesianX": room[:, 0].astype(float), "cartesianY": room[:, 1].astype(float),
                        "cartesianZ": room[:, 2].astype(float)})  # fmt: skip
    e57.close()
    with pytest.raises(InputError, match="E57"):
        read_points(_cut(tmp_path / "r.e57", 0.5), up_axis="z")


def test_truncated_npy_and_bin(tmp_path: Path, room: np.ndarray) -> None:
    np.save(tmp_path / "r.npy", room)
    with pytest.raises(InputError, match="NPY"):
        read_points(_cut(tmp_path / "r.npy", 0.5), up_axis="z")
    (tmp_path / "r.bin").write_bytes(room.astype("<f4").tobytes()[:-5])
    with pytest.raises(InputError, match="6 nor 3 values|whole number"):
        read_points(tmp_path / "r.bin", up_axis="z")
    with pytest.raises(InputError, match="whole number"):
        read_points(tmp_path / "r.bin", up_axis="z", fields=("x", "y", "z", "i"))


def test_text_with_cut_or_bad_rows(tmp_path: Path, room: np.ndarray) -> None:
    lines = [f"{x:.4f} {y:.4f} {z:.4f}" for x, y, z in room]
    (tmp_path / "cut.xyz").write_text("\n".join(lines[:500]) + "\n1.0 2.0")
    with pytest.raises(InputError, match=r"line 501: 2 values where 3"):
        read_points(tmp_path / "cut.xyz", up_axis="z")
    (tmp_path / "word.xyz").write_text("\n".join(lines[:500]) + "\n1.0 oops 3.0\n")
    with pytest.raises(InputError, match="line 501: a value is not a number"):
        read_points(tmp_path / "word.xyz", up_axis="z")


def test_absurd_extent_is_a_limit(tmp_path: Path, room: np.ndarray) -> None:
    far = np.vstack([room, [[20_000.0, 0.0, 1.0]]]).astype(np.float32)
    np.save(tmp_path / "far.npy", far)
    with pytest.raises(LimitExceeded, match="span 20,000 m.*10,000 m"):
        read_points(tmp_path / "far.npy", up_axis="z")
    np.save(tmp_path / "mm.npy", (room * 1000.0).astype(np.float32))
    with pytest.raises(LimitExceeded, match="wrong units"):
        read_points(tmp_path / "mm.npy", up_axis="z", max_extent_m=100.0)


def test_too_many_points_is_a_limit(tmp_path: Path, room: np.ndarray) -> None:
    np.save(tmp_path / "r.npy", room)
    with pytest.raises(LimitExceeded, match=f"{len(room):,} points exceed the limit of 1,000"):
        read_points(tmp_path / "r.npy", max_points=1000)
    np.savetxt(tmp_path / "r.xyz", room, fmt="%.4f")  # no header count: checked while streaming
    with pytest.raises(LimitExceeded, match="more than 1,000 points"):
        list(iter_points(tmp_path / "r.xyz", up_axis="z", max_points=1000, chunk_size=256))


def test_unknown_options(tmp_path: Path, room: np.ndarray) -> None:
    np.save(tmp_path / "r.npy", room)
    with pytest.raises(InputError, match="unknown units"):
        read_points(tmp_path / "r.npy", units="furlong")
    with pytest.raises(InputError, match="unknown up axis"):
        read_points(tmp_path / "r.npy", up_axis="w")
    with pytest.raises(InputError, match="N x 3"):
        np.save(tmp_path / "flat.npy", np.zeros((10, 2)))
        read_points(tmp_path / "flat.npy")
