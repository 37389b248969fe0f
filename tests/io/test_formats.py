"""Every point-cloud format round-trips, and formats are recognised by content, not suffix."""

from __future__ import annotations

import shutil
from pathlib import Path

import laspy
import numpy as np
import pye57
import pytest
from plyfile import PlyData, PlyElement

from services.io.formats.lzf import lzf_decompress
from services.io.ply import write_ply
from services.io.pointcloud import iter_points, read_points, scan_bounds, scan_stats
from services.io.sniff import sniff_format
from tests.io.helpers import box_room, lzf_compress, write_pcd


@pytest.fixture(scope="module")
def cloud() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    xyz = box_room(rng, per_m2=20.0).astype(np.float32)
    rgb = rng.integers(0, 256, (len(xyz), 3)).astype(np.uint8)
    return xyz, rgb


def _ply(path: Path, xyz: np.ndarray, rgb: np.ndarray, text: bool) -> None:
    vertex = np.empty(len(xyz), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"),
                                       ("blue", "u1")])  # fmt: skip
    for i, name in enumerate("xyz"):
        vertex[name] = xyz[:, i]
    for i, name in enumerate(("red", "green", "blue")):
        vertex[name] = rgb[:, i]
    PlyData([PlyElement.describe(vertex, "vertex")], text=text).write(str(path))


def _las(path: Path, xyz: np.ndarray, rgb: np.ndarray) -> None:
    header = laspy.LasHeader(point_format=2, version="1.2")
    header.scales = np.array([0.0001] * 3)
    header.offsets = xyz.min(axis=0).astype(np.float64)
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.red, las.green, las.blue = (rgb[:, i].astype(np.uint16) * 257 for i in range(3))
    las.write(str(path))


def _e57(path: Path, xyz: np.ndarray, rgb: np.ndarray) -> None:
    e57 = pye57.E57(str(path), mode="w")
    half = len(xyz) // 2
    for part in (slice(0, half), slice(half, None)):
        e57.write_scan_raw({
            "cartesianX": xyz[part, 0].astype(np.float64), "cartesianY": xyz[part, 1].astype(np.float64),
            "cartesianZ": xyz[part, 2].astype(np.float64), "colorRed": rgb[part, 0], "colorGreen": rgb[part, 1],
            "colorBlue": rgb[part, 2],
        })  # fmt: skip
    e57.close()


def _text(path: Path, xyz: np.ndarray, rgb: np.ndarray, style: str) -> None:
    table = np.hstack([xyz.astype(np.float64), rgb.astype(np.float64)])
    if style == "xyz":  # plain x y z
        np.savetxt(path, xyz, fmt="%.6f")
    elif style == "csv":  # comma separated with a header of names
        np.savetxt(path, table, fmt=["%.6f"] * 3 + ["%d"] * 3, delimiter=",", header="X,Y,Z,R,G,B", comments="//")
    else:  # PTS: count line, then x y z intensity r g b
        intensity = np.full((len(xyz), 1), -500.0)
        body = np.hstack([xyz, intensity, rgb])
        np.savetxt(path, body, fmt=["%.6f"] * 3 + ["%d"] * 4, header=str(len(xyz)), comments="")


WRITERS = {
    "ply_ascii": (".ply", lambda p, x, c: _ply(p, x, c, True), "ply", 1e-5, True),
    "ply_binary": (".ply", lambda p, x, c: _ply(p, x, c, False), "ply", 0, True),
    "ply_shared_writer": (".ply", lambda p, x, c: write_ply(p, x, c), "ply", 0, True),
    "las": (".las", _las, "las", 1e-4, True),
    "laz": (".laz", _las, "laz", 1e-4, True),
    "e57": (".e57", _e57, "e57", 1e-6, True),
    "pcd_ascii": (".pcd", lambda p, x, c: write_pcd(p, x, c, "ascii"), "pcd", 1e-6, True),
    "pcd_binary": (".pcd", lambda p, x, c: write_pcd(p, x, c, "binary"), "pcd", 0, True),
    "pcd_binary_compressed": (".pcd", lambda p, x, c: write_pcd(p, x, c, "binary_compressed"), "pcd", 0, True),
    "xyz": (".xyz", lambda p, x, c: _text(p, x, c, "xyz"), "text", 1e-6, False),
    "txt_csv_header": (".txt", lambda p, x, c: _text(p, x, c, "csv"), "text", 1e-6, True),
    "pts": (".pts", lambda p, x, c: _text(p, x, c, "pts"), "text", 1e-6, True),
    "npy": (".npy", lambda p, x, c: np.save(p, np.hstack([x, c.astype(np.float32)])), "npy", 0, True),
    "npz": (".npz", lambda p, x, c: np.savez(p, points=x, colors=c), "npz", 0, True),
    "bin": (".bin", lambda p, x, c: np.hstack([x, c.astype(np.float32)]).astype("<f4").tofile(p), "bin", 0, True),
}


@pytest.mark.parametrize("name", sorted(WRITERS))
def test_round_trip(name: str, tmp_path: Path, cloud: tuple[np.ndarray, np.ndarray]) -> None:
    suffix, write, fmt, tol, has_rgb = WRITERS[name]
    xyz, rgb = cloud
    path = tmp_path / f"cloud{suffix}"
    write(path, xyz, rgb)
    assert sniff_format(path) == fmt
    pc = read_points(path, up_axis="z")
    assert pc.format == fmt and pc.xyz.dtype == np.float32 and pc.xyz.shape == xyz.shape
    np.testing.assert_allclose(pc.xyz, xyz, atol=tol + 1e-6)
    if has_rgb:
        np.testing.assert_array_equal(pc.rgb, rgb)
    else:
        assert pc.rgb is None
    chunks = list(iter_points(path, chunk_size=700, up_axis="z"))
    assert max(len(c) for c in chunks) <= 700
    np.testing.assert_array_equal(np.concatenate(chunks), pc.xyz)


