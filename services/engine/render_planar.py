"""Differentiable rendering of planar polygons for MonteRoom (paper l.709-735): D(P) and E(P).

A planar proposal has a plane ``(n, d)`` (points X with n . X + d = 0, camera frame) and an image
polygon ``Poly(P)``. Build the polygon from plane parameters (corners as intersections of three
planes, :func:`intersect_planes`, projected with :func:`project`) so that gradients reach
``(n, d)`` through both the winding number and the depth term.

    R_3D(m, P) = W(m, Poly(P)) * -d / (n K^-1 m_h + eps),   D(P) = sum_P R_3D(P)
    R_emb(m, P) = W(m, Poly(P)) * e,                         E(P) = sum_P R_emb(P)
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from services.engine.render import BoxMasks, rasterize_boxes
from services.errors import InputError

#: The paper's stabiliser of the depth fraction.
DEPTH_EPS = 1e-4


def intersect_planes(planes: torch.Tensor) -> torch.Tensor:
    """The 3D point common to three planes: (..., 3, 4) rows (n, d) -> (..., 3); differentiable."""
    if planes.shape[-2:] != (3, 4):
        raise InputError(f"intersect_planes needs (..., 3, 4) planes, got {tuple(planes.shape)}")
    return torch.linalg.solve(planes[..., :3], -planes[..., 3])


def project(points: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """Pinhole projection of camera-frame points (n, 3) with K (3, 3) to pixels (u, v), (n, 2)."""
    m = points @ intrinsics.T
    return m[:, :2] / m[:, 2:3]


def _check(planes: torch.Tensor, n_poly: int, intrinsics: torch.Tensor) -> None:
    if planes.shape != (n_poly, 4):
        raise InputError(f"planes must be ({n_poly}, 4) (n, d) rows, got {tuple(planes.shape)}")
    if intrinsics.shape != (3, 3):
        raise InputError(f"intrinsics must be 3x3, got {tuple(intrinsics.shape)}")


def depth_map(
    masks: BoxMasks,
    planes: torch.Tensor,
    intrinsics: torch.Tensor,
    *,
    eps: float = DEPTH_EPS,
) -> torch.Tensor:
    """D(P), (H, W): sum_i R(P_i)(m) * -d_i / (n_i K^-1 m_h + eps) for masks of the image polygons."""
    _check(planes, masks.count, intrinsics)
    k_inv = torch.linalg.inv(intrinsics)
    coeff = planes[:, :3] @ k_inv  # (P, 3): n K^-1 applied to m_h = (u, v, 1)

    def depth(index: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        c = coeff[index]
        denom = c[:, 0, None, None] * u + c[:, 1, None, None] * v + c[:, 2, None, None] + eps
        return -planes[index, 3, None, None] / denom

    return masks.accumulate(depth)


def embedding_map(masks: BoxMasks, embeddings: torch.Tensor) -> torch.Tensor:
    """E(P), (H, W, C): sum_i R(P_i) e_i for embeddings (P, C)."""
    if embeddings.ndim != 2 or embeddings.shape[0] != masks.count:
        raise InputError(f"embeddings must be ({masks.count}, C), got {tuple(embeddings.shape)}")
    return masks.accumulate(lambda index, u, v: embeddings[index][:, None, None, :])


def render_planar(
    polygons: Sequence[Sequence[torch.Tensor]],
    planes: torch.Tensor,
    intrinsics: torch.Tensor,
    height: int,
    width: int,
    embeddings: torch.Tensor | None = None,
    **raster: float,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Depth map D(P) (H, W) and, with ``embeddings`` (P, C), E(P) (H, W, C) of planar polygons.

    ``polygons[i]``: image rings of proposal i (e.g. :func:`project` of its plane-intersection
    corners); ``raster``: keyword arguments of :func:`rasterize_boxes` (sharpness, pad, unit).
    """
    masks = rasterize_boxes(polygons, height, width, **raster)  # type: ignore[arg-type]
    emb = None if embeddings is None else embedding_map(masks, embeddings)
    return depth_map(masks, planes, intrinsics), emb
