"""Room segmenter: a small U-Net from a density map to room-interior and room-boundary maps, and the
extraction of room instances at several thresholds (MonteFloor's room segments, Sec. "Generating Room
Proposals"; the paper uses Mask R-CNN, here a U-Net without torchvision).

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
from models.metric import prepare_density
from services.errors import InputError

WEIGHTS = Path(__file__).resolve().parent / "weights" / "segmenter.pt"
THRESHOLDS = (0.2, 0.4, 0.6, 0.8)
EROSIONS_M = (0.0, 0.2, 0.4)  # seed erosions: separate rooms joined by openings narrower than twice these
FREE_FLOOR_LEVEL = 0.1  # density given to known free floor without points (training range 0-0.25)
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
    """U-Net: density (B, 1, H, W) in [0, 1] -> logits (B, 2, H, W) of (room interior, room boundary); any H, W."""

    def __init__(self, width: int = 16, levels: int = 4) -> None:
        super().__init__()
        self.width, self.levels = width, levels
        chans = [width * 2**i for i in range(levels + 1)]
        self.down = nn.ModuleList([_double_conv(1, chans[0])])
        self.down.extend(_double_conv(chans[i], chans[i + 1]) for i in range(levels))
        self.up = nn.ModuleList(_double_conv(chans[i + 1] + chans[i], chans[i]) for i in reversed(range(levels)))
        self.out = nn.Conv2d(chans[0], 2, 1)

    def forward(self, density: torch.Tensor) -> torch.Tensor:
        if density.dim() != 4 or density.shape[1] != 1:
            raise InputError(f"segmenter wants a density map of shape (B, 1, H, W), got {tuple(density.shape)}")
        h, w = density.shape[-2:]
        step = 2**self.levels
        x = nnf.pad(prepare_density(density), (0, (-w) % step, 0, (-h) % step))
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

    ``network.metres_per_pixel`` holds the typical resolution of its training maps (None if unknown).
    """
    return load_network("segmenter", Path(path) if path is not None else WEIGHTS, _build_segmenter, device)  # type: ignore[return-value]


def _check_density(density: np.ndarray) -> np.ndarray:
    density = np.asarray(density)
    if density.ndim != 2 or min(density.shape) < 8:
        raise InputError(f"density map must be a 2D array of at least 8x8 pixels, got shape {density.shape}")
    if density.size > MAX_PIXELS:
        from services.errors import LimitExceeded

        raise LimitExceeded(f"density map of {density.size} pixels exceeds the segmenter's limit of {MAX_PIXELS}")
    density = density.astype(np.float32)
    if not np.isfinite(density).all():
        raise InputError("density map holds NaN or infinite values")
    return np.clip(density, 0.0, 1.0)


@torch.no_grad()
def predict_maps(
    density: np.ndarray,
    network: RoomSegmenter | None = None,
    metres_per_pixel: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Density (H, W) in [0, 1] -> (interior, boundary) probabilities (H, W) float32.

    With ``metres_per_pixel`` the map is resampled to the network's training resolution and back.
    """
    density = _check_density(density)
    network = network if network is not None else load_segmenter()
    h, w = density.shape
    image = density
    train_mpp = getattr(network, "metres_per_pixel", None)
    scale = metres_per_pixel / train_mpp if metres_per_pixel and train_mpp else 1.0
    if abs(scale - 1.0) > 0.1:
        size = (max(8, round(w * scale)), max(8, round(h * scale)))
        # a max-filter before shrinking keeps thin walls visible
        if scale < 1.0:
            k = int(np.ceil(1.0 / scale))
            image = cv2.dilate(image, np.ones((k, k), np.uint8))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    device = next(network.parameters()).device
    logits = network(torch.from_numpy(np.ascontiguousarray(image))[None, None].to(device))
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
    density: np.ndarray,
    thresholds: Sequence[float] = THRESHOLDS,
    network: RoomSegmenter | None = None,
    metres_per_pixel: float | None = None,
    min_area_px: int = 30,
    erosions_m: Sequence[float] = EROSIONS_M,
    free: np.ndarray | None = None,
) -> list[np.ndarray]:
    """Room segments of a density map (H, W): list of (H, W) bool masks over all ``thresholds`` and seed
    erosions (metres; converted with ``metres_per_pixel``, else with the network's training resolution).

    ``free`` (H, W) bool: known free floor (occupancy maps); its zero-density pixels get FREE_FLOOR_LEVEL.
    """
    network = network if network is not None else load_segmenter()
    if free is not None:
        density = np.where((np.asarray(density) == 0) & free, FREE_FLOOR_LEVEL, density).astype(np.float32)
    interior, boundary = predict_maps(density, network, metres_per_pixel)
    mpp = metres_per_pixel or getattr(network, "metres_per_pixel", None) or 0.07
    erosions = [e / mpp for e in erosions_m]
    return instances_from_maps(interior, boundary, thresholds, min_area_px, erosions_px=erosions)


class LearnedSegmenter:
    """The pipeline's ``Segmenter`` interface (``services.floorplan.segments``) on the learned segmenter:
    evidence -> room segments over all thresholds, plus the paper's merges of overlapping segments.

    Free pixels of the evidence with zero density (an occupancy map's free space reads 0, as the outside)
    are given FREE_FLOOR_LEVEL, as a scanned floor; without it the network cannot tell rooms from outside."""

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
        # free floor with no density (occupancy maps: free = 0 like the outside) gets a scanned floor's faint level
        density = np.where((evidence.density == 0) & evidence.free, FREE_FLOOR_LEVEL, evidence.density)
        interior, boundary = predict_maps(density.astype(np.float32), network, mpp)
        erosions = [e / mpp for e in self.erosions_m]
        min_area = max(1, int(self.min_area_m2 / mpp**2))
        masks = instances_from_maps(interior, boundary, self.thresholds, min_area, erosions_px=erosions)
        segments = [Segment(mask, source="unet") for mask in masks]
        return dedupe(merge_overlapping(segments))
