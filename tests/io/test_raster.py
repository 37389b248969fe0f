"""Density and occupancy maps as TopViewMap: kinds, ROS map.yaml geometry, limits, real maps."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from services.errors import InputError, LimitExceeded
from services.io.raster import read_ros_map_yaml, read_top_view, ros_transform, write_density_png, write_ros_map
from services.io.sniff import detect_input_kind
from tests.io.helpers import box_room


def _occupancy_image(height: int = 60, width: int = 80) -> np.ndarray:
    """Grey unknown outside, a white room inside a 2-px black wall, one grey-drawn partition."""
    image = np.full((height, width), 205, np.uint8)
    image[10:50, 10:70] = 0
    image[12:48, 12:68] = 254
    image[12:48, 39:41] = 150  # a partition drawn in grey (as in rendered floor maps)
    return image


def test_occupancy_map_without_yaml(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "map.png"), _occupancy_image())
    assert detect_input_kind(tmp_path / "map.png") == "occupancy"
    top = read_top_view(tmp_path / "map.png")
    assert top.kind == "occupancy" and top.density.dtype == np.float32 and top.shape == (60, 80)
    assert top.density[10, 30] == 1.0 and top.density[30, 40] == 1.0  # black wall and grey partition
    assert top.density[30, 20] == 0.0 and top.free[30, 20]
    assert top.unknown[2, 2] and not top.free[2, 2] and top.density[2, 2] == 0.0
    t = top.transform
    assert t.metres_per_pixel == 0.05
    # default origin: the lower-left image corner at (0, 0); pixel centres at integer coordinates
    np.testing.assert_allclose(t.to_metres(np.array([0.0, 59.0])), [0.025, 0.025])
    np.testing.assert_allclose(t.to_metres(np.array([-0.5, 59.5])), [0.0, 0.0])
    np.testing.assert_allclose(t.to_metres(np.array([79.5, -0.5])), [4.0, 3.0])


def test_occupancy_map_with_yaml_beside_and_given(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "floor.pgm"), _occupancy_image())
    (tmp_path / "floor.yaml").write_text(
        "image: floor.pgm\nresolution: 0.1\norigin: [-10.0, -5.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    assert detect_input_kind(tmp_path / "floor.yaml") == "occupancy"
    for top in (read_top_view(tmp_path / "floor.pgm"), read_top_view(tmp_path / "floor.yaml")):
        t = top.transform
        assert t.metres_per_pixel == 0.1 and (t.width, t.height) == (80, 60)
        np.testing.assert_allclose(t.to_metres(np.array([-0.5, 59.5])), [-10.0, -5.0])  # lower-left corner
        np.testing.assert_allclose(t.to_metres(np.array([79.5, -0.5])), [-2.0, 1.0])  # upper-right corner
        # the wall row 10 (from the top) is 49.5..50.5 pixels above the bottom edge
        wall_y = t.to_metres(np.array([30.0, 10.0]))[1]
        assert np.isclose(wall_y, -5.0 + (60 - 10 - 0.5) * 0.1)
    moved = tmp_path / "other.yaml"
    moved.write_text("image: floor.pgm\nresolution: 0.2\norigin: [1.0, 2.0, 0.0]\n")
    assert read_top_view(tmp_path / "floor.pgm", map_yaml=moved).transform.metres_per_pixel == 0.2


def test_ros_transform_round_trips_with_pixel_transform() -> None:
    t = ros_transform(0.05, 3.0, -2.0, 100, 40)
    uv = np.array([[0.0, 0.0], [99.0, 39.0], [12.3, 7.7]])
    np.testing.assert_allclose(t.to_pixels(t.to_metres(uv)), uv)
    np.testing.assert_allclose(t.to_metres(np.array([0.0, 39.0])), [3.025, -1.975])


def test_negate_flips_occupancy(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "neg.png"), 255 - _occupancy_image())
    (tmp_path / "neg.yaml").write_text("image: neg.png\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 1\n")
    top = read_top_view(tmp_path / "neg.png", kind="occupancy")
    assert top.density[10, 30] == 1.0 and top.free[30, 20]


def test_write_ros_map_round_trip(tmp_path: Path) -> None:
    occupied = np.zeros((30, 40), bool)
    occupied[5, 5:35] = True
    free = np.zeros_like(occupied)
    free[6:25, 5:35] = True
    t = ros_transform(0.05, -1.0, 2.0, 40, 30)
    yaml_path = write_ros_map(tmp_path / "m.pgm", occupied, free, t)
    assert yaml.safe_load(yaml_path.read_text())["origin"] == pytest.approx([-1.0, 2.0, 0.0])
    top = read_top_view(yaml_path)
    assert top.transform.to_dict() == pytest.approx(t.to_dict())
    np.testing.assert_array_equal(top.free, free)
    assert top.density[occupied].min() == 1.0


@pytest.mark.parametrize("bits", [8, 16])
def test_density_png(bits: int, tmp_path: Path) -> None:
    density = np.zeros((50, 60))
    density[10, 5:55] = 0.5
    density[10:40, 30] = 1.0
    write_density_png(tmp_path / "d.png", density * 0.8, bits=bits)  # max 0.8: renormalised to 1
    assert detect_input_kind(tmp_path / "d.png") == "density"
    top = read_top_view(tmp_path / "d.png", resolution_m=0.02)
    assert top.kind == "density" and top.free is None and top.unknown is None
    np.testing.assert_allclose(top.density, density, atol=2 / 255)
    assert top.transform.metres_per_pixel == 0.02


def test_density_npy_and_point_npy_kinds(tmp_path: Path) -> None:
    density = np.zeros((64, 64), np.float32)
    density[20, :] = 37.0  # raw counts
    np.save(tmp_path / "d.npy", density)
    assert detect_input_kind(tmp_path / "d.npy") == "density"
    top = read_top_view(tmp_path / "d.npy")
    assert top.density.max() == 1.0 and top.density[20, 3] == 1.0 and top.density[0, 0] == 0.0
    np.save(tmp_path / "p.npy", box_room(np.random.default_rng(0), per_m2=5.0))
    assert detect_input_kind(tmp_path / "p.npy") == "pointcloud"


def test_kind_override(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "map.png"), _occupancy_image())
    assert detect_input_kind(tmp_path / "map.png", override="density") == "density"
    top = read_top_view(tmp_path / "map.png", kind="density")
    assert top.kind == "density" and top.density[30, 20] == 1.0  # bright free space read as density
    with pytest.raises(InputError, match="unknown input kind"):
        detect_input_kind(tmp_path / "map.png", override="photo")  # type: ignore[arg-type]


def test_bad_maps(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "map.png"), _occupancy_image(200, 300))
    data = (tmp_path / "map.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="truncated or unreadable image"):
        read_top_view(tmp_path / "cut.png")
    with pytest.raises(LimitExceeded, match="300x200 pixels exceed the limit of 10,000"):
        read_top_view(tmp_path / "map.png", max_pixels=10_000)
    cv2.imwrite(str(tmp_path / "black.png"), np.zeros((20, 20), np.uint8))
    with pytest.raises(InputError, match="density map is empty"):
        read_top_view(tmp_path / "black.png")
    cv2.imwrite(str(tmp_path / "grey.png"), np.full((20, 20), 205, np.uint8))
    with pytest.raises(InputError, match="no walls"):
        read_top_view(tmp_path / "grey.png", kind="occupancy")
    (tmp_path / "bad.yaml").write_text("image: map.png\norigin: [0, 0, 0]\n")
    with pytest.raises(InputError, match="no 'resolution' key"):
        read_ros_map_yaml(tmp_path / "bad.yaml")
    (tmp_path / "neg.yaml").write_text("image: map.png\nresolution: -1\n")
    with pytest.raises(InputError, match="positive"):
        read_ros_map_yaml(tmp_path / "neg.yaml")
    np.save(tmp_path / "cube.npy", np.zeros((4, 4, 4)))
    with pytest.raises(InputError, match="2-D numeric array"):
        read_top_view(tmp_path / "cube.npy")


@pytest.mark.real_data
def test_real_occupancy_maps(real_data: Path) -> None:
    """IPA room-segmentation maps (LGPL, academic and non-commercial use), 0.05 m/px, no yaml."""
    maps = sorted((real_data / "occupancy_maps").glob("*.png"))
    assert maps
    for path in maps:
        assert detect_input_kind(path) == "occupancy", path.name
        top = read_top_view(path)
        grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        assert top.transform.metres_per_pixel == 0.05 and top.shape == grey.shape
        np.testing.assert_array_equal(top.free, grey > 205)  # ROS: p = (255 - v) / 255 < 0.196; 205 is unknown
        assert 0.01 < top.density.mean() < 0.15, path.name  # thin walls, not whole regions
        assert (top.density[grey < 90] == 1.0).all()  # every dark pixel is wall evidence
        _, labels = cv2.connectedComponents((top.density > 0).astype(np.uint8))
        near_free = cv2.dilate(top.free.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        touching = np.isin(labels, np.unique(labels[near_free & (labels > 0)]))
        assert touching[labels > 0].mean() > 0.99, path.name  # wall evidence bounds the free space
