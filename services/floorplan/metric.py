"""The metric f(I, F(P)) of MonteFloor's scene loss (paper l.358): how well a floor plan fits the map.

The paper trains a network to predict the IoU of a plan against the ground truth from the density
map I and the index image F(P) = sum_i i R(P_i). Anything with the ``SceneMetric`` signature can
play that role: ``NetworkMetric`` wraps the learned network (``models.metric.MetricNetwork``),
``ClassicalMetric`` is the stand-in that needs no training.

ClassicalMetric (documented stand-in, not the paper's network). From the evidence of the map it
scores a plan by two IoU-like terms in [0, 1]:

- region agreement: the soft IoU between the rooms' occupancy clamp(F, 0, 1) and the interior
  evidence E (free floor, small clutter holes filled). Covering walls or unscanned space, or
  missing free floor, lowers it; a covered wall pixel counts ``1 + gamma`` times in the union, so a
  room drawn across the wall between two rooms pays for it. Its gradient pushes each edge outward
  over free floor and stops it at walls (a region-based active contour);
- boundary agreement: the mean blurred wall evidence under the soft room outlines
  tanh(|dF/du| + |dF/dv|), i.e. "edges lie on walls, corners on wall corners". It separates a room
  split in two (the split line crosses free floor) from the true room, and pulls edges onto walls.

f = (1 - beta) * region + beta * boundary. It behaves like an IoU (1 for a plan whose rooms exactly
fill the free floor and whose outlines all lie on walls) but it is *not* a learned estimate of the
IoU against a ground truth: it cannot know about rooms the scan does not show.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from services.floorplan.evidence import Evidence

Window = tuple[int, int, int, int]  # (u0, v0, u1, v1) pixels, end-exclusive


class SceneMetric(Protocol):
    """f(I, F(P)) -> predicted IoU (scalar tensor in [0, 1]), differentiable w.r.t. ``index_image``.

    ``density`` and ``index_image`` are (h, w) crops of the map at ``window`` of the full map.
    """

    def __call__(self, density: torch.Tensor, index_image: torch.Tensor, window: Window) -> torch.Tensor: ...


def soft_edges(image: torch.Tensor) -> torch.Tensor:
    """tanh(|d/du| + |d/dv|) of an (h, w) image with forward differences, zero-padded to (h, w)."""
    du = (image[:, 1:] - image[:, :-1]).abs()
    dv = (image[1:, :] - image[:-1, :]).abs()
    du = torch.nn.functional.pad(du, (0, 1, 0, 0))
    dv = torch.nn.functional.pad(dv, (0, 0, 0, 1))
    return torch.tanh(du + dv)


@dataclass
class ClassicalMetric:
    """The classical stand-in for the metric network (module docstring); ``beta`` weighs the boundary term."""

    evidence: Evidence
    beta: float = 0.5
    gamma: float = 4.0
    device: torch.device | str = "cpu"

    def __post_init__(self) -> None:
        ev = self.evidence
        self._interior = torch.as_tensor(ev.interior, dtype=torch.float32, device=self.device)
        self._wall = torch.as_tensor(ev.wall_soft, dtype=torch.float32, device=self.device)
        self._blocked = torch.as_tensor(ev.wall & ~ev.interior, dtype=torch.float32, device=self.device)

    def crops(self, window: Window) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        u0, v0, u1, v1 = window
        return self._interior[v0:v1, u0:u1], self._wall[v0:v1, u0:u1], self._blocked[v0:v1, u0:u1]

    def region(self, occupancy: torch.Tensor, window: Window) -> torch.Tensor:
        interior, _, blocked = self.crops(window)
        interior = interior.to(occupancy)
        inter = (occupancy * interior).sum()
        union = interior.sum() + (occupancy * (1.0 - interior + self.gamma * blocked.to(occupancy))).sum()
        return inter / union.clamp(min=1.0)

    def boundary(self, edges: torch.Tensor, window: Window) -> torch.Tensor:
        _, wall, _ = self.crops(window)
        return (edges * wall.to(edges)).sum() / edges.sum().clamp(min=1e-6)

    def __call__(self, density: torch.Tensor, index_image: torch.Tensor, window: Window) -> torch.Tensor:
        occupancy = index_image.clamp(0.0, 1.0)
        edges = soft_edges(index_image)
        return (1.0 - self.beta) * self.region(occupancy, window) + self.beta * self.boundary(edges, window)

    def room_scores(self, masks: np.ndarray) -> list[float]:
        """Each room's own fit in [0, 1]: (1 - beta) * share of its area on interior evidence + beta * its
        outline's mean wall evidence; ``masks`` (P, H, W) binary on the full map."""
        interior = self.evidence.interior
        wall = self.evidence.wall_soft
        out = []
        for mask in masks:
            m = torch.as_tensor(mask, dtype=torch.float32)
            area = float(m.sum())
            if area <= 0:
                out.append(0.0)
                continue
            precision = float((mask * interior).sum()) / area
            edges = soft_edges(m).numpy()
            bound = float((edges * wall).sum() / max(edges.sum(), 1e-6))
            out.append((1.0 - self.beta) * precision + self.beta * bound)
        return out


@dataclass
class NetworkMetric:
    """Adapter of a learned ``MetricNetwork`` (forward(density (B,1,H,W), index (B,1,H,W)) -> (B,))."""

    network: torch.nn.Module

    def __call__(self, density: torch.Tensor, index_image: torch.Tensor, window: Window) -> torch.Tensor:
        return self.network(density[None, None], index_image[None, None])[0]
