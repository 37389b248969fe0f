"""Planar-polygon rendering (MonteRoom): depth D(P) and embedding E(P) maps, gradients to (n, d)."""

from __future__ import annotations

import pytest
import torch

from services.engine.render import rasterize_boxes
from services.engine.render_planar import depth_map, embedding_map, intersect_planes, project, render_planar
from services.errors import InputError

K = torch.tensor([[20.0, 0.0, 16.0], [0.0, 20.0, 12.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
SIDES = torch.tensor([[1.0, 0, 0, 1], [0, 1.0, 0, 1], [-1.0, 0, 0, 1], [0, -1.0, 0, 1]], dtype=torch.float64)


def corners(plane: torch.Tensor) -> torch.Tensor:
    """Corners of the plane's polygon cut by the four side planes x = +-1, y = +-1 (4, 3)."""
    return torch.stack([intersect_planes(torch.stack([plane, SIDES[i], SIDES[(i + 1) % 4]])) for i in range(4)])


def test_fronto_parallel_plane_renders_its_depth() -> None:
    plane = torch.tensor([0.0, 0.0, 1.0, -3.0], dtype=torch.float64)  # z = 3
    uv = project(corners(plane), K)
    e = torch.tensor([[2.0, -1.0]], dtype=torch.float64)
    depth, emb = render_planar([[uv]], plane[None], K, 24, 32, embeddings=e)
    w = rasterize_boxes([[uv]], 24, 32).dense()[0, 12, 16].item()  # soft winding at the square's centre
    assert w > 0.97
    assert depth[12, 16].item() == pytest.approx(3.0 * w, rel=1e-3)
    assert depth[0, 0].item() == 0.0 and emb is not None
    assert torch.allclose(emb[12, 16], e[0] * w, atol=1e-6)


def test_slanted_plane_depth_follows_the_plane() -> None:
    plane = torch.tensor([0.0, 0.3, 1.0, -3.0], dtype=torch.float64)  # z = 3 - 0.3 y
    uv = project(corners(plane), K)
    masks = rasterize_boxes([[uv]], 24, 32)
    depth = depth_map(masks, plane[None], K, eps=0.0)
    for v in (9, 12, 15):  # points of the plane seen at (u, v) = (16, v): y = z (v - 12) / 20
        y_over_z = (v - 12) / 20.0
        z = 3.0 / (1.0 + 0.3 * y_over_z)
        assert depth[v, 16].item() == pytest.approx(z * masks.dense()[0, v, 16].item(), rel=1e-6)


def test_gradcheck_depth_renderer_through_plane_parameters() -> None:
    plane = torch.tensor([0.05, 0.02, 1.0, -3.0], dtype=torch.float64, requires_grad=True)

    def render(pl: torch.Tensor) -> torch.Tensor:
        uv = project(corners(pl), K)
        return render_planar([[uv]], pl[None], K, 24, 32, unit=10.0)[0]

    assert torch.autograd.gradcheck(render, (plane,))
    render(plane).sum().backward()
    assert plane.grad is not None and plane.grad[3].abs() > 0  # gradients reach d (and n)


def test_embedding_map_sums_polygons() -> None:
    a = torch.tensor([[2.2, 2.3], [12.6, 2.1], [12.4, 12.7], [2.1, 12.5]])
    masks = rasterize_boxes([[a], [a + 20]], 40, 40)
    emb = embedding_map(masks, torch.tensor([[1.0], [3.0]]))
    assert emb.shape == (40, 40, 1)
    assert emb[7, 7, 0].item() == pytest.approx(1.0, abs=0.05) and emb[27, 27, 0].item() == pytest.approx(3.0, abs=0.1)


def test_bad_shapes_are_rejected() -> None:
    a = torch.tensor([[2.2, 2.3], [12.6, 2.1], [12.4, 12.7]])
    masks = rasterize_boxes([[a]], 16, 16)
    with pytest.raises(InputError):
        depth_map(masks, torch.zeros(2, 4), K.float())
    with pytest.raises(InputError):
        embedding_map(masks, torch.zeros(3, 2))
    with pytest.raises(InputError):
        intersect_planes(torch.zeros(2, 4))
