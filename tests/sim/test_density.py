"""The shared density map: framing, exact pixel <-> metre transform, chunking, limits."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.errors import InputError, LimitExceeded
from services.floorplan.density import density_map, fit_transform, points_bounds
from services.floorplan.transform import PixelTransform


@pytest.fixture
def cloud() -> np.ndarray:
    rng = np.random.default_rng(3)
    points = rng.uniform([2.0, -5.0, 0.0], [14.0, 1.0, 3.0], size=(20_000, 3)).astype(np.float32)
    points[:500, 0] = 2.0  # a dense "wall" at x = 2
    return points


def test_fixed_size_frame_is_square_centred_with_margin(cloud: np.ndarray) -> None:
    dmap = density_map(cloud, size=256, margin=0.1)
    t = dmap.transform
    assert dmap.image.shape == (256, 256) and dmap.image.dtype == np.float32
    assert dmap.image.min() >= 0.0 and dmap.image.max() == pytest.approx(1.0)
    xmin, ymin, xmax, ymax = points_bounds(cloud)
    # the longer side (x, 12 m) spans 1 / 1.2 of the frame: 10 % margin on each side
    assert t.metres_per_pixel == pytest.approx((xmax - xmin) * 1.2 / 255)
    uv = t.to_pixels(np.array([[xmin, ymax], [xmax, ymin]]))
    assert uv[0, 0] == pytest.approx(255 * 0.1 / 1.2) and uv[1, 0] == pytest.approx(255 * 1.1 / 1.2)
    # centred on the short axis too, same scale (aspect preserved)
    assert (uv[0, 1] + uv[1, 1]) / 2 == pytest.approx(127.5)
    assert (uv[1, 1] - uv[0, 1]) / (uv[1, 0] - uv[0, 0]) == pytest.approx((ymax - ymin) / (xmax - xmin))
    assert dmap.points == len(cloud) and dmap.dropped == 0 and dmap.counts.sum() == len(cloud)


def test_pixel_centres_map_back_to_metres_exactly(cloud: np.ndarray) -> None:
    t = density_map(cloud, resolution_m=0.05).transform
    uv = np.array([[0, 0], [t.width - 1, t.height - 1], [17, 42]], dtype=float)
    assert np.allclose(t.to_pixels(t.to_metres(uv)), uv, atol=1e-9)
    assert PixelTransform.from_dict(t.to_dict()) == t
    # a point at a pixel centre lands in that pixel (row v, column u)
    centre = t.to_metres(np.array([[17.0, 42.0]]))
    single = density_map(centre, transform=t, percentile=None)
    assert single.counts[42, 17] == 1 and single.counts.sum() == 1
    # and so do points anywhere within half a pixel of it
    offsets = np.array([[0.49, 0.49], [-0.49, -0.49], [0.49, -0.49]]) * t.metres_per_pixel
    assert density_map(centre + offsets, transform=t).counts[42, 17] == 3


def test_fixed_resolution_grows_with_the_floor_and_has_a_limit() -> None:
    small = fit_transform((0, 0, 10, 5), resolution_m=0.05)
    large = fit_transform((0, 0, 40, 5), resolution_m=0.05)
    assert small.metres_per_pixel == large.metres_per_pixel == 0.05
    assert large.width > 3 * small.width
    assert large.height - small.height == pytest.approx(2 * 0.1 * (40 - 10) / 0.05, abs=1)  # same relative margin
    assert small.width * 0.05 >= 10 * 1.2 - 1e-9  # margin of 10 % of the long side on each side
    with pytest.raises(LimitExceeded, match="pixels per side"):
        fit_transform((0, 0, 1000, 10), resolution_m=0.05, max_side=4096)


def test_chunked_equals_one_shot(cloud: np.ndarray) -> None:
    one = density_map(cloud, size=128)
    pieces = np.array_split(cloud, 7)
    listed = density_map(pieces, size=128)
    called = density_map(lambda: iter(pieces), size=128)
    streamed = density_map(iter(pieces), size=128, bounds=points_bounds(cloud))
    for other in (listed, called, streamed):
        assert other.transform == one.transform
        assert np.array_equal(other.counts, one.counts) and np.array_equal(other.image, one.image)


def test_given_transform_drops_outside_and_non_finite_points(cloud: np.ndarray) -> None:
    t = fit_transform((2.0, -5.0, 8.0, 1.0), size=64, margin=0.0)
    bad = np.vstack([cloud, [[np.nan, 0, 0], [np.inf, 1, 1]]])
    dmap = density_map(bad, transform=t)
    inside = (cloud[:, 0] <= 8.0 + t.metres_per_pixel / 2).sum()
    assert dmap.points == inside and dmap.dropped == len(bad) - inside


def test_normalisation_is_robust_to_an_outlier_pixel(cloud: np.ndarray) -> None:
    spiky = np.vstack([cloud, np.repeat(cloud[:1], 100_000, axis=0)])
    robust = density_map(spiky, size=64)
    by_max = density_map(spiky, size=64, percentile=None)
    wall = robust.transform.to_pixels(np.array([[2.0, -2.0]]))[0].round().astype(int)
    assert robust.image[wall[1], wall[0]] > 10 * by_max.image[wall[1], wall[0]]
    assert robust.image.max() == 1.0


def test_z_range_keeps_one_storey() -> None:
    lower = np.column_stack([np.zeros(10), np.zeros(10), np.full(10, 1.0)])
    upper = np.column_stack([np.full(5, 3.0), np.full(5, 3.0), np.full(5, 4.0)])
    dmap = density_map(np.vstack([lower, upper]), size=32, z_range=(0.0, 2.5))
    assert dmap.points == 10 and dmap.dropped == 5


@pytest.mark.parametrize(
    "points, kwargs",
    [
        (np.zeros((0, 3)), {"size": 64}),
        (np.full((4, 3), np.nan), {"size": 64}),
        (np.zeros((5,)), {"size": 64}),
        (np.zeros((5, 3)), {}),
        (np.zeros((5, 3)), {"size": 64, "resolution_m": 0.1}),
        (iter([np.zeros((5, 3))]), {"size": 64}),
    ],
)
def test_bad_input_is_an_input_error(points, kwargs) -> None:
    with pytest.raises(InputError):
        density_map(points, **kwargs)


def test_height_bins_make_walls_bright_whatever_the_floor_density() -> None:
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(0, 0.04, 5000), rng.uniform(0, 0.04, 5000), np.zeros(5000)])
    wall = np.column_stack([np.full(300, 2.0), np.full(300, 2.0), np.linspace(0, 2.95, 300)])
    points = np.vstack([floor, wall, [[4.0, 4.0, 0.0]]])
    t = fit_transform((0, 0, 4, 4), size=64)
    by_points = density_map(points, transform=t, percentile=None)
    by_height = density_map(points, transform=t, percentile=None, z_bin_m=0.1)
    floor_px, wall_px = (t.to_pixels(np.array([p]))[0].round().astype(int)[::-1] for p in ([0.02, 0.02], [2.0, 2.0]))
    assert by_points.counts[tuple(floor_px)] > by_points.counts[tuple(wall_px)]
    assert by_height.counts[tuple(wall_px)] == 30 and by_height.counts[tuple(floor_px)] == 1
    assert by_height.image[tuple(wall_px)] == 1.0 and by_height.points == len(points)
    chunked = density_map(np.array_split(points, 3), transform=t, z_bin_m=0.1)
    assert np.array_equal(chunked.counts, by_height.counts)


def test_height_bins_have_a_memory_limit() -> None:
    points = np.array([[0.0, 0.0, 0.0], [100.0, 100.0, 500.0]])
    with pytest.raises(LimitExceeded, match="height bins"):
        density_map(points, resolution_m=0.05, z_bin_m=0.01)
    with pytest.raises(InputError, match="z_range"):
        density_map(iter([points]), transform=fit_transform((0, 0, 1, 1), size=8), z_bin_m=0.1)


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(1, 400),
    cuts=st.lists(st.integers(0, 400), max_size=5),
    size=st.integers(2, 64),
    seed=st.integers(0, 2**16),
)
def test_any_chunking_gives_the_same_map(n: int, cuts: list[int], size: int, seed: int) -> None:
    points = np.random.default_rng(seed).normal(0, 5, (n, 2))
    pieces = np.split(points, sorted(c for c in cuts if c <= n))
    one = density_map(points, size=size)
    many = density_map(pieces, size=size)
    assert one.transform == many.transform and np.array_equal(one.counts, many.counts)
    assert one.counts.sum() == n and one.dropped == 0  # the fitted frame shows every point
