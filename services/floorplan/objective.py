"""MonteFloor's objective on the engine: scene loss plus regularisation (paper l.338-460).

    L(P) = -lambda_f f(I, F(P)) + lambda_ang L_ang(P) + lambda_glob L_glob(P) + lambda_0 L_0(P)

- f: the metric (``metric.py``), on the index image F(P) = sum_i i R(P_i) (Eq. F);
- L_ang = -1/|P| sum_i 1/|P_i| sum_(u,v,w) log p(angle(u,v,w)) with the paper's prior p (Eq. p(alpha)),
  over every ring of every polygon;
- L_glob = TV(F_1(P)), F_1 = sum_i R(P_i) (Eq. TV), divided by sum_i TV(R(P_i)) so that it lies in
  [0, 1] at any resolution: 1 for rooms apart, lower for rooms in contact. Raw TV(F_1) is also the
  rooms' total perimeter, whose gradient shrinks every room; the ratio keeps only the interaction
  between rooms (its gradient is zero for a room alone), which is what the paper asks of L_glob;
- L_0 = 1/|P| sum_i MSE(R(P_i), M_i) (Eq. L_0), the squared error summed over the polygon's box and
  divided by the segment's area |M_i| (instead of the image's pixel count), again resolution-free.

Refinement uses lambda_f = 0.1, lambda_ang = 0.01, lambda_glob = 0.2, lambda_0 = 0.01; scoring
lambda_f = 1, lambda_glob = 0 (the engine's score is -scoring_loss).

Everything is evaluated in a *window* (u0, v0, u1, v1) of the map, the bounding box of the game's
segments: polygons are kept in full-map pixel coordinates and shifted into the window to render.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from services.engine.render import BoxMasks, rasterize_boxes
from services.floorplan.metric import SceneMetric, Window

#: Length unit of the soft winding number's det (engine ``render.rasterize_boxes(unit=...)``): 64 px makes
#: the soft edge of a 50 px edge about half a pixel wide, so R(P) is nearly binary one pixel off the edge
#: yet still has a gradient on the pixels the edge crosses (the engine's 256 leaves long soft tails).
RENDER_UNIT = 64.0
#: Pixels from the edges within which R(P) is the soft winding (``render.rasterize_boxes(edge_band=...)``);
#: beyond it the exact winding number: at 4 px the masks differ from the soft winding everywhere by at most
#: about 0.06 and the vertex gradients by about 2%, and a polygon costs its perimeter instead of its area.
RENDER_BAND = 4.0
SIGMA_1 = 0.1
SIGMA_2 = 0.08
COS_30 = math.cos(math.pi / 6)


def _gauss(x: torch.Tensor, mean: float, sigma: float) -> torch.Tensor:
    return torch.exp(-0.5 * ((x - mean) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))


ETA = 1.0 / (SIGMA_1 * math.sqrt(2 * math.pi))  # eta = G(cos pi/6 | cos pi/6, sigma_1)


def _unnormalised_prior(cos: torch.Tensor) -> torch.Tensor:
    """p(alpha) * Z as a function of cos(alpha): the four branches of Eq. p(alpha) depend on cos only."""
    near_zero = _gauss(cos, COS_30, SIGMA_1)  # alpha in ]-pi/6, pi/6]: flat "spike"
    near_pi = _gauss(cos, -COS_30, SIGMA_1)  # alpha in ]5pi/6, 7pi/6]: straight vertex
    between = ETA + _gauss(cos, 0.0, SIGMA_2)  # right angles (90 and 270 degrees) encouraged
    return torch.where(cos >= COS_30, near_zero, torch.where(cos <= -COS_30, near_pi, between))


def _normaliser() -> float:
    alpha = torch.linspace(0.0, 2 * math.pi, 200_001, dtype=torch.float64)
    values = _unnormalised_prior(torch.cos(alpha))
    return float(torch.trapezoid(values, alpha))


Z = _normaliser()


def angle_prior(alpha: torch.Tensor) -> torch.Tensor:
    """p(alpha), the paper's prior over room angles (radians), normalised over [0, 2 pi)."""
    return _unnormalised_prior(torch.cos(alpha)) / Z


def vertex_cosines(ring: torch.Tensor) -> torch.Tensor:
    """cos of the angle (u, v, w) at every vertex v of a closed (n, 2) ring; (n,)."""
    a = ring.roll(1, 0) - ring
    b = ring.roll(-1, 0) - ring
    norm = a.norm(dim=1) * b.norm(dim=1)
    return ((a * b).sum(1) / norm.clamp(min=1e-9)).clamp(-1.0, 1.0)


def log_prior_from_cos(cos: torch.Tensor) -> torch.Tensor:
    return torch.log(_unnormalised_prior(cos).clamp(min=1e-30) / Z)


def angle_loss(polygons: Sequence[Sequence[torch.Tensor]]) -> torch.Tensor:
    """L_ang: mean over polygons of the mean -log p over all their vertices (all rings)."""
    per_polygon = []
    for rings in polygons:
        logs = torch.cat([log_prior_from_cos(vertex_cosines(r)) for r in rings])
        per_polygon.append(-logs.mean())
    return torch.stack(per_polygon).mean()


