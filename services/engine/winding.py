"""The winding number off and on a polygon's edges, for the edge-band mode of ``render.rasterize_boxes``.

Beyond a few pixels of every edge the soft winding number of the rasteriser is an integer up to its
tails, and its gradient is only those tails. So the edge-band mode evaluates it exactly there, by
counting signed edge crossings of each pixel row (no gradient), and evaluates the soft winding
(paper Eq. W) only on the pixels within ``edge_band`` px of an edge. The cost of a polygon then grows
with its perimeter instead of its area, which is what makes large floors affordable.

Conventions follow ``render``: pixels ``(u, v)`` with centres at integers; rings (R, E, 2) as
edge start vertices ``a`` and end vertices ``b``; a ring of positive shoelace area winds +1.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

#: Sub-pixel bits of the vertex coordinates given to OpenCV's line drawing.
SHIFT = 4
#: Evaluations up to this many (ring, edge, point) terms keep their forward intermediates for the backward pass.
SAVE_ELEMENTS = 1 << 21


def exact_winding(
    a: torch.Tensor, b: torch.Tensor, top: torch.Tensor, left: torch.Tensor, h: int, w: int
) -> torch.Tensor:
    """Exact winding number (R, h, w) of each ring (edges ``a`` -> ``b``, (R, E, 2)) at the pixel centres of
    its crop, rows ``top[r] + 0..h-1`` and columns ``left[r] + 0..w-1``: signed crossings of the edges with the
    pixel's row, left of the pixel (a downward edge counts +1). Pixels on an edge get either side's value."""
    with torch.no_grad():
        v = (top[:, None] + torch.arange(h, device=a.device)).to(a.dtype)[:, None, :]  # (R, 1, h)
        ay, by = a[..., 1, None], b[..., 1, None]  # (R, E, 1)
        ax, bx = a[..., 0, None], b[..., 0, None]
        crosses = (v >= torch.minimum(ay, by)) & (v < torch.maximum(ay, by))  # (R, E, h)
        dy = torch.where(by == ay, torch.ones_like(by), by - ay)
        x = ax + (v - ay) * (bx - ax) / dy - left.to(a.dtype)[:, None, None]  # crossing column in the crop
        col = torch.ceil(x).clamp(0, w).long()
        sign = torch.where(ay > by, 1.0, -1.0).to(a.dtype).expand_as(crosses) * crosses
        diff = a.new_zeros(a.shape[0], h, w + 1)
        diff.scatter_add_(2, col.transpose(1, 2), sign.transpose(1, 2))  # (R, h, E) crossings per row
        return diff.cumsum(2)[..., :w]


def band_pixels(rings: list[np.ndarray], top: int, left: int, h: int, w: int, band: float) -> np.ndarray:
    """Flat indices (row * w + col) of the pixels of an (h, w) crop at (``top``, ``left``) within about
    ``band`` px of an edge of ``rings`` ((n, 2) float arrays, image pixels); OpenCV's thick polylines."""
    image = np.zeros((h, w), np.uint8)
    scale = 1 << SHIFT
    points = [np.round((r - (left, top)) * scale).astype(np.int32) for r in rings]
    cv2.polylines(image, points, True, 1, thickness=2 * int(np.ceil(band)) + 1, lineType=cv2.LINE_8, shift=SHIFT)
    return np.flatnonzero(image)


class SoftWindingPoints(torch.autograd.Function):
    """Sum over edges of ``s(c det) * angle`` (without the 1/2pi) at pixels ``(pu, pv)`` (R, P), per ring.

    Inputs: ``a`` and ``b`` (R, E, 2) edge start/end vertices, ``pu`` and ``pv`` (R, P) pixel-centre
    coordinates, ``c`` the sharpness in 1/px^2. Output: (R, P). The backward pass is analytic, as
    ``render._SoftWinding``'s, with point lists instead of a pixel grid.
    """

    @staticmethod
    def _terms(a, b, pu, pv, k):
        ax = a[..., 0, None] - pu[:, None, :]  # (R, E, P)
        ay = a[..., 1, None] - pv[:, None, :]
        bx = b[..., 0, None] - pu[:, None, :]
        by = b[..., 1, None] - pv[:, None, :]
        det = torch.mul(ax, by).addcmul_(ay, bx, value=-1.0)
        dot = (ax * bx).addcmul_(ay, by)
        angle = torch.atan2(det.abs(), dot)
        denom = det.abs().add_(k)  # s(c det) = det / (k + |det|), k = 1 / c
        return (ax, ay, bx, by), det, dot, angle, denom

    @staticmethod
    def forward(ctx, a, b, pu, pv, c):  # type: ignore[override]
        k = 1.0 / c
        deltas, det, dot, angle, denom = SoftWindingPoints._terms(a, b, pu, pv, k)
        ctx.k = k
        ctx.keep = det.numel() <= SAVE_ELEMENTS
        if ctx.keep:
            ctx.save_for_backward(a, b, pu, pv, *deltas, det, dot, angle, denom)
        else:
            ctx.save_for_backward(a, b, pu, pv)
        return (det * angle).div_(denom).sum(dim=1)

    @staticmethod
    def backward(ctx, grad):  # type: ignore[override]
        k = ctx.k
        if ctx.keep:
            _, _, _, _, ax, ay, bx, by, det, dot, angle, denom = ctx.saved_tensors
        else:
            a, b, pu, pv = ctx.saved_tensors
            (ax, ay, bx, by), det, dot, angle, denom = SoftWindingPoints._terms(a, b, pu, pv, k)
        g = grad[:, None]  # (R, 1, P)
        # df/ddet = k angle / D^2 + |det| dot / (D r2),  df/ddot = -|det| det / (D r2)  (render._SoftWinding)
        q = (det * det).addcmul_(dot, dot).clamp_(min=torch.finfo(det.dtype).tiny).mul_(denom)
        q = torch.div(det.abs(), q, out=q)
        g_det = (angle * k).div_(denom).div_(denom).addcmul_(q, dot).mul_(g)
        g_dot = q.mul_(det).mul_(g)  # -df/ddot
        # det = ax by - ay bx, dot = ax bx + ay by
        ga = torch.stack(((g_det * by - g_dot * bx).sum(-1), (-g_det * bx - g_dot * by).sum(-1)), dim=-1)
        gb = torch.stack(((-g_det * ay - g_dot * ax).sum(-1), (g_det * ax - g_dot * ay).sum(-1)), dim=-1)
        return ga, gb, None, None, None