@pytest.mark.parametrize("name", ["ply_binary", "las", "pcd_binary_compressed", "npy", "txt_csv_header", "e57"])
def test_suffix_that_lies_is_read_by_content(name: str, tmp_path: Path, cloud: tuple[np.ndarray, np.ndarray]) -> None:
    suffix, write, fmt, tol, _ = WRITERS[name]
    xyz, rgb = cloud
    honest = tmp_path / f"honest{suffix}"
    write(honest, xyz, rgb)
    liar = tmp_path / ("liar.ply" if suffix != ".ply" else "liar.las")
    shutil.copy(honest, liar)
    assert sniff_format(liar) == fmt
    np.testing.assert_allclose(read_points(liar, up_axis="z").xyz, xyz, atol=tol + 1e-6)


def test_units_scale_to_metres(tmp_path: Path, cloud: tuple[np.ndarray, np.ndarray]) -> None:
    xyz, _ = cloud
    np.save(tmp_path / "mm.npy", xyz * 1000.0)
    np.save(tmp_path / "ft.npy", xyz / 0.3048)
    np.testing.assert_allclose(read_points(tmp_path / "mm.npy", up_axis="z", units="mm").xyz, xyz, atol=1e-4)
    np.testing.assert_allclose(read_points(tmp_path / "ft.npy", up_axis="z", units="ft").xyz, xyz, atol=1e-4)


def test_raw_bin_stride_from_fields(tmp_path: Path, cloud: tuple[np.ndarray, np.ndarray]) -> None:
    xyz, _ = cloud
    kitti = np.hstack([xyz, np.ones((len(xyz), 1), np.float32)]).astype("<f4")
    path = tmp_path / "velodyne.bin"
    kitti.tofile(path)
    pc = read_points(path, up_axis="z", fields=("x", "y", "z", "intensity"))
    np.testing.assert_array_equal(pc.xyz, xyz)
    assert pc.rgb is None


def test_lzf_round_trip_with_overlapping_references() -> None:
    rng = np.random.default_rng(1)
    data = bytes(rng.integers(0, 4, 5000, dtype=np.uint8)) + b"ab" * 400 + bytes(3000) + b"xyz" * 5
    packed = lzf_compress(data)
    assert len(packed) < len(data)
    assert lzf_decompress(packed, len(data)) == data


def test_scan_stats_bounds_and_counts(tmp_path: Path, cloud: tuple[np.ndarray, np.ndarray]) -> None:
    xyz, _ = cloud
    np.save(tmp_path / "c.npy", xyz)
    stats = scan_stats(tmp_path / "c.npy", chunk_size=500)
    assert stats.n_points == len(xyz) and stats.n_nonfinite == 0
    assert stats.up_axis == "z" and stats.up_axis_detected
    np.testing.assert_allclose(stats.bounds_min, xyz.min(axis=0), atol=1e-6)
    np.testing.assert_allclose(stats.bounds_max, xyz.max(axis=0), atol=1e-6)


def test_georeferenced_las_keeps_millimetres(tmp_path: Path, cloud: tuple[np.ndarray, np.ndarray]) -> None:
    xyz, rgb = cloud
    utm = xyz.astype(np.float64) + [512_345.678, 5_412_345.678, 312.5]  # float32 would keep only 0.5 m here
    _las(tmp_path / "utm.las", utm, rgb)
    pc = read_points(tmp_path / "utm.las", up_axis="z")
    np.testing.assert_allclose(pc.offset, [512_300.0, 5_412_300.0, 0.0])
    np.testing.assert_allclose(pc.xyz.astype(np.float64) + pc.offset, utm, atol=2e-4)
    stats = scan_stats(tmp_path / "utm.las", up_axis="z")
    np.testing.assert_allclose(stats.offset, pc.offset)
    np.testing.assert_allclose(stats.bounds_min + stats.offset, utm.min(axis=0), atol=2e-4)
    streamed = np.concatenate(list(iter_points(tmp_path / "utm.las", up_axis="z", chunk_size=999)))
    np.testing.assert_array_equal(streamed, pc.xyz)


def test_ascii_ply_mesh_streams_only_its_vertices(tmp_path: Path, cloud: tuple[np.ndarray, np.ndarray]) -> None:
    xyz, _ = cloud
    vertex = np.empty(len(xyz), dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    vertex["x"], vertex["y"], vertex["z"] = xyz.T
    faces = np.empty(2, dtype=[("vertex_indices", "i4", (3,))])
    faces["vertex_indices"] = [[0, 1, 2], [2, 3, 4]]
    elements = [PlyElement.describe(vertex, "vertex"), PlyElement.describe(faces, "face")]
    PlyData(elements, text=True, comments=["exported by a phone"]).write(str(tmp_path / "mesh.ply"))
    chunks = list(iter_points(tmp_path / "mesh.ply", up_axis="z", chunk_size=300))
    np.testing.assert_allclose(np.concatenate(chunks), xyz, atol=1e-6)


def test_scan_bounds(tmp_path: Path, cloud: tuple[np.ndarray, np.ndarray]) -> None:
    xyz, _ = cloud
    x, y, z = xyz.T
    np.save(tmp_path / "yup.npy", np.column_stack([x, z, -y]))  # stored y up
    lo, hi = scan_bounds(tmp_path / "yup.npy")
    np.testing.assert_allclose(lo, xyz.min(axis=0), atol=1e-6)
    np.testing.assert_allclose(hi, xyz.max(axis=0), atol=1e-6)
