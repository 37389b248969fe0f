"""Room masks for the evaluator: polygons filled like ``cv2.fillPoly``, label maps, label PNGs.

A :class:`RoomMask` keeps only the bounding box of a room (plus a small margin, so the 5 x 5
erosion behaves as on the full image), which keeps large real maps cheap.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError
from scipy import ndimage

from services.errors import InputError

MARGIN = 3  # px around a crop: wider than the erosion radius, so crop edges act like empty space
WHITE = 250  # grey level from which a label-PNG pixel counts as white (some maps store 254)
MIN_ROOM_PIXELS = 100  # components smaller than this in a label PNG are specks, not rooms


@dataclass(frozen=True)
class RoomMask:
    """A binary room mask stored as a crop: ``crop`` (h, w) bool whose top-left pixel is (top, left)."""

    top: int
    left: int
    crop: np.ndarray

    @property
    def area(self) -> int:
        return int(self.crop.sum())

    def full(self, size: tuple[int, int]) -> np.ndarray:
        """The mask as a full (H, W) bool image."""
        image = np.zeros(size, dtype=bool)
        h, w = self.crop.shape
        image[self.top : self.top + h, self.left : self.left + w] = self.crop
        return image

    def eroded(self, kernel: int) -> RoomMask:
        """Erosion by a ``kernel`` x ``kernel`` square (OpenCV's default border)."""
        if kernel <= 1 or self.crop.size == 0:
            return self
        shrunk = cv2.erode(self.crop.astype(np.uint8), np.ones((kernel, kernel), np.uint8))
        return RoomMask(self.top, self.left, shrunk.astype(bool))

    def intersection(self, other: RoomMask) -> int:
        """Number of pixels in both masks."""
        top, left = max(self.top, other.top), max(self.left, other.left)
        bottom = min(self.top + self.crop.shape[0], other.top + other.crop.shape[0])
        right = min(self.left + self.crop.shape[1], other.left + other.crop.shape[1])
        if bottom <= top or right <= left:
            return 0
        a = self.crop[top - self.top : bottom - self.top, left - self.left : right - self.left]
        b = other.crop[top - other.top : bottom - other.top, left - other.left : right - other.left]
        return int(np.count_nonzero(a & b))


def _window(lo: float, hi: float, limit: int) -> tuple[int, int]:
    start = int(max(0, min(limit, np.floor(lo) - MARGIN)))
    stop = int(max(0, min(limit, np.ceil(hi) + MARGIN + 1)))
    return start, stop


def rasterise(rings: list[np.ndarray], size: tuple[int, int]) -> RoomMask:
    """Fill a polygon given as integer rings (exterior first, then holes) into a ``size`` = (H, W) frame.

    The exterior is filled with its boundary, as ``cv2.fillPoly`` does; pixels strictly inside a
    hole are removed (a hole's own boundary pixels stay in the room).
    """
    height, width = size
    exterior = np.asarray(rings[0], dtype=np.int32)
    top, bottom = _window(exterior[:, 1].min(), exterior[:, 1].max(), height)
    left, right = _window(exterior[:, 0].min(), exterior[:, 0].max(), width)
    crop = np.zeros((bottom - top, right - left), dtype=np.uint8)
    if crop.size:
        shift = np.array([left, top], dtype=np.int32)
        cv2.fillPoly(crop, [exterior - shift], 1)
        holes = [np.asarray(ring, dtype=np.int32) - shift for ring in rings[1:]]
        if holes:
            cv2.fillPoly(crop, holes, 0)
            cv2.polylines(crop, holes, True, 1)
    return RoomMask(top, left, crop.astype(bool))


def masks_from_labels(labels: np.ndarray) -> list[RoomMask]:
    """One RoomMask per positive label of an (H, W) integer label map, in label order (0 = no room)."""
    labels = np.asarray(labels)
    if labels.ndim != 2 or not np.issubdtype(labels.dtype, np.integer):
        raise InputError(f"a label map must be a 2-D integer array, got {labels.dtype} {labels.shape}")
    height, width = labels.shape
    masks = []
    for value, window in enumerate(ndimage.find_objects(np.clip(labels, 0, None)), start=1):
        if window is None:
            continue
        top, bottom = max(0, window[0].start - MARGIN), min(height, window[0].stop + MARGIN)
        left, right = max(0, window[1].start - MARGIN), min(width, window[1].stop + MARGIN)
        masks.append(RoomMask(top, left, labels[top:bottom, left:right] == value))
    return masks


def masks_from_arrays(masks: list[np.ndarray]) -> list[RoomMask]:
    """RoomMasks from full (H, W) boolean masks (they may overlap)."""
    result = []
    for mask in masks:
        mask = np.asarray(mask, dtype=bool)
        if mask.ndim != 2:
            raise InputError(f"a room mask must be 2-D, got shape {mask.shape}")
        rows, cols = np.nonzero(mask)
        if len(rows) == 0:
            result.append(RoomMask(0, 0, np.zeros((0, 0), dtype=bool)))
            continue
        top, bottom = _window(rows.min(), rows.max(), mask.shape[0])
        left, right = _window(cols.min(), cols.max(), mask.shape[1])
        result.append(RoomMask(top, left, mask[top:bottom, left:right].copy()))
    return result


def room_labels_from_png(path: str | Path, white: int = WHITE, min_pixels: int = MIN_ROOM_PIXELS) -> np.ndarray:
    """Room label map (H, W) int32 of a segmentation PNG: each 4-connected component of white pixels is a room.

    ``white``: lowest grey level (0-255) counted as white; components under ``min_pixels`` are dropped.
    Labels are 1..K in raster order of the components; 0 is no room.
    """
    try:
        with Image.open(path) as image:
            grey = np.asarray(image.convert("L"))
    except (OSError, UnidentifiedImageError) as exc:
        raise InputError(f"cannot read segmentation image {path}: {exc}") from exc
    count, labels, stats, _ = cv2.connectedComponentsWithStats((grey >= white).astype(np.uint8), connectivity=4)
    keep = np.zeros(count, dtype=np.int32)
    big = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= min_pixels)
    big = big[big > 0]
    keep[big] = np.arange(1, len(big) + 1)
    return keep[labels]


def room_masks_from_label_png(
    path: str | Path, white: int = WHITE, min_pixels: int = MIN_ROOM_PIXELS
) -> list[np.ndarray]:
    """Full (H, W) bool masks, one per room of a segmentation PNG (see :func:`room_labels_from_png`)."""
    labels = room_labels_from_png(path, white, min_pixels)
    return [labels == value for value in range(1, int(labels.max()) + 1)]


def labels_from_masks(masks: list[np.ndarray] | list[RoomMask], size: tuple[int, int]) -> np.ndarray:
    """An (H, W) int32 label map 1..N from room masks; where masks overlap the later one wins."""
    labels = np.zeros(size, dtype=np.int32)
    for value, mask in enumerate(masks, start=1):
        full = mask.full(size) if isinstance(mask, RoomMask) else np.asarray(mask, dtype=bool)
        if full.shape != tuple(size):
            raise InputError(f"room mask of shape {full.shape} does not fit a {size} frame")
        labels[full] = value
    return labels
