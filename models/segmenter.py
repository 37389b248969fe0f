"""Room segmenter: a small U-Net from the pipeline's evidence to room-interior and room-boundary maps, and
the extraction of room instances at several thresholds (MonteFloor's room segments, Sec. "Generating Room
Proposals"; the paper uses Mask R-CNN, here a U-Net without torchvision).

Input: the channels of ``services.floorplan.evidence.Evidence`` (``evidence_channels``: density scaled to
walls = 1, wall pixels, room interior, virtual walls across openings), which read alike for scanned
point clouds and laser occupancy maps, resampled to the network's working resolution
(``WORK_MPP``, the checkpoint's ``metres_per_pixel``); the maps come back at the evidence's resolution.

Instances: a pixel is a room pixel when ``interior > 0.5``; seeds are the room pixels with
``boundary < t``; each seed component is grown back over the room pixels by watershed on the boundary
map. A low ``t`` splits rooms (over-segmentation), a high ``t`` merges them (under-segmentation); the
masks of all thresholds, deduplicated, are alternatives for the search to choose among.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as nnf
from scipy import ndimage
from skimage.segmentation import watershed
from torch import nn

from models.loading import load_network
from services.errors import InputError

WEIGHTS = Path(__file__).resolve().parent / "weights" / "segmenter.pt"
THRESHOLDS = (0.2, 0.4, 0.6, 0.8)
EROSIONS_M = (0.0, 0.2, 0.4)  # seed erosions: separate rooms joined by openings narrower than twice these
CHANNELS = ("density", "wall", "interior", "virtual")  # evidence_channels, in this order
WORK_MPP = 0.08  # the network's working resolution, metres per pixel
MAX_PIXELS = 16_000_000


def _double_conv(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
        nn.Conv2d(c_out, c_out, 3, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class RoomSegmenter(nn.Module):
    """U-Net: evidence channels (B, C, H, W) in [0, 1] (``CHANNELS``) -> logits (B, 2, H, W) of (room interior,
    room boundary); any H, W."""

    def __init__(self, width: int = 16, levels: int = 4, in_channels: int = len(CHANNELS)) -> None:
        super().__init__()
        self.width, self.levels, self.in_channels = width, levels, in_channels
        chans = [width * 2**i for i in range(levels + 1)]
        self.down = nn.ModuleList([_double_conv(in_channels, chans[0])])
        self.down.extend(_double_conv(chans[i], chans[i + 1]) for i in range(levels))
        self.up = nn.ModuleList(_double_conv(chans[i + 1] + chans[i], chans[i]) for i in reversed(range(levels)))
        self.out = nn.Conv2d(chans[0], 2, 1)

    def forward(self, channels: torch.Tensor) -> torch.Tensor:
        if channels.dim() != 4 or channels.shape[1] != self.in_channels:
            raise InputError(
                f"segmenter wants evidence of shape (B, {self.in_channels}, H, W), got {tuple(channels.shape)}"
            )
        h, w = channels.shape[-2:]
        step = 2**self.levels
        x = nnf.pad(channels.clamp(0.0, 1.0), (0, (-w) % step, 0, (-h) % step))
        skips = []
        for i, block in enumerate(self.down):
            x = block(x if i == 0 else nnf.max_pool2d(x, 2))
            skips.append(x)
        skips.pop()
        for block in self.up:
            skip = skips.pop()
            x = block(torch.cat([nnf.interpolate(x, size=skip.shape[-2:], mode="nearest"), skip], dim=1))
        return self.out(x)[..., :h, :w]


def _build_segmenter(checkpoint: dict) -> RoomSegmenter:
    network = RoomSegmenter(**checkpoint.get("config", {}))
    network.metres_per_pixel = checkpoint.get("metres_per_pixel")
    return network


def load_segmenter(device: torch.device | str | None = None, path: Path | None = None) -> RoomSegmenter:
    """The shipped segmenter in eval mode on ``device`` (default: CUDA if present), loaded once per process.

    ``network.metres_per_pixel`` holds its working resolution (None if unknown: maps are not resampled).
    """
    return load_network("segmenter", Path(path) if path is not None else WEIGHTS, _build_segmenter, device)  # type: ignore[return-value]


def _check_size(size: int) -> None:
    if size > MAX_PIXELS:
        from services.errors import LimitExceeded

        raise LimitExceeded(f"a map of {size} pixels exceeds the segmenter's limit of {MAX_PIXELS}")


def _check_density(density: np.ndarray) -> np.ndarray:
    density = np.asarray(density)
    if density.ndim != 2 or min(density.shape) < 8:
        raise InputError(f"density map must be a 2D array of at least 8x8 pixels, got shape {density.shape}")
    _check_size(density.size)
    density = density.astype(np.float32)
    if not np.isfinite(density).all():
        raise InputError("density map holds NaN or infinite values")
    return np.clip(density, 0.0, 1.0)


def as_evidence(source, metres_per_pixel: float | None = None, free: np.ndarray | None = None):
    """``source`` if it is an ``Evidence``, else the evidence of a density map (H, W) in [0, 1] at
    ``metres_per_pixel`` (default ``WORK_MPP``) with known free space ``free`` (occupancy maps)."""
    from services.floorplan.evidence import Evidence, compute_evidence

    if isinstance(source, Evidence):
        _check_size(source.density.size)
        return source
    density = _check_density(source)
    return compute_evidence(density, metres_per_pixel or WORK_MPP, free)


def evidence_channels(evidence) -> np.ndarray:
    """The network's input (C, H, W) float32 in [0, 1] from an ``Evidence``, channels as ``CHANNELS``."""
    virtual = evidence.virtual if evidence.virtual is not None else np.zeros(evidence.shape, bool)
    return np.stack([np.clip(evidence.density, 0.0, 1.0), evidence.wall, evidence.interior, virtual]).astype(np.float32)