def total_variation(image: torch.Tensor) -> torch.Tensor:
    """Anisotropic TV: sum of |d/du| + |d/dv| over an (..., h, w) image (summed over all leading dims)."""
    return (image[..., :, 1:] - image[..., :, :-1]).abs().sum() + (image[..., 1:, :] - image[..., :-1, :]).abs().sum()


@dataclass(frozen=True)
class Weights:
    f: float
    ang: float
    glob: float
    zero: float


REFINEMENT = Weights(f=0.1, ang=0.01, glob=0.2, zero=0.01)
SCORING = Weights(f=1.0, ang=0.01, glob=0.0, zero=0.01)


@dataclass
class RenderedPlan:
    """The selected proposals rendered in the window: ``masks`` crops, ``coverage`` F_1, ``index`` F."""

    masks: BoxMasks
    coverage: torch.Tensor
    index: torch.Tensor


class FloorplanObjective:
    """L(P) of a set of room proposals inside one window of the density map.

    ``density`` (H, W) float tensor of the whole map; ``segment_masks[k]`` (H, W) bool of segment k
    (the segments of this window's proposals);
    polygons are lists of (n, 2) ring tensors in full-map pixels (u, v).
    """

    def __init__(
        self,
        density: torch.Tensor,
        metric: SceneMetric,
        segment_masks: Mapping[int, np.ndarray],
        window: Window,
        refinement: Weights = REFINEMENT,
        scoring: Weights = SCORING,
        render_unit: float = RENDER_UNIT,
        render_band: float | None = RENDER_BAND,
    ) -> None:
        self.render_unit = render_unit
        self.render_band = render_band
        self.metric = metric
        self.window = window
        u0, v0, u1, v1 = window
        self.offset = torch.tensor([float(u0), float(v0)], dtype=density.dtype, device=density.device)
        self.height, self.width = v1 - v0, u1 - u0
        self.density = density[v0:v1, u0:u1]
        self.segment_masks = {
            k: torch.as_tensor(m[v0:v1, u0:u1], dtype=density.dtype, device=density.device)
            for k, m in segment_masks.items()
        }
        self.segment_areas = {k: float(m.sum().clamp(min=1.0)) for k, m in self.segment_masks.items()}
        self.refinement = refinement
        self.scoring = scoring

    def render(self, polygons: Sequence[Sequence[torch.Tensor]]) -> RenderedPlan:
        local = [[ring - self.offset.to(ring) for ring in rings] for rings in polygons]
        masks = rasterize_boxes(local, self.height, self.width, unit=self.render_unit, edge_band=self.render_band)
        ones = torch.ones(len(polygons), dtype=self.density.dtype, device=self.density.device)
        order = torch.arange(1, len(polygons) + 1, dtype=self.density.dtype, device=self.density.device)
        return RenderedPlan(masks, masks.weighted_sum(ones), masks.weighted_sum(order))

    def glob_loss(self, plan: RenderedPlan) -> torch.Tensor:
        """L_glob = TV(F_1(P)) / sum_i TV(R(P_i)): 1 for rooms apart, lower for rooms in contact."""
        alone = sum(
            total_variation(torch.nn.functional.pad(crops, (1, 1, 1, 1))) for _, crops, _, _ in plan.masks.blocks
        )
        return total_variation(plan.coverage) / alone.clamp(min=1.0)

    def drift_loss(self, plan: RenderedPlan, segments: Sequence[int]) -> torch.Tensor:
        """L_0: mean over proposals of sum (R(P_i) - M_i)^2 / |M_i| over the polygon's box."""
        terms = []
        for index, crops, top, left in plan.masks.blocks:
            h, w = crops.shape[1:]
            for j, i in enumerate(index.tolist()):
                k = segments[i]
                t, l_ = int(top[j]), int(left[j])
                seg = self.segment_masks[k]
                crop_seg = seg[t : t + h, l_ : l_ + w]
                inside = float(crop_seg.sum())
                outside = self.segment_areas[k] - inside  # segment pixels beyond the polygon's box: all missed
                terms.append((((crops[j] - crop_seg) ** 2).sum() + outside) / self.segment_areas[k])
        return torch.stack(terms).mean()

    def loss(
        self, polygons: Sequence[Sequence[torch.Tensor]], segments: Sequence[int], weights: Weights
    ) -> torch.Tensor:
        """L(P) with the given weights; ``segments[i]`` is the segment that generated ``polygons[i]``."""
        if len(polygons) == 0:
            return self.density.new_zeros(())
        plan = self.render(polygons)
        loss = -weights.f * self.metric(self.density, plan.index, self.window)
        if weights.ang:
            loss = loss + weights.ang * angle_loss(polygons)
        if weights.glob:
            loss = loss + weights.glob * self.glob_loss(plan)
        if weights.zero:
            loss = loss + weights.zero * self.drift_loss(plan, segments)
        return loss
