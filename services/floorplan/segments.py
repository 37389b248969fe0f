"""Room segments: binary masks of candidate rooms on the density map (paper: Mask R-CNN instances).

A ``Segmenter`` maps the evidence of a density map to possibly overlapping room segments. The
learned segmenter (``models/``) plugs in behind the same interface; ``ClassicalSegmenter`` is the
no-learning one: the free space is cut into rooms by a marker-based watershed on its distance
transform, with several marker sets (distance maxima of several dynamics, distance thresholds),
so that over- and under-segmented alternatives of the same rooms compete in the game. As in the
paper, every pair of segments that overlaps by more than 5% is also merged into an extra segment,
keeping both originals.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Protocol

import numpy as np
from scipy import ndimage
from skimage.morphology import h_maxima
from skimage.segmentation import watershed

from services.floorplan.evidence import Evidence, fill_small_holes


@dataclass
class Segment:
    """One room segment: ``mask`` (H, W) bool; ``bbox`` = (u0, v0, u1, v1) inclusive-exclusive pixels;
    ``source`` the partition it came from, ``aliases`` those of the repeats ``dedupe`` dropped for it."""

    mask: np.ndarray
    source: str = ""
    score: float = 1.0
    aliases: list[str] = field(default_factory=list)
    bbox: tuple[int, int, int, int] = field(init=False)

    def __post_init__(self) -> None:
        rows = np.flatnonzero(self.mask.any(axis=1))
        cols = np.flatnonzero(self.mask.any(axis=0))
        if rows.size == 0:
            self.bbox = (0, 0, 0, 0)
        else:
            self.bbox = (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)

    @cached_property
    def area(self) -> int:
        """Pixels of the mask (counted once, in its box: pairwise overlaps and IoUs ask for it again and again)."""
        u0, v0, u1, v1 = self.bbox
        return int(self.mask[v0:v1, u0:u1].sum())

    @property
    def sources(self) -> set[str]:
        """Every partition this segment belongs to."""
        return {self.source, *self.aliases}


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
    """Drop segments that repeat an earlier one (IoU above ``max_iou``); the earlier one takes the
    repeat's sources as ``aliases``."""
    kept: list[Segment] = []
    for seg in segments:
        twin = next((other for other in kept if iou(seg, other) > max_iou), None)
        if twin is None:
            kept.append(seg)
        else:
            twin.aliases.extend(sorted(seg.sources - twin.sources))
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


def partition_source(tag: str, dynamic_m: float | None = None, threshold_m: float | None = None) -> str:
    """The ``Segment.source`` of a watershed partition: ``tag`` ("" or "bridged "), then its markers."""
    return f"{tag}watershed@h{dynamic_m:g}m" if threshold_m is None else f"{tag}watershed@{threshold_m:g}m"


@dataclass
class ClassicalSegmenter:
    """Marker-based watershed of the free space on its distance transform, several marker sets.

    Markers of the first kind are the distance maxima whose *dynamic* (the depth a maximum stands
    above the saddle to any higher one, metres) reaches ``h``, for each ``h`` in ``dynamics_m``: a
    room behind a door of half-width ``w`` stands ``r - w`` above it (``r`` its own inscribed
    radius), whatever its size, so small rooms keep their marker and large rooms do not split at
    clutter. Markers of the second kind are the parts of the free space farther than ``t`` from
    any wall, for each ``t`` in ``thresholds_m``. Each marker set grows back over the free space
    (watershed on the negated distance) into one partition, then into the wall pixels within
    ``wall_grow_m``, so that neighbouring rooms meet on the wall's centre line. Different marker
    sets under- and over-segment the same rooms differently: the search picks among them.
    """

    thresholds_m: tuple[float, ...] = (0.5,)
    dynamics_m: tuple[float, ...] = (0.2, 0.3, 0.45)
    min_area_m2: float = 0.6
    min_marker_m2: float = 0.05
    max_filled_hole_m2: float = 3.0
    merge_overlap: float = 0.05
    wall_grow_m: float = 0.15
    merge_ratio: float = 0.8
    marker_step_m: float = 0.1
    free_spaces: tuple[str, ...] = ("scanned", "bridged")

    def partitions(self, evidence: Evidence) -> list[tuple[str, np.ndarray]]:
        """One watershed label image (H, W) int per marker set and free space: the free space as scanned
        ("scanned") and, when the evidence has virtual walls, cut along them ("bridged"; in place of
        the scanned one if that is not asked for); 0 = no room."""
        bridged = evidence.bridged
        out = []
        if "scanned" in self.free_spaces or not bridged:
            out += self._partitions(evidence.interior, evidence, "")
        if bridged and "bridged" in self.free_spaces:
            out += self._partitions(evidence.interior & ~evidence.virtual, evidence, "bridged ")
        return out

    def _partitions(self, free: np.ndarray, evidence: Evidence, tag: str) -> list[tuple[str, np.ndarray]]:
        mpp = evidence.metres_per_pixel
        dist = ndimage.distance_transform_edt(free) * mpp
        step = max(1, int(self.marker_step_m / mpp))
        marker_sets = [(partition_source(tag, dynamic_m=h), dynamic_markers(dist, h, step)) for h in self.dynamics_m]
        min_marker_px = self.min_marker_m2 / mpp**2
        marker_sets += [
            (partition_source(tag, threshold_m=t), threshold_markers(dist, t, min_marker_px)) for t in self.thresholds_m
        ]
        out = []
        nearest: dict[bytes, Nearest] = {}  # the marker sets mostly label the same pixels: one transform each
        for name, markers in marker_sets:
            if not markers.any():
                continue
            labels = merge_wide_openings(watershed(-dist, markers, mask=free), dist, self.merge_ratio)
            key = np.packbits(labels > 0).tobytes()
            if key not in nearest:
                nearest[key] = nearest_labelled(labels)
            out.append((name, grow_into_walls(labels, evidence.wall, self.wall_grow_m / mpp, nearest[key])))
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
                rows, cols = objects  # work in the segment's box, one pixel of margin
                v0, v1 = max(rows.start - 1, 0), min(rows.stop + 1, labels.shape[0])
                u0, u1 = max(cols.start - 1, 0), min(cols.stop + 1, labels.shape[1])
                crop = labels[v0:v1, u0:u1] == index
                if crop.sum() < min_area:
                    continue
                crop = fill_small_holes(largest_component(crop), hole_px)
                if crop.sum() >= min_area:
                    mask = np.zeros(labels.shape, bool)
                    mask[v0:v1, u0:u1] = crop
                    segments.append(Segment(mask, source=t))
        segments = dedupe(segments)
        return dedupe(merge_overlapping(segments, self.merge_overlap))


