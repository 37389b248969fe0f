"""Edge-band rasterisation: exact winding number off the edges, soft winding on them (``engine.winding``)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import torch
from shapely.geometry import Polygon

from services.engine import render, winding
from services.engine.render import rasterize_boxes
from services.engine.winding import SoftWindingPoints, exact_winding

H, W = 120, 128


def star(rng: np.random.Generator, n: int, centre: tuple[float, float], r0: float, r1: float) -> np.ndarray:
    angles = np.sort(rng.uniform(0, 2 * np.pi, n))
    radii = rng.uniform(r0, r1, n)
    return np.asarray(centre) + radii[:, None] * np.stack([np.cos(angles), np.sin(angles)], 1)


def mask(polygon, **options) -> torch.Tensor:
    """R(P) (H, W) of one polygon at the floor plan objective's unit."""
    return rasterize_boxes([polygon], H, W, unit=64.0, **options).dense()[0]


def test_exact_winding_is_point_in_polygon_at_pixel_centres() -> None:
    rng = np.random.default_rng(1)
    for k in range(20):
        outer = star(rng, int(rng.integers(4, 16)), (60.0, 55.0), 15, 45)
        hole = star(rng, 5, (60.0, 55.0), 3, 8)
        rings = [outer[::-1].copy() if k % 2 else outer, hole[::-1].copy() if k % 3 else hole]
        signs = [1.0 if Polygon(r).exterior.is_ccw else -1.0 for r in rings]  # shoelace sign in (u, v)
        for ring, sign in zip(rings, signs, strict=True):
            a = torch.tensor(ring)[None]
            wind = exact_winding(a, a.roll(-1, 1), torch.tensor([0]), torch.tensor([0]), H, W)[0]
            uu, vv = np.meshgrid(np.arange(W), np.arange(H))
            inside = shapely.contains_xy(Polygon(ring), uu.ravel(), vv.ravel()).reshape(H, W)
            assert set(np.unique(wind.numpy())) <= {0.0, sign}
            assert np.array_equal(wind.numpy() != 0, inside)


def test_edge_band_matches_the_soft_winding_and_is_exact_off_the_edges() -> None:
    rng = np.random.default_rng(0)
    for k in range(20):
        ring = torch.tensor(star(rng, int(rng.integers(4, 16)), (60.0, 55.0), 15, 45), requires_grad=True)
        hole = torch.tensor(star(rng, 5, (60.0, 55.0), 3, 6))
        polygon = [ring, hole.flip(0)] if k % 3 == 0 else [ring]
        soft, banded = mask(polygon), mask(polygon, edge_band=4.0)
        assert (soft - banded).abs().max() < 0.07
        outline = shapely.Polygon(ring.detach().numpy(), [hole.numpy()] if k % 3 == 0 else []).boundary
        uu, vv = np.meshgrid(np.arange(banded.shape[1]), np.arange(banded.shape[0]))
        far = shapely.distance(shapely.points(uu.ravel(), vv.ravel()), outline).reshape(uu.shape) > 6
        values = banded.detach().numpy()[far]
        assert np.all((values == 0) | (values == 1))  # off the edges: the exact winding number
        weights = torch.linspace(0, 1, soft.shape[-1], dtype=soft.dtype)
        (g_soft,) = torch.autograd.grad((soft * weights).sum(), ring)
        (g_band,) = torch.autograd.grad((banded * weights).sum(), ring)
        assert (g_soft - g_band).norm() < 0.06 * g_soft.norm()


def test_edge_band_cost_grows_with_the_perimeter(monkeypatch) -> None:
    ring = torch.tensor([[10.0, 10.0], [900.0, 14.0], [905.0, 700.0], [12.0, 690.0]], requires_grad=True)
    seen: list[int] = []
    apply = SoftWindingPoints.apply

    def spy(a, b, pu, pv, c):
        seen.append(pu.numel())
        return apply(a, b, pu, pv, c)

    monkeypatch.setattr(render.SoftWindingPoints, "apply", spy)
    masks = rasterize_boxes([[ring]], 720, 920, edge_band=4.0)
    perimeter = 2 * (890 + 685)
    assert sum(seen) < 10 * perimeter < 890 * 685 / 15  # soft pixels: a band of about 9 px along the outline
    ((_, block, _, _),) = masks.blocks
    assert block.sum().item() == pytest.approx(Polygon(ring.detach().numpy()).area, rel=1e-3)
    block.sum().backward()
    assert ring.grad is not None and torch.isfinite(ring.grad).all() and ring.grad.abs().sum() > 0


def test_edge_band_polygon_crossing_the_image_border() -> None:
    pts = torch.tensor([[-6.3, 4.2], [60.5, -3.7], [66.2, 58.4], [3.1, 62.6]], dtype=torch.float64)
    soft = rasterize_boxes([[pts]], 40, 50, pad=40).dense()[0]
    banded = rasterize_boxes([[pts]], 40, 50, pad=40, edge_band=4.0).dense()[0]
    assert (soft - banded).abs().max() < 0.07 and banded[20, 25] == 1.0


def test_gradcheck_soft_winding_points_float64() -> None:
    generator = torch.Generator().manual_seed(0)
    a = torch.randn(2, 5, 2, dtype=torch.float64, generator=generator, requires_grad=True)
    b = torch.randn(2, 5, 2, dtype=torch.float64, generator=generator, requires_grad=True)
    pu, pv = torch.randn(2, 7, dtype=torch.float64, generator=generator), torch.randn(2, 7, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda x, y: SoftWindingPoints.apply(x, y, pu, pv, 3.0), (a, b))
    ring = torch.tensor([[3.3, 2.6], [13.7, 3.1], [9.2, 6.4], [12.6, 11.2], [2.8, 10.7]], dtype=torch.float64)
    ring.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: rasterize_boxes([[x]], 15, 17, unit=16.0, edge_band=2.0).dense(), (ring,))


def test_backward_without_saved_intermediates_gives_the_same_gradient(monkeypatch) -> None:
    ring = torch.tensor([[10.0, 12.0], [70.0, 9.0], [66.0, 60.0], [14.0, 55.0]], requires_grad=True)
    weights = torch.linspace(0, 1, W)
    (kept,) = torch.autograd.grad((mask([ring], edge_band=4.0) * weights).sum(), ring)
    monkeypatch.setattr(winding, "SAVE_ELEMENTS", 0)  # recompute the terms in the backward pass
    (recomputed,) = torch.autograd.grad((mask([ring], edge_band=4.0) * weights).sum(), ring)
    torch.testing.assert_close(recomputed, kept)
