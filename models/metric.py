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
and it is differentiable w.r.t. F (refinement back-propagates through it).

Map channels (``evidence_channels`` of the checkpoint):

- 4 (the shipped weights' kind when ``metres_per_pixel`` is set): the pipeline's ``Evidence`` as the
  room segmenter reads it (``models.segmenter.evidence_channels``: density scaled so walls = 1, wall,
  interior, virtual walls) at the working resolution ``metres_per_pixel`` (0.08 m/px). ``EvidenceMetric``
  holds a map's evidence and plays the pipeline's ``SceneMetric``: it crops the evidence at the window,
  resamples it and F (area averaging, differentiable w.r.t. F) to the working resolution and calls f;
- 1 (older weights): the density map's square root (``prepare_density``), at the map's resolution.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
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
    """f(I, F(P)) -> predicted IoU in [0, 1]; forward(maps (B,C,H,W), index_image (B,1,H,W)) -> (B,).

    ``maps``: the density map (C = 1) or the evidence channels (C = ``evidence_channels``, see module doc).
    """

    def __init__(self, width: int = 16, evidence_channels: int = 1, metres_per_pixel: float | None = None) -> None:
        super().__init__()
        self.width = width
        self.evidence_channels = evidence_channels
        self.metres_per_pixel = metres_per_pixel
        chans = [evidence_channels + PLAN_CHANNELS, width, 2 * width, 4 * width, 4 * width, 8 * width]
        self.features = nn.Sequential(*[_block(a, b) for a, b in zip(chans[:-1], chans[1:], strict=True)])
        self.head = nn.Sequential(nn.Linear(2 * chans[-1], 4 * width), nn.ReLU(inplace=True), nn.Linear(4 * width, 1))

    def scene_metric(self, evidence) -> EvidenceMetric | None:
        """The pipeline's ``SceneMetric`` on the map's ``evidence`` (None for a density-only network)."""
        return EvidenceMetric(self, evidence) if self.evidence_channels > 1 else None

    def forward(self, maps: torch.Tensor, index_image: torch.Tensor) -> torch.Tensor:
        c = self.evidence_channels
        if (
            maps.dim() != 4
            or index_image.dim() != 4
            or maps.shape[1] != c
            or index_image.shape[1] != 1
            or maps.shape[0] != index_image.shape[0]
            or maps.shape[2:] != index_image.shape[2:]
        ):
            hint = " (evidence weights: call through models.metric.EvidenceMetric)" if c > 1 else ""
            raise InputError(
                f"metric network wants maps (B, {c}, H, W) and an index image (B, 1, H, W), "
                f"got {tuple(maps.shape)} and {tuple(index_image.shape)}{hint}"
            )
        maps = prepare_density(maps) if c == 1 else maps.clamp(0.0, 1.0)
        x = torch.cat([maps, encode_plan(index_image)], dim=1)
        x = self.features(x)
        pooled = torch.cat([x.mean(dim=(2, 3)), x.amax(dim=(2, 3))], dim=1)
        return torch.sigmoid(self.head(pooled)).squeeze(1)


def resample_index(index_image: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """F (B, 1, H, W) at ``size`` (area averaging when shrinking, bilinear when growing), differentiable."""
    if tuple(index_image.shape[-2:]) == tuple(size):
        return index_image
    if size[0] <= index_image.shape[-2] and size[1] <= index_image.shape[-1]:
        return nnf.interpolate(index_image, size=size, mode="area")
    return nnf.interpolate(index_image, size=size, mode="bilinear", align_corners=False)


class EvidenceMetric:
    """The pipeline's ``SceneMetric`` for an evidence network: holds the map's ``Evidence``.

    ``metric(density, index_image, window)`` (the ``SceneMetric`` call; ``density`` is ignored, the
    evidence is used instead) crops the evidence channels at ``window`` (u0, v0, u1, v1) of the full map,
    resamples them and F to the network's working resolution and returns f as a scalar tensor.
    """

    def __init__(self, network: MetricNetwork, evidence, device: torch.device | str | None = None) -> None:
        from models.segmenter import evidence_channels

        self.network = network
        self.device = device if device is not None else next(network.parameters()).device
        self.channels = evidence_channels(evidence)
        work = network.metres_per_pixel or evidence.metres_per_pixel
        self.scale = evidence.metres_per_pixel / work
        self._cache: dict[tuple, torch.Tensor] = {}

    def maps(self, window: tuple[int, int, int, int]) -> torch.Tensor:
        """The network's map input (1, C, h, w) for ``window`` at the working resolution (cached)."""
        if window not in self._cache:
            from models.segmenter import resample

            u0, v0, u1, v1 = window
            crop = np.ascontiguousarray(self.channels[:, v0:v1, u0:u1])
            maps = resample(crop, self.scale) if crop.shape[1] >= 8 and crop.shape[2] >= 8 else crop
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[window] = torch.from_numpy(np.ascontiguousarray(maps))[None].to(self.device)
        return self._cache[window]

    def __call__(self, density: torch.Tensor, index_image: torch.Tensor, window: tuple[int, int, int, int]):
        maps = self.maps(tuple(int(x) for x in window))
        index = resample_index(index_image[None, None].to(maps.dtype), tuple(maps.shape[-2:]))
        return self.network(maps, index)[0]


def load_metric_network(device: torch.device | str | None = None, path: Path | None = None) -> MetricNetwork:
    """The shipped metric network in eval mode on ``device`` (default: CUDA if present), loaded once per process."""
    return load_network("metric", Path(path) if path is not None else WEIGHTS, _build_metric, device)  # type: ignore[return-value]


def _build_metric(checkpoint: dict) -> MetricNetwork:
    return MetricNetwork(**checkpoint.get("config", {}))