def dynamic_markers(dist: np.ndarray, h: float, step: int = 1) -> np.ndarray:
    """(H, W) int labels of the maxima of ``dist`` (metres) with dynamic at least ``h``; 0 elsewhere.
    A part of the free space narrower than ``2 h`` has none (a sliver, not a room). ``step`` > 1
    finds them on the minimum of every ``step`` x ``step`` block (speed: the reconstruction is the slow part)."""
    if not (dist > 0).any():
        return np.zeros(dist.shape, np.int32)
    hh, ww = -(-dist.shape[0] // step) * step, -(-dist.shape[1] // step) * step
    padded = np.pad(dist.astype(np.float64), ((0, hh - dist.shape[0]), (0, ww - dist.shape[1])))
    blocks = padded.reshape(hh // step, step, ww // step, step).min(axis=(1, 3))  # narrow doors stay narrow
    coarse = h_maxima(blocks, h) > 0
    peaks = np.repeat(np.repeat(coarse, step, axis=0), step, axis=1)[: dist.shape[0], : dist.shape[1]]
    return ndimage.label(peaks & (dist > 0))[0]


def merge_wide_openings(labels: np.ndarray, dist: np.ndarray, ratio: float) -> np.ndarray:
    """Merge neighbouring regions of ``labels`` (H, W) int joined by a wide opening: their saddle (the
    highest ``dist`` on their common boundary, metres) reaches ``ratio`` times the lower of their two
    peaks (largest ``dist``), i.e. the opening is nearly as wide as the narrower region. Pairs are
    taken from the highest saddle down; a merged region keeps the higher peak."""
    count = int(labels.max())
    if count < 2 or ratio <= 0:
        return labels
    keys, saddles = [], []
    for la, lb, da, db in (
        (labels[:, :-1], labels[:, 1:], dist[:, :-1], dist[:, 1:]),
        (labels[:-1, :], labels[1:, :], dist[:-1, :], dist[1:, :]),
    ):
        edge = (la != lb) & (la > 0) & (lb > 0)
        lo, hi = np.minimum(la[edge], lb[edge]), np.maximum(la[edge], lb[edge])
        keys.append(lo.astype(np.int64) * (count + 1) + hi)
        saddles.append(np.minimum(da[edge], db[edge]))
    key, saddle = np.concatenate(keys), np.concatenate(saddles)
    if key.size == 0:
        return labels
    order = np.lexsort((saddle, key))
    key, saddle = key[order], saddle[order]
    last = np.r_[key[1:] != key[:-1], True]  # per pair, its highest boundary value
    key, saddle = key[last], saddle[last]
    peak = np.zeros(count + 1)  # per region its largest dist (dist >= 0; ndimage.maximum sorts the map: 50x slower)
    np.maximum.at(peak, labels.ravel(), dist.ravel())
    parent = np.arange(count + 1)

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for k in np.argsort(-saddle):
        a, b = root(int(key[k] // (count + 1))), root(int(key[k] % (count + 1)))
        if a != b and saddle[k] >= ratio * min(peak[a], peak[b]):
            parent[b] = a
            peak[a] = max(peak[a], peak[b])
    roots = np.array([root(i) for i in range(count + 1)])
    return roots[labels]


def threshold_markers(dist: np.ndarray, t: float, min_px: float = 0.0) -> np.ndarray:
    """(H, W) int labels of the connected parts of ``dist > t`` (metres) of at least ``min_px`` pixels."""
    markers, count = ndimage.label(dist > t)
    sizes = np.bincount(markers.ravel(), minlength=count + 1)
    small = sizes < min_px
    small[0] = False
    return np.where(small[markers], 0, markers)


Nearest = tuple[np.ndarray, np.ndarray, np.ndarray]


def nearest_labelled(labels: np.ndarray) -> Nearest:
    """Per pixel of ``labels`` (H, W) int: the distance (pixels) to the nearest labelled pixel (> 0) and its
    row and column (``ndimage.distance_transform_edt``); they depend only on which pixels are labelled."""
    dist, (rows, cols) = ndimage.distance_transform_edt(labels == 0, return_indices=True)
    return dist, rows, cols


def grow_into_walls(labels: np.ndarray, wall: np.ndarray, max_px: float, nearest: Nearest | None = None) -> np.ndarray:
    """``labels`` with every wall pixel within ``max_px`` of a room given to its nearest room: rooms
    on both sides of a wall meet on its centre line. ``nearest``: ``nearest_labelled(labels)``, if known."""
    if max_px <= 0 or not labels.any():
        return labels
    dist, rows, cols = nearest_labelled(labels) if nearest is None else nearest
    grow = wall & (labels == 0) & (dist <= max_px)
    out = labels.copy()
    out[grow] = labels[rows[grow], cols[grow]]
    return out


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
