"""Soft winding-number rasteriser: accuracy against an exact fill, orientation, holes, gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
import torch
from shapely.geometry import Polygon

from services.engine.refine import refine
from services.engine.render import (
    BoxMasks,
    coverage,
    index_image,
    rasterize,
    rasterize_boxes,
    rasterize_full,
)
from services.errors import InputError, LimitExceeded

SIZE = 96
SUPER = 4


def exact_coverage(rings: list[np.ndarray], size: int = SIZE) -> np.ndarray:
    """Per-pixel covered fraction: exact point-in-polygon (shapely) on a 4x supersampled grid."""
    poly = Polygon(rings[0], rings[1:])
    shapely.prepare(poly)
    # Pixel (u, v) spans [u - 0.5, u + 0.5]; sub-sample j has its centre at (j + 0.5) / SUPER - 0.5.
    sub = (np.arange(size * SUPER) + 0.5) / SUPER - 0.5
    uu, vv = np.meshgrid(sub, sub)
    inside = shapely.contains_xy(poly, uu.ravel(), vv.ravel()).reshape(size * SUPER, size * SUPER)
    return inside.reshape(size, SUPER, size, SUPER).mean(axis=(1, 3))


def fill_iou(soft: torch.Tensor, rings: list[np.ndarray]) -> float:
    """IoU of the 0.5-thresholded soft mask and the exact fill (covered > half).

    Pixels covered exactly half (8 of 16 sub-samples) are undecidable on a 4x grid and left out.
    """
    cov = exact_coverage(rings, soft.shape[-1])
    keep = cov != 0.5
    return iou(soft.numpy()[keep] > 0.5, cov[keep] > 0.5)


def random_polygon(rng: np.random.Generator, convex: bool) -> np.ndarray:
    """A simple polygon with 3-16 vertices inside the SIZE x SIZE image."""
    n = int(rng.integers(3, 17))
    centre = rng.uniform(40, 56, 2)
    if convex:
        while True:
            angles = np.sort(rng.uniform(0, 2 * np.pi, n))
            pts = centre + rng.uniform(20, 36) * np.stack([np.cos(angles), np.sin(angles)], 1)
            if Polygon(pts).is_valid and Polygon(pts).area > 600:
                return pts
    while True:  # star-shaped: simple, concave for most draws
        angles = np.sort(rng.uniform(0, 2 * np.pi, n))
        radii = rng.uniform(12, 38, n)
        pts = centre + radii[:, None] * np.stack([np.cos(angles), np.sin(angles)], 1)
        poly = Polygon(pts)
        if poly.is_valid and poly.area > 600:
            return pts


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def test_matches_exact_fill_on_200_random_polygons() -> None:
    rng = np.random.default_rng(7)
    polys = [random_polygon(rng, convex=k % 2 == 0) for k in range(200)]
    assert sum(not Polygon(p).convex_hull.equals(Polygon(p)) for p in polys) >= 80  # concave ones are tested
    masks = rasterize([[torch.tensor(p, dtype=torch.float32)] for p in polys], SIZE, SIZE)
    scores = [fill_iou(masks[k], [p]) for k, p in enumerate(polys)]
    assert min(scores) >= 0.98, f"worst IoU {min(scores):.4f} (polygon {int(np.argmin(scores))})"


def test_clockwise_renders_like_counter_clockwise() -> None:
    rng = np.random.default_rng(3)
    pts = torch.tensor(random_polygon(rng, convex=False), dtype=torch.float32)
    ccw, cw = rasterize([[pts], [pts.flip(0)]], SIZE, SIZE)
    assert torch.allclose(ccw, cw, atol=1e-6)
    assert ccw.sum() > 100


@pytest.mark.parametrize("flip_exterior", [False, True])
@pytest.mark.parametrize("flip_hole", [False, True])
def test_hole_is_empty_whatever_the_ring_orientation(flip_exterior: bool, flip_hole: bool) -> None:
    outer = np.array([[8.3, 8.1], [85.2, 8.4], [85.6, 84.7], [8.1, 85.3]])
    inner = np.array([[30.4, 28.2], [60.6, 29.3], [61.2, 62.5], [28.7, 60.8]])
    ext = torch.tensor(outer[::-1].copy() if flip_exterior else outer, dtype=torch.float32)
    hole = torch.tensor(inner[::-1].copy() if flip_hole else inner, dtype=torch.float32)
    mask = rasterize([[ext, hole]], SIZE, SIZE)[0]
    assert mask[45, 45] < 0.02 and mask[14, 14] > 0.98
    assert fill_iou(mask, [outer, inner]) >= 0.98


def test_hole_vertices_receive_gradients() -> None:
    ext = torch.tensor([[8.3, 8.1], [55.2, 8.4], [55.6, 54.7], [8.1, 55.3]], requires_grad=True)
    hole = torch.tensor([[22.4, 20.2], [40.6, 21.3], [41.2, 42.5], [20.7, 40.8]], requires_grad=True)
    rasterize([[ext, hole]], SIZE, SIZE)[0].sum().backward()
    assert hole.grad is not None and hole.grad.abs().sum() > 0
    # Growing the hole shrinks the area: the gradient points the hole's vertices inwards.
    centre = hole.detach().mean(0)
    assert ((hole.detach() - centre) * hole.grad).sum() < 0


def test_box_version_equals_full_image_inside_the_box() -> None:
    pts = torch.tensor([[10.2, 12.7], [30.5, 9.8], [26.1, 20.3], [33.4, 31.9], [12.6, 28.8]], dtype=torch.float64)
    fast = rasterize([[pts]], 40, 44, pad=3)[0]
    full = rasterize_full([[pts]], 40, 44)[0]
    inside = fast > 0
    assert inside.sum() > 300
    assert torch.allclose(fast[inside], full[inside], atol=1e-10)
    assert full[~inside].max() < 0.2  # only the soft tail is cut off outside the padded box


def test_gradcheck_rasteriser_float64() -> None:
    a = torch.tensor([[3.3, 2.6], [13.7, 3.1], [9.2, 6.4], [12.6, 11.2], [2.8, 10.7]], dtype=torch.float64)
    b = torch.tensor([[6.4, 5.3], [10.1, 5.9], [8.2, 9.3]], dtype=torch.float64)
    a.requires_grad_(True)
    b.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x, y: rasterize([[x], [y]], 15, 17, unit=16.0), (a, b))
    assert torch.autograd.gradcheck(lambda x, y: index_image(rasterize_boxes([[x], [y]], 15, 17, unit=16.0)), (a, b))


def test_float32_default_and_device_follows_input() -> None:
    pts = torch.tensor([[3.0, 3.0], [12.0, 3.5], [11.0, 12.0]])
    out = rasterize([[pts]], 16, 16)
    assert out.dtype == torch.float32 and out.device == pts.device
    if torch.cuda.is_available():
        gpu = rasterize([[pts.cuda()]], 16, 16)
        assert gpu.device.type == "cuda" and torch.allclose(gpu.cpu(), out, atol=1e-5)


def test_index_image_and_coverage() -> None:
    base = torch.tensor([[1.6, 1.6], [10.4, 1.6], [10.4, 10.4], [1.6, 10.4]])
    sq = [base + torch.tensor([dx, 0.0]) for dx in (0, 12)]
    boxes = rasterize_boxes([[s] for s in sq], 14, 30)
    dense = boxes.dense()
    f = index_image(boxes)
    assert torch.allclose(f, index_image(dense)) and torch.allclose(coverage(boxes), coverage(dense))
    assert f[6, 6] == pytest.approx(1.0, abs=0.05) and f[6, 18] == pytest.approx(2.0, abs=0.1)
    assert coverage(boxes)[6, 18] == pytest.approx(1.0, abs=0.05) and f[6, 28] == 0
    assert index_image(boxes, order=[5, 7])[6, 18].item() == pytest.approx(7 * coverage(boxes)[6, 18].item())


def test_large_map_stays_in_box_memory() -> None:
    rooms = []
    for k in range(40):
        x0, y0 = 40 + (k % 8) * 180, 40 + (k // 8) * 280
        ang = torch.linspace(0, 2 * math.pi, 9)[:-1]
        rooms.append([torch.stack([x0 + 60 + 55 * torch.cos(ang), y0 + 60 + 55 * torch.sin(ang)], 1)])
    boxes = rasterize_boxes(rooms, 1500, 1500)
    assert isinstance(boxes, BoxMasks)
    held = sum(c.numel() for _, c, _, _ in boxes.blocks)
    assert held < 40 * 1500 * 1500 / 100
    cov = coverage(boxes)
    assert cov.shape == (1500, 1500) and cov.max() <= 1.0 + 1e-5
    assert cov.sum().item() == pytest.approx(40 * 0.5 * 8 * 55**2 * math.sin(2 * math.pi / 8), rel=0.02)


def test_refinement_moves_a_polygon_onto_its_target() -> None:
    target = rasterize([[torch.tensor([[12.0, 10.0], [44.0, 12.0], [42.0, 40.0], [10.0, 38.0]])]], 52, 52)[0]

    class MaskObjective:
        def refinement_loss(self, proposals, params):
            return (rasterize([params[0]], 52, 52)[0] - target).abs().sum()

        scoring_loss = refinement_loss

    from services.engine.game import Proposal

    start = torch.tensor([[16.0, 14.0], [40.0, 15.0], [39.0, 35.0], [15.0, 34.0]])
    prop = Proposal(id=0, level=0, params=[start])
    before = MaskObjective().refinement_loss([prop], [prop.params]).item()
    after_params = refine(MaskObjective(), [prop], steps=40, learning_rate=0.5)
    after = MaskObjective().refinement_loss([prop], after_params).item()
    assert after < 0.5 * before
    assert torch.equal(prop.params[0], start)  # the proposal's own parameters are untouched


def test_bad_input_is_rejected() -> None:
    with pytest.raises(InputError):
        rasterize([[torch.zeros(2, 2)]], 8, 8)
    with pytest.raises(InputError):
        rasterize([[torch.tensor([[0.0, 0.0], [1.0, 0.0], [float("nan"), 1.0]])]], 8, 8)
    with pytest.raises(InputError):
        rasterize([[torch.zeros(3, 2)]], 0, 8)
    with pytest.raises(LimitExceeded):
        rasterize([[torch.zeros(3, 2)]], 100_000, 100_000)
    with pytest.raises(InputError):
        rasterize([], 8, 8)


def test_polygon_crossing_the_image_border() -> None:
    pts = torch.tensor([[-6.3, 4.2], [20.5, -3.7], [26.2, 18.4], [3.1, 22.6]], dtype=torch.float64)
    fast = rasterize([[pts]], 16, 20, pad=40)[0]
    full = rasterize_full([[pts]], 16, 20)[0]
    assert torch.allclose(fast, full, atol=1e-10)
    outside = rasterize([[pts + 100.0]], 16, 20)[0]
    assert outside.abs().max() < 1e-3


def test_vertices_on_pixel_centres_give_finite_gradients() -> None:
    pts = torch.tensor([[2.0, 2.0], [10.0, 2.0], [10.0, 9.0], [2.0, 9.0]], requires_grad=True)
    rasterize([[pts]], 12, 12).sum().backward()
    assert pts.grad is not None and torch.isfinite(pts.grad).all()
    # Symmetric square: growing it increases the area, so each vertex is pushed outwards.
    assert (pts.grad * (pts.detach() - pts.detach().mean(0))).sum(1).gt(0).all()