def resample(channels: np.ndarray, scale: float) -> np.ndarray:
    """(C, H, W) maps scaled by ``scale`` (area averaging when shrinking: thin walls become faint, not lost)."""
    if abs(scale - 1.0) < 0.02:
        return channels
    h, w = channels.shape[-2:]
    size = (max(8, round(w * scale)), max(8, round(h * scale)))
    mode = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    return np.stack([cv2.resize(c, size, interpolation=mode) for c in channels])


def working_channels(evidence, metres_per_pixel: float = WORK_MPP) -> np.ndarray:
    """``evidence_channels`` resampled to ``metres_per_pixel`` (training and inference go through here)."""
    return resample(evidence_channels(evidence), evidence.metres_per_pixel / metres_per_pixel)


@torch.no_grad()
def predict_maps(
    source,
    network: RoomSegmenter | None = None,
    metres_per_pixel: float | None = None,
    free: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Evidence (or a density map (H, W), see ``as_evidence``) -> (interior, boundary) probabilities (H, W)
    float32 at the evidence's resolution; the network runs at its working resolution."""
    evidence = as_evidence(source, metres_per_pixel, free)
    network = network if network is not None else load_segmenter()
    h, w = evidence.shape
    work_mpp = getattr(network, "metres_per_pixel", None) or evidence.metres_per_pixel
    image = working_channels(evidence, work_mpp)
    device = next(network.parameters()).device
    logits = network(torch.from_numpy(np.ascontiguousarray(image))[None].to(device))
    probs = torch.sigmoid(logits)[0].cpu().numpy()
    if probs.shape[-2:] != (h, w):
        probs = np.stack([cv2.resize(p, (w, h), interpolation=cv2.INTER_LINEAR) for p in probs])
    return probs[0], probs[1]


def instances_from_maps(
    interior: np.ndarray,
    boundary: np.ndarray,
    thresholds: Sequence[float] = THRESHOLDS,
    min_area_px: int = 30,
    dedupe_iou: float = 0.95,
    erosions_px: Sequence[float] = (0.0,),
) -> list[np.ndarray]:
    """Room instances (list of (H, W) bool masks) at every boundary threshold, near-duplicates removed.

    ``erosions_px``: seeds are also cut back to pixels farther than each value from a non-seed pixel,
    which separates rooms joined by an opening narrower than twice that value.
    """
    region = interior > 0.5
    masks: list[np.ndarray] = []
    kept: list[tuple[np.ndarray, tuple[int, int, int, int], int]] = []  # (crop, box, area)
    for t, erosion in ((t, e) for e in erosions_px for t in thresholds):
        seeds = (region & (boundary < t)).astype(np.uint8)
        if erosion > 0:
            seeds = (cv2.distanceTransform(seeds, cv2.DIST_L2, 3) > erosion).astype(np.uint8)
        count, markers = cv2.connectedComponents(seeds, connectivity=4)
        sizes = np.bincount(markers.ravel(), minlength=count)
        small = sizes < min_area_px
        small[0] = True
        markers[small[markers]] = 0
        if markers.max() == 0:
            continue
        labels = watershed(boundary, markers, mask=region)
        for index, box in enumerate(ndimage.find_objects(labels), start=1):
            if box is None:
                continue
            crop = labels[box] == index
            area = int(crop.sum())
            if area < min_area_px or any(_iou_boxed(crop, box, area, *other) >= dedupe_iou for other in kept):
                continue
            box4 = (box[0].start, box[0].stop, box[1].start, box[1].stop)
            kept.append((crop, box4, area))
            mask = np.zeros(region.shape, dtype=bool)
            mask[box] = crop
            masks.append(mask)
    return masks


def _iou_boxed(crop: np.ndarray, box: tuple[slice, slice], area: int, other: np.ndarray, obox, other_area) -> float:
    """IoU of two masks given as crops in their bounding boxes."""
    v0, v1 = max(box[0].start, obox[0]), min(box[0].stop, obox[1])
    u0, u1 = max(box[1].start, obox[2]), min(box[1].stop, obox[3])
    if v0 >= v1 or u0 >= u1:
        return 0.0
    a = crop[v0 - box[0].start : v1 - box[0].start, u0 - box[1].start : u1 - box[1].start]
    b = other[v0 - obox[0] : v1 - obox[0], u0 - obox[2] : u1 - obox[2]]
    inter = int(np.logical_and(a, b).sum())
    return inter / (area + other_area - inter)


def segment_instances(
    source,
    thresholds: Sequence[float] = THRESHOLDS,
    network: RoomSegmenter | None = None,
    metres_per_pixel: float | None = None,
    min_area_px: int = 30,
    erosions_m: Sequence[float] = EROSIONS_M,
    free: np.ndarray | None = None,
) -> list[np.ndarray]:
    """Room segments of an ``Evidence`` or a density map (H, W) (``as_evidence``: ``metres_per_pixel``,
    known free space ``free``): list of (H, W) bool masks over all ``thresholds`` and seed erosions (metres)."""
    network = network if network is not None else load_segmenter()
    evidence = as_evidence(source, metres_per_pixel, free)
    interior, boundary = predict_maps(evidence, network)
    erosions = [e / evidence.metres_per_pixel for e in erosions_m]
    return instances_from_maps(interior, boundary, thresholds, min_area_px, erosions_px=erosions)


class LearnedSegmenter:
    """The pipeline's ``Segmenter`` interface (``services.floorplan.segments``) on the learned segmenter:
    evidence -> room segments over all thresholds and seed erosions, plus the paper's merges of
    overlapping segments."""

    def __init__(
        self,
        thresholds: Sequence[float] = THRESHOLDS,
        min_area_m2: float = 0.6,
        device: torch.device | str | None = None,
        path: Path | None = None,
        erosions_m: Sequence[float] = EROSIONS_M,
    ) -> None:
        self.thresholds = tuple(thresholds)
        self.erosions_m = tuple(erosions_m)
        self.min_area_m2 = min_area_m2
        self.device = device
        self.path = path

    def __call__(self, evidence) -> list:
        from services.floorplan.segments import Segment, dedupe, merge_overlapping

        mpp = evidence.metres_per_pixel
        network = load_segmenter(self.device, self.path)
        interior, boundary = predict_maps(evidence, network)
        erosions = [e / mpp for e in self.erosions_m]
        min_area = max(1, int(self.min_area_m2 / mpp**2))
        masks = instances_from_maps(interior, boundary, self.thresholds, min_area, erosions_px=erosions)
        segments = [Segment(mask, source="unet") for mask in masks]
        return dedupe(merge_overlapping(segments))
