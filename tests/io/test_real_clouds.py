"""The real PCD scans and the ScanNet .bin read with plausible extents, up axis and storeys.

Files: PointCloudLibrary/data tutorials (BSD) and the mmdetection3d ScanNet demo (ScanNet
terms of use, non-commercial research), read from ../shared/real_data, never copied.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.floorplan.levels import detect_storeys
from services.io.pointcloud import iter_points, read_points, scan_stats
from services.io.sniff import sniff_format

pytestmark = pytest.mark.real_data


@pytest.mark.parametrize("name", ["pcl_room_scan1.pcd", "pcl_room_scan2.pcd"])
def test_pcl_room_scans(real_data: Path, name: str) -> None:
    path = real_data / "pointclouds" / name
    assert sniff_format(path) == "pcd"
    pc = read_points(path)
    assert 100_000 < len(pc) < 120_000 and pc.rgb is None
    assert pc.up_axis == "z"
    extent = pc.xyz.max(axis=0) - pc.xyz.min(axis=0)
    assert 15 < extent[0] < 40 and 10 < extent[1] < 30 and 2.5 < extent[2] < 4.5  # one room, laser reach
    (storey,) = detect_storeys(pc.xyz[:, 2])
    assert storey.floor_detected and storey.ceiling_detected
    assert 2.4 < storey.height < 3.5  # an office room's floor-to-ceiling height


def test_scannet_bin(real_data: Path) -> None:
    path = real_data / "pointclouds" / "scannet_scene0000_00.bin"
    pc = read_points(path)  # 976,416 bytes divide by 24: x y z r g b
    assert len(pc) == 40_684 and pc.up_axis == "z"
    extent = pc.xyz.max(axis=0) - pc.xyz.min(axis=0)
    np.testing.assert_allclose(extent, [8.4, 8.7, 3.0], atol=0.1)
    assert pc.rgb is not None and pc.rgb.std() > 10  # real colours, not a constant
    (storey,) = detect_storeys(pc.xyz[:, 2])
    assert abs(storey.floor_z) < 0.1 and storey.floor_detected
    assert not storey.ceiling_detected and 2.8 < storey.ceiling_z < 3.1  # ScanNet meshes have no ceilings
    stats = scan_stats(path)
    assert stats.n_points == len(pc) and stats.up_axis_detected
    assert sum(len(c) for c in iter_points(path, chunk_size=10_000)) == len(pc)
