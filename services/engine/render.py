"""Differentiable polygon rendering: the soft winding-number rasteriser of MonteFloor (paper l.462).

Coordinates are pixels ``(u, v)``: ``u`` is the column, ``v`` the row, pixel centres at integers.
A polygon is a list of rings, each an ``(n, 2)`` tensor of ``(u, v)`` vertices (closed implicitly);
ring 0 is the exterior, further rings are holes. Orientation is normalised explicitly: whatever
the input orientation, the exterior counts +1 and every hole -1, so the winding is 1 inside the
polygon and 0 inside its holes and outside.

Soft winding number (paper Eq. W), for a pixel ``m`` and consecutive vertices ``(a, b)``::

    W(m, P) = 1 / (2 pi) * sum_(a, b) s(det(am, bm)) * angle(a m b),
    s(x) = c x / (1 + |c x|),   angle = atan2(|det|, dot) in [0, pi]

``det`` is measured in units of ``unit`` pixels (default 32 px, so that ``c = sharpness = 1000``
gives ``c det ~ det / px^2``): at distance d px inside an edge of length L px the soft sign is
about ``L d / (1 + L d)``, i.e. sub-pixel edges for room-sized polygons while the 1/x tail of the
soft sign still carries gradients across the box. Raise ``unit`` for softer edges (e.g. 256 px
makes unit-square coordinates of a 256 px map, the paper's density-map size).
The winding is evaluated only inside each polygon's
bounding box grown by ``pad`` pixels (zero elsewhere), batched over polygons in memory-bounded
chunks (a polygon too large for one chunk is evaluated in row bands), with a hand-written
backward pass (the rasteriser is the inner loop of refinement). With ``edge_band`` the soft winding
is evaluated only on the pixels near the edges and the exact winding number elsewhere
(``winding``): a polygon then costs its perimeter instead of its area (large floors).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from services.engine.winding import SoftWindingPoints, band_pixels, exact_winding
from services.errors import InputError, LimitExceeded

#: Largest number of (ring, edge, pixel) winding terms evaluated at once; bounds peak memory.
CHUNK_ELEMENTS = 1 << 22
#: Chunks up to this many terms keep their forward intermediates for the backward pass.
SAVE_ELEMENTS = 1 << 21
#: Largest raster the renderer accepts (pixels).
MAX_PIXELS = 1 << 26


class _SoftWinding(torch.autograd.Function):
    """Sum over edges of ``s(c det) * angle``, per ring and crop pixel (without the 1/2pi).

    Inputs: ``a`` and ``b`` (R, E, 2) edge start/end vertices, ``gu`` (R, w) and ``gv`` (R, h)
    pixel-centre coordinates of each ring's crop, ``c`` the sharpness in 1/px^2.
    Output: (R, h, w). The backward pass is analytic; ``ax, bx`` vary along w only and
    ``ay, by`` along h only, so the vertex gradients reduce to row and column sums.
    """

    @staticmethod
    def _deltas(a, b, gu, gv):
        ax = a[..., 0, None, None] - gu[:, None, None, :]  # (R, E, 1, w)
        ay = a[..., 1, None, None] - gv[:, None, :, None]  # (R, E, h, 1)
        bx = b[..., 0, None, None] - gu[:, None, None, :]
        by = b[..., 1, None, None] - gv[:, None, :, None]
        return ax, ay, bx, by

    @staticmethod
    def _terms(a, b, gu, gv, k):
        ax, ay, bx, by = _SoftWinding._deltas(a, b, gu, gv)
        det = torch.mul(ax, by).addcmul_(ay, bx, value=-1.0)  # (R, E, h, w)
        dot = (ax * bx) + (ay * by)
        denom = det.abs()
        angle = torch.atan2(denom, dot)  # angle(a m b) in [0, pi]
        denom.add_(k)  # s(c det) = c det / (1 + c |det|) = det / (k + |det|), k = 1 / c
        return det, dot, angle, denom

    @staticmethod
    def forward(ctx, a, b, gu, gv, c):  # type: ignore[override]
        k = 1.0 / c
        det, dot, angle, denom = _SoftWinding._terms(a, b, gu, gv, k)
        out = (det * angle).div_(denom).sum(dim=1)  # sum_edges s(c det) * angle
        ctx.k = k
        ctx.keep = det.numel() <= SAVE_ELEMENTS
        if ctx.keep:
            ctx.save_for_backward(a, b, gu, gv, det, dot, angle, denom)
        else:
            ctx.save_for_backward(a, b, gu, gv)
        return out

    @staticmethod
    def backward(ctx, grad):  # type: ignore[override]
        k = ctx.k
        if ctx.keep:
            a, b, gu, gv, det, dot, angle, denom = ctx.saved_tensors
        else:
            a, b, gu, gv = ctx.saved_tensors
            det, dot, angle, denom = _SoftWinding._terms(a, b, gu, gv, k)
        ax, ay, bx, by = _SoftWinding._deltas(a, b, gu, gv)
        g = grad[:, None]  # (R, 1, h, w)
        # f = s angle with s = det / D, D = k + |det|, angle = atan2(|det|, dot), r2 = det^2 + dot^2:
        # df/ddet = k angle / D^2 + |det| dot / (D r2),  df/ddot = -|det| det / (D r2)
        q = (det * det).addcmul_(dot, dot).clamp_(min=torch.finfo(det.dtype).tiny).mul_(denom)
        q = torch.div(det.abs(), q, out=q)  # |det| / (D r2)
        g_det = (angle * k).div_(denom).div_(denom).addcmul_(q, dot).mul_(g)
        g_dot = q.mul_(det).mul_(g)  # -df/ddot
        # det = ax by - ay bx, dot = ax bx + ay by; ax, bx vary along w only, ay, by along h only.
        det_h, det_w = g_det.sum(dim=3), g_det.sum(dim=2)  # (R, E, h), (R, E, w)
        dot_h, dot_w = g_dot.sum(dim=3), g_dot.sum(dim=2)
        ax, bx = ax[:, :, 0, :], bx[:, :, 0, :]
        ay, by = ay[:, :, :, 0], by[:, :, :, 0]
        ga = torch.stack(
            ((det_h * by).sum(-1) - (dot_w * bx).sum(-1), -(det_w * bx).sum(-1) - (dot_h * by).sum(-1)), dim=-1
        )
        gb = torch.stack(
            (-(det_h * ay).sum(-1) - (dot_w * ax).sum(-1), (det_w * ax).sum(-1) - (dot_h * ay).sum(-1)), dim=-1
        )
        return ga, gb, None, None, None


def signed_area(ring: torch.Tensor) -> torch.Tensor:
    """Shoelace signed area of an (n, 2) ring in (u, v) pixels; > 0 for counter-clockwise in (u, v)."""
    u, v = ring[:, 0], ring[:, 1]
    return 0.5 * (u * v.roll(-1) - u.roll(-1) * v).sum()


@dataclass
class BoxMasks:
    """Soft masks stored as bounding-box crops: memory ~ sum_i h_i w_i instead of P * H * W.

    ``blocks`` holds ``(index, crops, top, left)``: polygons ``index`` (k,) with crops (k, h, w)
    in [0, 1] covering rows ``top[j]:top[j]+h`` and columns ``left[j]:left[j]+w`` of the
    (height, width) image; each crop is zero outside its polygon's own padded box.
    """

    blocks: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]]
    count: int
    height: int
    width: int

    @staticmethod
    def _flat_index(crops: torch.Tensor, top: torch.Tensor, left: torch.Tensor, width: int) -> torch.Tensor:
        k, h, w = crops.shape
        dev = crops.device
        rows = top[:, None, None] + torch.arange(h, device=dev)[None, :, None]
        cols = left[:, None, None] + torch.arange(w, device=dev)[None, None, :]
        return (rows * width + cols).reshape(k, h * w)

    def weighted_sum(self, weights: torch.Tensor) -> torch.Tensor:
        """sum_i weights[i] * R(P_i) as an (H, W) image."""
        ref = self.blocks[0][1]
        out = ref.new_zeros(self.height * self.width)
        weights = weights.to(ref)
        for index, crops, top, left in self.blocks:
            flat = (crops * weights[index][:, None, None]).reshape(-1)
            out = out.index_add(0, self._flat_index(crops, top, left, self.width).reshape(-1), flat)
        return out.reshape(self.height, self.width)

    def accumulate(self, values: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]) -> torch.Tensor:
        """sum_i R(P_i) * value_i as an (H, W, *C) image.

        ``values(index, u, v)`` gets polygon indices (k,), pixel columns ``u`` (k, 1, w) and rows
        ``v`` (k, h, 1) of a block and returns per-pixel values (k, h, w, *C) broadcastable.
        """
        ref = self.blocks[0][1]
        out: torch.Tensor | None = None
        for index, crops, top, left in self.blocks:
            k, h, w = crops.shape
            u = (left[:, None, None] + torch.arange(w, device=ref.device)[None, None, :]).to(ref.dtype)
            v = (top[:, None, None] + torch.arange(h, device=ref.device)[None, :, None]).to(ref.dtype)
            val = values(index, u, v)
            extra = val.shape[3:]
            val = torch.broadcast_to(val, (k, h, w, *extra)) * crops.reshape(k, h, w, *([1] * len(extra)))
            if out is None:
                out = ref.new_zeros(self.height * self.width, *extra)
            flat = self._flat_index(crops, top, left, self.width).reshape(-1)
            out = out.index_add(0, flat, val.reshape(k * h * w, *extra))
        assert out is not None
        return out.reshape(self.height, self.width, *out.shape[1:])

    def dense(self) -> torch.Tensor:
        """(P, H, W) soft masks."""
        ref = self.blocks[0][1]
        out = ref.new_zeros(self.count, self.height * self.width)
        for index, crops, top, left in self.blocks:
            rows = ref.new_zeros(len(index), self.height * self.width)
            rows = rows.scatter(1, self._flat_index(crops, top, left, self.width), crops.reshape(len(index), -1))
            out = out.index_copy(0, index, rows)
        return out.reshape(self.count, self.height, self.width)


def _validate(polygons: Sequence[Sequence[torch.Tensor]], height: int, width: int) -> None:
    if height <= 0 or width <= 0:
        raise InputError(f"raster size must be positive, got {height}x{width}")
    if height * width > MAX_PIXELS:
        raise LimitExceeded(f"raster {height}x{width} exceeds {MAX_PIXELS} pixels")
    for i, rings in enumerate(polygons):
        if len(rings) == 0:
            raise InputError(f"polygon {i} has no rings")
        for j, ring in enumerate(rings):
            if ring.ndim != 2 or ring.shape[1] != 2 or ring.shape[0] < 3:
                raise InputError(f"polygon {i} ring {j} must be an (n >= 3, 2) tensor, got {tuple(ring.shape)}")
            if not ring.is_floating_point():
                raise InputError(f"polygon {i} ring {j} must be floating point, got {ring.dtype}")


def _edge_band_winding(
    ring_a: torch.Tensor,
    ring_b: torch.Tensor,
    local: torch.Tensor,
    t0: torch.Tensor,
    l0: torch.Tensor,
    shape: tuple[int, int],
    outlines: list[list[np.ndarray]],
    c: float,
    edge_band: float,
) -> torch.Tensor:
    """2 pi times the winding (Rc, ch, cw) of a chunk's rings (edges ``ring_a`` -> ``ring_b``, of polygon slot
    ``local``) on its polygons' crops at (``t0``, ``l0``): exact, with the soft winding on the pixels within
    ``edge_band`` of each polygon's ``outlines`` (its rings as arrays)."""
    ch, cw = shape
    n_rings, n_edges = ring_a.shape[:2]
    exact = exact_winding(ring_a.detach(), ring_b.detach(), t0[local], l0[local], ch, cw)
    tops, lefts = t0.tolist(), l0.tolist()
    near = [band_pixels(rings, tops[j], lefts[j], ch, cw, edge_band) for j, rings in enumerate(outlines)]
    # Padding points go to one extra column past the crop, dropped below (no duplicate indices in the crop).
    index = np.full((len(near), max(1, max(len(n) for n in near))), ch * cw, dtype=np.int64)
    for j, n in enumerate(near):
        index[j, : len(n)] = n
    at = torch.from_numpy(index).to(ring_a.device)[local]  # (Rc, P)
    pu = (l0[local, None] + at % cw).to(ring_a.dtype)
    pv = (t0[local, None] + at // cw).to(ring_a.dtype)
    step = max(1, CHUNK_ELEMENTS // max(1, n_rings * n_edges))
    soft = torch.cat(
        [
            SoftWindingPoints.apply(ring_a, ring_b, pu[:, s : s + step], pv[:, s : s + step], c)
            for s in range(0, at.shape[1], step)
        ],
        dim=1,
    )
    flat = torch.cat([exact.reshape(n_rings, -1) * (2.0 * math.pi), exact.new_zeros(n_rings, 1)], dim=1)
    return flat.scatter(1, at, soft)[:, :-1].reshape(n_rings, ch, cw)


def rasterize_boxes(
    polygons: Sequence[Sequence[torch.Tensor]],
    height: int,
    width: int,
    *,
    sharpness: float = 1000.0,
    pad: int = 2,
    unit: float = 32.0,
    edge_band: float | None = None,
) -> BoxMasks:
    """Soft masks R(P_i) of the polygons as bounding-box crops (see module doc for conventions).

    Device and dtype follow the first ring. Differentiable w.r.t. every ring's vertices.
    ``edge_band`` (px): evaluate the soft winding only within about this distance of the edges and the
    exact winding number elsewhere (``winding``; cost ~ perimeter instead of area, no gradient from the
    soft tails beyond the band); None: the soft winding everywhere in the box.
    """
    _validate(polygons, height, width)
    if len(polygons) == 0:
        raise InputError("no polygons to rasterise")
    ref = polygons[0][0]
    dev, dtype = ref.device, ref.dtype
    n_poly = len(polygons)
    c = sharpness / (unit * unit)

    flat_rings = [r for rings in polygons for r in rings]
    n_edges = max(r.shape[0] for r in flat_rings)
    # Pad every ring to n_edges vertices by repeating its last one (degenerate edges add exactly 0;
    # the ring still closes from its last vertex back to its first).
    padded = torch.stack(
        [torch.cat([r, r[-1:].expand(n_edges - r.shape[0], 2)]) if r.shape[0] < n_edges else r for r in flat_rings]
    ).to(dtype)
    nxt = torch.roll(padded, -1, dims=1)
    ring_of_poly: list[list[int]] = []
    for rings in polygons:
        start = sum(len(r) for r in ring_of_poly)
        ring_of_poly.append(list(range(start, start + len(rings))))
    exterior = [r[0] for r in ring_of_poly]

    with torch.no_grad():
        pts = padded.detach()
        if not torch.isfinite(pts).all():
            raise InputError("polygon vertices must be finite")
        # Holes lie inside their exterior ring, so the exterior's box is the polygon's box.
        ext_idx = torch.tensor(exterior, device=dev)
        size = torch.tensor([width - 1, height - 1], device=dev)
        box_lo = (pts[ext_idx].amin(1).floor().long() - pad).clamp(min=0).minimum(size)  # (P, 2) inclusive
        box_hi = (pts[ext_idx].amax(1).ceil().long() + pad).clamp(min=0).minimum(size)
        ext = box_hi - box_lo + 1  # (P, 2) box size (w, h)
        # Orientation: the exterior counts +1 and holes -1, whatever the input orientation (shoelace sign).
        area2 = (pts[..., 0] * nxt.detach()[..., 1] - nxt.detach()[..., 0] * pts[..., 1]).sum(1)
        first = torch.zeros(len(flat_rings), dtype=torch.bool, device=dev)
        first[ext_idx] = True
        ring_sign = torch.where(first == (area2 >= 0), 1.0, -1.0).to(dtype)
        ext_l = ext.tolist()
        order = sorted(range(n_poly), key=lambda i: -ext_l[i][0] * ext_l[i][1])

    # Chunks of polygons of similar box size (sorted by area), each padded to its own largest box.
    per_pixel = n_edges if edge_band is None else 1  # winding terms per ring and box pixel
    chunks: list[list[int]] = []
    cur: list[int] = []
    for p in order:
        cand = [*cur, p]
        hh = max(ext_l[q][1] for q in cand)
        ww = max(ext_l[q][0] for q in cand)
        if cur and sum(len(ring_of_poly[q]) for q in cand) * per_pixel * hh * ww > CHUNK_ELEMENTS:
            chunks.append(cur)
            cand = [p]
        cur = cand
    chunks.append(cur)

    blocks = []
    for chunk in chunks:
        ch = max(ext_l[p][1] for p in chunk)
        cw = max(ext_l[p][0] for p in chunk)
        pidx = torch.tensor(chunk, device=dev)
        # Shift each crop so it stays in the image; pixels outside the polygon's own box are zeroed.
        t0 = box_lo[pidx, 1].clamp(max=height - ch)
        l0 = box_lo[pidx, 0].clamp(max=width - cw)
        slot = {p: j for j, p in enumerate(chunk)}
        rings = [k for p in chunk for k in ring_of_poly[p]]
        local = torch.tensor([slot[p] for p in chunk for _ in ring_of_poly[p]], device=dev)
        ridx = torch.tensor(rings, device=dev)
        ring_a = padded if len(rings) == len(flat_rings) and rings == list(range(len(rings))) else padded[ridx]
        ring_b = nxt if ring_a is padded else nxt[ridx]
        gv = (t0[local, None] + torch.arange(ch, device=dev)).to(dtype)  # (Rc, ch)
        gu = (l0[local, None] + torch.arange(cw, device=dev)).to(dtype)  # (Rc, cw)
        if edge_band is None:
            # One polygon alone can exceed the budget (a corridor of a large floor): evaluate it in row bands.
            band = max(1, CHUNK_ELEMENTS // max(1, len(rings) * n_edges * cw))
            wind = torch.cat(
                [_SoftWinding.apply(ring_a, ring_b, gu, gv[:, r : r + band], c) for r in range(0, ch, band)], dim=1
            )  # (Rc, ch, cw)
        else:
            outlines = [[flat_rings[k].detach().cpu().numpy() for k in ring_of_poly[p]] for p in chunk]
            wind = _edge_band_winding(ring_a, ring_b, local, t0, l0, (ch, cw), outlines, c, edge_band)
        wind = wind * (ring_sign[ridx] / (2.0 * math.pi))[:, None, None]
        poly = wind if len(rings) == len(chunk) else wind.new_zeros(len(chunk), ch, cw).index_add(0, local, wind)
        rows = torch.arange(ch, device=dev)[None, :] + t0[:, None]
        cols = torch.arange(cw, device=dev)[None, :] + l0[:, None]
        inside = ((rows >= box_lo[pidx, 1, None]) & (rows <= box_hi[pidx, 1, None]))[:, :, None] & (
            (cols >= box_lo[pidx, 0, None]) & (cols <= box_hi[pidx, 0, None])
        )[:, None, :]
        blocks.append((pidx, poly.clamp(0.0, 1.0) * inside, t0, l0))
    return BoxMasks(blocks, n_poly, height, width)


def rasterize(
    polygons: Sequence[Sequence[torch.Tensor]],
    height: int,
    width: int,
    *,
    sharpness: float = 1000.0,
    pad: int = 2,
    unit: float = 32.0,
) -> torch.Tensor:
    """R(P): (P, H, W) soft masks in [0, 1] of ``polygons[i]`` = list of (n, 2) (u, v) rings."""
    return rasterize_boxes(polygons, height, width, sharpness=sharpness, pad=pad, unit=unit).dense()


def rasterize_full(
    polygons: Sequence[Sequence[torch.Tensor]],
    height: int,
    width: int,
    *,
    sharpness: float = 1000.0,
    unit: float = 32.0,
) -> torch.Tensor:
    """Reference R(P) evaluated on every pixel with plain autograd (no boxes); (P, H, W).

    The naive baseline of the benchmark and a cross-check of the fast path in tests.
    """
    _validate(polygons, height, width)
    c = sharpness / (unit * unit)
    ref = polygons[0][0]
    vv, uu = torch.meshgrid(
        torch.arange(height, device=ref.device, dtype=ref.dtype),
        torch.arange(width, device=ref.device, dtype=ref.dtype),
        indexing="ij",
    )
    out = []
    for rings in polygons:
        total = torch.zeros(height, width, device=ref.device, dtype=ref.dtype)
        for j, ring in enumerate(rings):
            sign = (1.0 if j == 0 else -1.0) * (-1.0 if float(signed_area(ring.detach())) < 0 else 1.0)
            a = ring[:, None, None, :]
            b = ring.roll(-1, 0)[:, None, None, :]
            ax, ay = a[..., 0] - uu, a[..., 1] - vv
            bx, by = b[..., 0] - uu, b[..., 1] - vv
            det = ax * by - ay * bx
            dot = ax * bx + ay * by
            s = c * det / (1 + (c * det).abs())
            total = total + sign * (s * torch.atan2(det.abs(), dot)).sum(0) / (2 * math.pi)
        out.append(total.clamp(0.0, 1.0))
    return torch.stack(out)


def _ref(masks: torch.Tensor | BoxMasks) -> tuple[int, torch.Tensor]:
    if isinstance(masks, BoxMasks):
        return masks.count, masks.blocks[0][1]
    if masks.ndim != 3:
        raise InputError(f"masks must be (P, H, W), got {tuple(masks.shape)}")
    return masks.shape[0], masks


def index_image(masks: torch.Tensor | BoxMasks, order: Sequence[int] | None = None) -> torch.Tensor:
    """F(P) = sum_i i R(P_i), (H, W); ``i`` runs 1..P (or ``order[i]``), so background stays 0."""
    n, ref = _ref(masks)
    weights = (
        torch.arange(1, n + 1, device=ref.device, dtype=ref.dtype)
        if order is None
        else torch.as_tensor(list(order), device=ref.device, dtype=ref.dtype)
    )
    if weights.shape != (n,):
        raise InputError(f"order has {weights.shape[0]} entries for {n} masks")
    if isinstance(masks, BoxMasks):
        return masks.weighted_sum(weights)
    return torch.einsum("p,phw->hw", weights, masks)


def coverage(masks: torch.Tensor | BoxMasks) -> torch.Tensor:
    """F_1(P) = sum_i R(P_i), (H, W)."""
    n, ref = _ref(masks)
    if isinstance(masks, BoxMasks):
        return masks.weighted_sum(torch.ones(n, device=ref.device, dtype=ref.dtype))
    return masks.sum(0)
