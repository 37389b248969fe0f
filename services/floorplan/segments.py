"""Room segments: binary masks of candidate rooms on the density map (paper: Mask R-CNN instances).

A ``Segmenter`` maps the evidence of a density map to possibly overlapping room segments. The
learned segmenter (``models/``) plugs in behind the same interface; ``ClassicalSegmenter`` is the
no-learning one: the free space is cut into rooms by a marker-based watershed on its distance
transform, at several marker thresholds, so that over- and under-segmented alternatives of the
same rooms compete in the game. As in the paper, every pair of segments that overlaps by more
than 5% is also merged into an extra segment, keeping both originals.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy import ndimage
from skimage.segmentation import watershed

from services.floorplan.evidence import Evidence, fill_small_holes


@dataclass
class Segment:
    """One room segment: ``mask`` (H, W) bool; ``bbox`` = (u0, v0, u1, v1) inclusive-exclusive pixels."""

    mask: np.ndarray
    source: str = ""
    score: float = 1.0
    bbox: tuple[int, int, int, int] = field(init=False)

    def __post_init__(self) -> None:
        rows = np.flatnonzero(self.mask.any(axis=1))
        cols = np.flatnonzero(self.mask.any(axis=0))
        if rows.size == 0:
            self.bbox = (0, 0, 0, 0)
        else:
            self.bbox = (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)

    @property
    def area(self) -> int:
        return int(self.mask.sum())


class Segmenter(Protocol):
    """Anything that turns evidence into (possibly overlapping) room segments."""

    def __call__(self, evidence: Evidence) -> list[Segment]: ...


def overlap_fraction(a: Segment, b: Segment) -> float:
    """|a and b| / min(|a|, |b|), computed on the bounding-box intersection."""
    u0, v0 = max(a.bbox[0], b.bbox[0]), max(a.bbox[1], b.bbox[1])
    u1, v1 = min(a.bbox[2], b.bbox[2]), min(a.bbox[3], b.bbox[3])
    if u1 <= u0 or v1 <= v0:
        return 0.0
    inter = int((a.mask[v0:v1, u0:u1] & b.mask[v0:v1, u0:u1]).sum())
    return inter / max(1, min(a.area, b.area))


def iou(a: Segment, b: Segment) -> float:
    frac = overlap_fraction(a, b)
    if frac == 0.0:
        return 0.0
    inter = frac * min(a.area, b.area)
    return inter / max(1.0, a.area + b.area - inter)


def dedupe(segments: Sequence[Segment], max_iou: float = 0.9) -> list[Segment]:
    """Drop segments that repeat an earlier one (IoU above ``max_iou``)."""
    kept: list[Segment] = []
    for seg in segments:
        if all(iou(seg, other) <= max_iou for other in kept):
            kept.append(seg)
    return kept


def merge_overlapping(segments: Sequence[Segment], min_overlap: float = 0.05, max_iou: float = 0.9) -> list[Segment]:
    """The paper's merge: for each pair overlapping by more than ``min_overlap`` (of the smaller one)
    add their union as an extra segment; the originals stay."""
    out = list(segments)
    for i, a in enumerate(segments):
        for b in segments[i + 1 :]:
            frac = overlap_fraction(a, b)
            if frac <= min_overlap or frac >= 0.95:
                continue
            union = Segment(a.mask | b.mask, source=f"merge({a.source},{b.source})", score=min(a.score, b.score))
            if all(iou(union, other) <= max_iou for other in out):
                out.append(union)
    return out


@dataclass
class ClassicalSegmenter:
    """Distance-transform watershed of the free space at several marker thresholds (metres).

    A marker is a connected part of the free space farther than ``t`` from any wall; with ``t``
    above half a door's width, markers stop at doors, so each marker grows into one room.
    Lower thresholds under-segment (wide openings join rooms), higher ones over-segment or lose
    narrow rooms: the search picks among them.
    """

    thresholds_m: tuple[float, ...] = (0.35, 0.5, 0.7, 1.0)
    min_area_m2: float = 0.6
    min_marker_m2: float = 0.05
    max_filled_hole_m2: float = 3.0
    merge_overlap: float = 0.05

    def partitions(self, evidence: Evidence) -> list[tuple[str, np.ndarray]]:
        """One watershed label image (H, W) int per threshold, of the free space as scanned and, when
        the evidence has virtual walls, of the free space cut along them; 0 = no room."""
        out = self._partitions(evidence.interior, evidence.metres_per_pixel, "")
        if evidence.virtual is not None and evidence.virtual.any():
            out += self._partitions(evidence.interior & ~evidence.virtual, evidence.metres_per_pixel, "bridged ")
        return out

    def _partitions(self, free: np.ndarray, mpp: float, tag: str) -> list[tuple[str, np.ndarray]]:
        dist = ndimage.distance_transform_edt(free) * mpp
        out = []
        for t in self.thresholds_m:
            markers, count = ndimage.label(dist > t)
            if count == 0:
                continue
            sizes = np.bincount(markers.ravel(), minlength=count + 1)
            small = sizes * mpp**2 < self.min_marker_m2
            small[0] = False
            markers[small[markers]] = 0
            labels = watershed(-dist, markers, mask=free)
            out.append((f"{tag}watershed@{t:g}m", labels))
        return out

    def __call__(self, evidence: Evidence) -> list[Segment]:
        mpp = evidence.metres_per_pixel
        min_area = self.min_area_m2 / mpp**2
        hole_px = self.max_filled_hole_m2 / mpp**2
        segments: list[Segment] = []
        for t, labels in self.partitions(evidence):  # t: the partition's name
            for objects, index in zip(ndimage.find_objects(labels), range(1, labels.max() + 1), strict=False):
                if objects is None:
                    continue
                mask = labels == index
                if mask.sum() < min_area:
                    continue
                mask = largest_component(mask)
                mask = fill_small_holes(mask, hole_px)
                if mask.sum() >= min_area:
                    segments.append(Segment(mask, source=t))
        segments = dedupe(segments)
        return dedupe(merge_overlapping(segments, self.merge_overlap))


def largest_component(mask: np.ndarray) -> np.ndarray:
    labels, count = ndimage.label(mask)
    if count <= 1:
        return mask
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return labels == int(np.argmax(sizes))


def incompatible_pairs(segments: Sequence[Segment], min_overlap: float = 0.02) -> set[tuple[int, int]]:
    """Index pairs (i < j) of segments that overlap (more than ``min_overlap`` of the smaller one)."""
    pairs = set()
    for i, a in enumerate(segments):
        for j in range(i + 1, len(segments)):
            if overlap_fraction(a, segments[j]) > min_overlap:
                pairs.add((i, j))
    return pairs
