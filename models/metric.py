"""The metric network f(I, F(P)) of MonteFloor (Sec. "Metric Network"): predicted IoU of a plan.

f takes the density map I and the index image F(P) = sum_i i R(P_i) (Eq. F) and returns one value
in [0, 1], trained to predict the IoU of the plan against the ground truth (see ``models.data``).

Encoding of F (documented deviation from feeding raw F): the raw values of F depend on the room
count and on the (shuffled) order of the rooms, so the network sees three normalised channels
computed differentiably from F:

- occupancy ``clamp(F, 0, 1)``: inside some room;
- scaled index ``F / max(1, max F)`` (the normaliser is detached): which pixels share a room;
- edges ``tanh(|dF/du| + |dF/dv|)`` (forward differences): room outlines and walls between rooms.

The network is fully convolutional with global average and max pooling, so it runs on any map size,
and it is differentiable w.r.t. F (refinement back-propagates through it). The density map enters as
its square root (``prepare_density``): scan maps normalised by a percentile have faint walls.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as nnf
from torch import nn

from models.loading import load_network
from services.errors import InputError

WEIGHTS = Path(__file__).resolve().parent / "weights" / "metric.pt"
PLAN_CHANNELS = 3


def encode_plan(index_image: torch.Tensor) -> torch.Tensor:
    """Index image F (B, 1, H, W) -> (B, 3, H, W): occupancy, scaled index, edges (see module doc)."""
    occupancy = index_image.clamp(0.0, 1.0)
    scale = index_image.detach().flatten(1).amax(dim=1).clamp(min=1.0).view(-1, 1, 1, 1)
    scaled = index_image / scale
    du = (index_image[..., :, 1:] - index_image[..., :, :-1]).abs()
    dv = (index_image[..., 1:, :] - index_image[..., :-1, :]).abs()
    du = nnf.pad(du, (0, 1, 0, 0))
    dv = nnf.pad(dv, (0, 0, 0, 1))
    edges = torch.tanh(du + dv)
    return torch.cat([occupancy, scaled, edges], dim=1)


def prepare_density(density: torch.Tensor) -> torch.Tensor:
    """The networks' view of a density map in [0, 1]: its square root, which lifts faint walls."""
    return density.clamp(0.0, 1.0).sqrt()


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=2, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
        nn.Conv2d(c_out, c_out, 3, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class MetricNetwork(nn.Module):
    """f(I, F(P)) -> predicted IoU in [0, 1]; forward(density (B,1,H,W), index_image (B,1,H,W)) -> (B,)."""

    def __init__(self, width: int = 16) -> None:
        super().__init__()
        self.width = width
        chans = [1 + PLAN_CHANNELS, width, 2 * width, 4 * width, 4 * width, 8 * width]
        self.features = nn.Sequential(*[_block(a, b) for a, b in zip(chans[:-1], chans[1:], strict=True)])
        self.head = nn.Sequential(nn.Linear(2 * chans[-1], 4 * width), nn.ReLU(inplace=True), nn.Linear(4 * width, 1))

    def forward(self, density: torch.Tensor, index_image: torch.Tensor) -> torch.Tensor:
        if density.dim() != 4 or density.shape[1] != 1 or density.shape != index_image.shape:
            raise InputError(
                f"metric network wants density and index image of shape (B, 1, H, W), "
                f"got {tuple(density.shape)} and {tuple(index_image.shape)}"
            )
        x = torch.cat([prepare_density(density), encode_plan(index_image)], dim=1)
        x = self.features(x)
        pooled = torch.cat([x.mean(dim=(2, 3)), x.amax(dim=(2, 3))], dim=1)
        return torch.sigmoid(self.head(pooled)).squeeze(1)


def load_metric_network(device: torch.device | str | None = None, path: Path | None = None) -> MetricNetwork:
    """The shipped metric network in eval mode on ``device`` (default: CUDA if present), loaded once per process."""
    return load_network("metric", Path(path) if path is not None else WEIGHTS, _build_metric, device)  # type: ignore[return-value]


def _build_metric(checkpoint: dict) -> MetricNetwork:
    return MetricNetwork(**checkpoint.get("config", {}))
