"""The standard floor-plan metric (MonteFloor, HEAT, RoomFormer): room, corner and angle precision/recall.

Counting rules of the published evaluator (``shared/reference/evaluator_protocol.md``), in the
pixel frame of a top-view map (256 x 256 on Structured3D):

- Polygons are open rings of pixel vertices (x right, y down) rounded to integers; a duplicated
  closing vertex is dropped once. A room is an exterior ring plus optional hole rings.
- Rooms: ground-truth rooms, largest mask first, each take the prediction of highest
  IoU = |g & p| / (|g | p| + 1) if it is > 0.5 (a prediction may be taken several times). A taken
  prediction is *correct* (counted once, paired with the first ground truth that took it) if it
  is *clean*: its mask eroded by 5 x 5 overlaps no other prediction's eroded mask.
- Corners, inside correct pairs: every ground-truth vertex flags its nearest predicted vertex as
  a hit when it lies within 10 px; a predicted vertex is a hit at most once.
- Angles: a flagged vertex is an angle hit when its signed corner angle (``angles.py``) is within
  5 degrees of that of the *last* ground-truth vertex (in ring order) that flagged it.
- Precision = hits / predicted rooms or vertices of the scene; recall = hits / ground-truth ones;
  both averaged over scenes, F1 = 2PR / (P + R) from the averages. No predictions scores 0.

Mean IoU (reported beside the protocol): per scene, the mean over ground-truth rooms of the plain
IoU |g & p| / |g | p| with the prediction the room took under the rule above (0 when it took
none, whether or not that prediction is clean); averaged over scenes like the other numbers.

Multi-storey plans (rooms carrying ``level``) are scored level by level: a room matches only rooms
of its own level and the counts of the levels are summed into one scene (:func:`evaluate_plan`).

API: :func:`evaluate_scene` (pixel polygons), :func:`evaluate_plan` (FloorPlans in metres plus a
PixelTransform), :func:`evaluate_masks` (room masks or label maps, rooms only), :func:`aggregate`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.distance import cdist
from shapely.geometry import Polygon

from services.errors import InputError, LimitExceeded
from services.eval.angles import corner_angles
from services.eval.masks import RoomMask, masks_from_arrays, masks_from_labels, rasterise
from services.floorplan.plan import FloorPlan
from services.floorplan.transform import PixelTransform

IOU_THRESHOLD = 0.5  # strict: IoU must exceed it
EROSION_KERNEL = 5  # px, Structured3D setting of the published evaluator
CORNER_THRESHOLD = 10.0  # px
ANGLE_THRESHOLD = 5.0  # degrees
ROOMFORMER_FILTER = {"min_corners": 4, "min_area": 100.0}  # RoomFormer's wrapper: drop rooms below these first
MAX_FRAME_PIXELS = 64_000_000  # largest evaluation frame H * W
MAX_ROOMS = 2_000  # most rooms per scene on either side

PolygonLike = np.ndarray | Sequence[np.ndarray] | Polygon
MasksLike = np.ndarray | Sequence[np.ndarray] | Sequence[RoomMask]


def as_rings(polygon: PolygonLike) -> list[np.ndarray]:
    """Integer open rings [(n, 2), ...] (exterior first) of a polygon given as (n, 2), a list of rings or shapely."""
    if isinstance(polygon, Polygon):
        raw = [np.asarray(polygon.exterior.coords), *(np.asarray(r.coords) for r in polygon.interiors)]
    else:
        try:
            single = np.asarray(polygon, dtype=np.float64).ndim == 2
        except (TypeError, ValueError):  # ragged: a list of rings of different lengths
            single = False
        raw = [polygon] if single else list(polygon)
    rings = []
    for ring in raw:
        try:
            ring = np.asarray(ring, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(f"a polygon ring must be an (n, 2) array of numbers: {exc}") from exc
        if ring.ndim != 2 or ring.shape[1] != 2:
            raise InputError(f"a polygon ring must have shape (n, 2), got {ring.shape}")
        if not np.isfinite(ring).all():
            raise InputError("polygon vertices must be finite numbers")
        if len(ring) > 1 and np.array_equal(ring[0], ring[-1]):
            ring = ring[:-1]
        if len(ring) < 3:
            raise InputError(f"a polygon ring needs at least 3 vertices, got {len(ring)}")
        rings.append(np.rint(ring).astype(np.int64))
    if not rings:
        raise InputError("a polygon needs at least one ring")
    return rings


def drop_small_rooms(rooms: list[list[np.ndarray]], min_corners: int = 0, min_area: float = 0.0) -> list:
    """Rooms (integer rings) with at least ``min_corners`` exterior vertices and net area >= ``min_area`` px²."""
    if min_corners <= 0 and min_area <= 0:
        return rooms
    kept = []
    for rings in rooms:
        area = Polygon(rings[0], rings[1:]).area if len(rings[0]) >= 3 else 0.0
        if len(rings[0]) >= min_corners and area >= min_area:
            kept.append(rings)
    return kept


@dataclass
class SceneScore:
    """Counts of one scene. Vertex counts are None when the truth has no corners (masks only).

    ``room_ious``: per ground-truth room (input order), plain IoU with the prediction it took, 0 if none.
    ``levels``: per level of a multi-storey scene, its own score (the counts above are their sums).
    """

    gt_rooms: int
    pred_rooms: int
    correct_rooms: int
    room_ious: list[float]
    gt_vertices: int | None = None
    pred_vertices: int | None = None
    corner_hits: int | None = None
    angle_hits: int | None = None
    name: str = ""
    levels: dict[int, SceneScore] = field(default_factory=dict)

    @staticmethod
    def _ratio(hits: int | None, total: int | None) -> float | None:
        if hits is None or total is None:
            return None
        return hits / total if total else 0.0

    @property
    def room_precision(self) -> float:
        return self._ratio(self.correct_rooms, self.pred_rooms)

    @property
    def room_recall(self) -> float:
        return self._ratio(self.correct_rooms, self.gt_rooms)

    @property
    def corner_precision(self) -> float | None:
        return self._ratio(self.corner_hits, self.pred_vertices)

    @property
    def corner_recall(self) -> float | None:
        return self._ratio(self.corner_hits, self.gt_vertices)

    @property
    def angle_precision(self) -> float | None:
        return self._ratio(self.angle_hits, self.pred_vertices)

    @property
    def angle_recall(self) -> float | None:
        return self._ratio(self.angle_hits, self.gt_vertices)

    @property
    def mean_iou(self) -> float:
        return float(np.mean(self.room_ious)) if self.room_ious else 0.0


@dataclass
class RoomMatch:
    """Result of the room rule. Per GT room: ``taken`` prediction index or -1, ``iou`` (plain).
    Per prediction: ``partner`` GT index or -1, ``clean``, ``correct``."""

    taken: np.ndarray
    iou: np.ndarray
    partner: np.ndarray
    clean: np.ndarray
    correct: np.ndarray


def _check_limits(pred: int, gt: int, size: tuple[int, int] | None = None) -> None:
    if max(pred, gt) > MAX_ROOMS:
        raise LimitExceeded(f"{max(pred, gt)} rooms in one scene exceed the limit of {MAX_ROOMS}")
    if size is not None:
        if min(size) < 1:
            raise InputError(f"the evaluation frame must be at least 1 x 1 pixels, got {size}")
        if size[0] * size[1] > MAX_FRAME_PIXELS:
            raise LimitExceeded(f"a {size[0]} x {size[1]} frame exceeds the limit of {MAX_FRAME_PIXELS:,} pixels")


def match_rooms(pred: list[RoomMask], gt: list[RoomMask], erosion: int = EROSION_KERNEL) -> RoomMatch:
    """Greedy room matching of the published evaluator (largest GT first, IoU with +1, overlap veto)."""
    _check_limits(len(pred), len(gt))
    gt_area = np.array([m.area for m in gt], dtype=np.float64)
    pred_area = np.array([m.area for m in pred], dtype=np.float64)
    inter = np.array([[g.intersection(p) for p in pred] for g in gt], dtype=np.float64).reshape(len(gt), len(pred))
    union = gt_area[:, None] + pred_area[None, :] - inter
    iou_plus = inter / (union + 1.0)
    taken = np.full(len(gt), -1)
    partner = np.full(len(pred), -1)
    for g in np.argsort(-gt_area, kind="stable"):
        if len(pred) and iou_plus[g].max() > IOU_THRESHOLD:
            taken[g] = int(np.argmax(iou_plus[g]))
            if partner[taken[g]] < 0:
                partner[taken[g]] = g
    eroded = [m.eroded(erosion) for m in pred]
    clean = np.ones(len(pred), dtype=bool)
    for i in range(len(pred)):
        for j in range(i + 1, len(pred)):
            if eroded[i].intersection(eroded[j]) > 0:
                clean[i] = clean[j] = False
    plain = np.where(union > 0, inter / np.maximum(union, 1.0), 0.0)
    iou = np.array([plain[g, t] if t >= 0 else 0.0 for g, t in enumerate(taken)])
    return RoomMatch(taken, iou, partner, clean, (partner >= 0) & clean)


def _vertex_table(rings: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """All vertices (n, 2) of a room over its rings and their signed angles (n,); holes count reflex as +."""
    angles = [corner_angles(ring) * (1.0 if k == 0 else -1.0) for k, ring in enumerate(rings)]
    return np.concatenate(rings).astype(np.float64), np.concatenate(angles)


def _corner_angle_hits(pred_rings: list[np.ndarray], gt_rings: list[np.ndarray]) -> tuple[int, int]:
    """Corner and angle hits (flags on predicted vertices) of one correct pair."""
    pred_xy, pred_angle = _vertex_table(pred_rings)
    gt_xy, gt_angle = _vertex_table(gt_rings)
    distance = cdist(gt_xy, pred_xy)
    nearest = np.argmin(distance, axis=1)
    corner = np.zeros(len(pred_xy), dtype=bool)
    angle = np.zeros(len(pred_xy), dtype=bool)
    for k, p in enumerate(nearest):
        if distance[k, p] <= CORNER_THRESHOLD:
            corner[p] = True
            angle[p] = abs(gt_angle[k] - pred_angle[p]) <= ANGLE_THRESHOLD  # the last GT vertex decides
    return int(corner.sum()), int(angle.sum())


def evaluate_scene(
    pred_polygons: Sequence[PolygonLike],
    gt_polygons: Sequence[PolygonLike],
    size: tuple[int, int] = (256, 256),
    min_corners: int = 0,
    min_area: float = 0.0,
    name: str = "",
) -> SceneScore:
    """Score one scene of pixel polygons in an (H, W) = ``size`` frame.

    ``pred_polygons``/``gt_polygons``: per room an (n, 2) array of (x, y) pixels, a list of rings
    [exterior, hole, ...], or a shapely Polygon. ``min_corners``/``min_area`` (px²) drop small
    predicted rooms first (``**ROOMFORMER_FILTER`` reproduces RoomFormer's wrapper).
    """
    gt = [as_rings(p) for p in gt_polygons]
    if not gt:
        raise InputError(f"scene {name or '?'}: the ground truth has no rooms")
    pred = drop_small_rooms([as_rings(p) for p in pred_polygons], min_corners, min_area)
    size = (int(size[0]), int(size[1]))
    _check_limits(len(pred), len(gt), size)
    match = match_rooms([rasterise(r, size) for r in pred], [rasterise(r, size) for r in gt])
    corner_hits = angle_hits = 0
    for p in np.flatnonzero(match.correct):
        corners, angles = _corner_angle_hits(pred[p], gt[match.partner[p]])
        corner_hits += corners
        angle_hits += angles
    return SceneScore(
        gt_rooms=len(gt),
        pred_rooms=len(pred),
        correct_rooms=int(match.correct.sum()),
        room_ious=[float(v) for v in match.iou],
        gt_vertices=sum(len(ring) for rings in gt for ring in rings),
        pred_vertices=sum(len(ring) for rings in pred for ring in rings),
        corner_hits=corner_hits,
        angle_hits=angle_hits,
        name=name,
    )


def _as_room_masks(masks: MasksLike) -> list[RoomMask]:
    if isinstance(masks, np.ndarray) and masks.ndim == 2:
        return masks_from_labels(masks)
    masks = list(masks)
    if masks and all(isinstance(m, RoomMask) for m in masks):
        return masks
    return masks_from_arrays(masks)


def evaluate_masks(pred_masks: MasksLike, gt_masks: MasksLike, name: str = "") -> SceneScore:
    """Room metric and mean IoU for truth given as masks: each argument is a list of (H, W) bool masks,
    a list of RoomMask, or one (H, W) integer label map (0 = no room). Corner fields stay None."""
    gt = _as_room_masks(gt_masks)
    if not gt:
        raise InputError(f"scene {name or '?'}: the ground truth has no rooms")
    pred = _as_room_masks(pred_masks)
    match = match_rooms(pred, gt)
    return SceneScore(len(gt), len(pred), int(match.correct.sum()), [float(v) for v in match.iou], name=name)


def plan_to_pixel_polygons(plan: FloorPlan, transform: PixelTransform) -> list[list[np.ndarray]]:
    """Rooms of a plan in metres as pixel rings (continuous (u, v); rounding happens in the evaluator)."""
    rooms = []
    for room in plan.rooms:
        rings = [room.polygon.exterior, *room.polygon.interiors]
        rooms.append([transform.to_pixels(np.asarray(ring.coords)[:, :2]) for ring in rings])
    return rooms


def fit_transform(plan: FloorPlan, size: int = 256, margin: float = 0.1) -> PixelTransform:
    """A square ``size`` x ``size`` frame holding the plan's bounds, ``margin`` (fraction of the extent) per side."""
    if not plan.rooms:
        raise InputError("cannot fit an evaluation frame to a plan without rooms")
    bounds = np.array([room.polygon.bounds for room in plan.rooms])
    x0, y0 = bounds[:, 0].min(), bounds[:, 1].min()
    x1, y1 = bounds[:, 2].max(), bounds[:, 3].max()
    extent = max(x1 - x0, y1 - y0, 1e-6) * (1.0 + 2.0 * margin)
    step = extent / (size - 1)
    half = (size - 1) / 2.0
    return PixelTransform((x0 + x1) / 2 - half * step, (y0 + y1) / 2 + half * step, step, size, size)


def evaluate_plan(
    pred: FloorPlan, gt: FloorPlan, transform: PixelTransform | None = None, name: str = "", **options: Any
) -> SceneScore:
    """Score FloorPlans in metres in the pixel frame of ``transform`` (default: ``gt.metadata['transform']``,
    else a 256 x 256 frame fitted to the ground truth). ``options`` go to :func:`evaluate_scene`.

    When rooms of either plan carry a ``level``, each level is scored on its own (a room without one
    counts as level 0): predictions match only ground-truth rooms of their level, in that level's frame
    (``transform``, else ``gt.metadata['levels'][k]['transform']``, else the default above), and the
    counts are summed (``room_ious`` in ground-truth order); a predicted level without ground truth
    adds its rooms and vertices as misses. The result's ``levels`` holds the per-level scores.
    """
    if not (_has_levels(pred) or _has_levels(gt)):
        transform = transform or _default_frame(gt)
        return evaluate_scene(
            plan_to_pixel_polygons(pred, transform),
            plan_to_pixel_polygons(gt, transform),
            size=(transform.height, transform.width),
            name=name,
            **options,
        )
    if not gt.rooms:
        raise InputError(f"scene {name or '?'}: the ground truth has no rooms")
    shared = transform or _default_frame(gt)
    gt_levels = [room.level or 0 for room in gt.rooms]
    pred_levels = [room.level or 0 for room in pred.rooms]
    per_level: dict[int, SceneScore] = {}
    ious = np.zeros(len(gt.rooms))
    for level in sorted(set(gt_levels) | set(pred_levels)):
        frame = transform or _level_frame(gt, level) or shared
        pred_k = FloorPlan([r for r, k in zip(pred.rooms, pred_levels, strict=True) if k == level])
        gt_index = [i for i, k in enumerate(gt_levels) if k == level]
        pred_px = plan_to_pixel_polygons(pred_k, frame)
        label = f"{name or '?'} level {level}"
        if not gt_index:
            per_level[level] = _misses(pred_px, label, **options)
            continue
        gt_px = plan_to_pixel_polygons(FloorPlan([gt.rooms[i] for i in gt_index]), frame)
        score = evaluate_scene(pred_px, gt_px, size=(frame.height, frame.width), name=label, **options)
        ious[gt_index] = score.room_ious
        per_level[level] = score
    scores = list(per_level.values())

    def total(key: str) -> int:
        return int(sum(getattr(score, key) for score in scores))

    return SceneScore(
        gt_rooms=total("gt_rooms"),
        pred_rooms=total("pred_rooms"),
        correct_rooms=total("correct_rooms"),
        room_ious=[float(v) for v in ious],
        gt_vertices=total("gt_vertices"),
        pred_vertices=total("pred_vertices"),
        corner_hits=total("corner_hits"),
        angle_hits=total("angle_hits"),
        name=name,
        levels=per_level,
    )


def _has_levels(plan: FloorPlan) -> bool:
    return any(room.level is not None for room in plan.rooms)


def _default_frame(gt: FloorPlan) -> PixelTransform:
    stored = gt.metadata.get("transform")
    return PixelTransform.from_dict(stored) if stored else fit_transform(gt)


def _level_frame(gt: FloorPlan, level: int) -> PixelTransform | None:
    """The pixel frame stored for ``level`` in ``gt.metadata['levels']`` (MonteScan's multi-storey plans)."""
    for entry in gt.metadata.get("levels") or []:
        if isinstance(entry, dict) and entry.get("level") == level and entry.get("transform"):
            return PixelTransform.from_dict(entry["transform"])
    return None


def _misses(pred_polygons: Sequence[PolygonLike], name: str, min_corners: int = 0, min_area: float = 0.0) -> SceneScore:
    """The score of predicted rooms on a level without ground truth: all of them wrong."""
    pred = drop_small_rooms([as_rings(p) for p in pred_polygons], min_corners, min_area)
    _check_limits(len(pred), 0)
    vertices = sum(len(ring) for rings in pred for ring in rings)
    return SceneScore(0, len(pred), 0, [], 0, vertices, 0, 0, name=name)


@dataclass
class Metric:
    precision: float
    recall: float

    @property
    def f1(self) -> float:
        total = self.precision + self.recall
        return 2 * self.precision * self.recall / total if total else 0.0

    def to_dict(self) -> dict[str, float]:
        return {"precision": self.precision, "recall": self.recall, "f1": self.f1}


@dataclass
class Report:
    """Scene-averaged metrics (fractions 0-1) and summed counts; ``corner``/``angle`` None for mask truth."""

    scenes: int
    room: Metric
    corner: Metric | None
    angle: Metric | None
    mean_iou: float
    totals: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "scenes": self.scenes,
            "room": self.room.to_dict(),
            "corner": self.corner.to_dict() if self.corner else None,
            "angle": self.angle.to_dict() if self.angle else None,
            "mean_iou": self.mean_iou,
            "totals": dict(self.totals),
        }

    def lines(self) -> list[str]:
        """Human-readable summary, P / R / F1 in percent with one decimal as published."""
        out = [f"scenes: {self.scenes}"]
        for label, metric in (("room", self.room), ("corner", self.corner), ("angle", self.angle)):
            if metric is not None:
                p, r, f1 = (100 * metric.precision, 100 * metric.recall, 100 * metric.f1)
                out.append(f"{label:<7} P {p:5.1f}  R {r:5.1f}  F1 {f1:5.1f}")
        out.append(f"mean IoU {100 * self.mean_iou:5.1f}")
        out.append("totals: " + ", ".join(f"{k} {v:,}" for k, v in self.totals.items()))
        return out


def aggregate(scores: Sequence[SceneScore]) -> Report:
    """Average per-scene precision and recall over scenes (F1 from the averages) and sum the counts."""
    if not scores:
        raise InputError("no scenes to aggregate")

    def mean(values: list[float]) -> float:
        return float(np.mean(values))

    with_vertices = all(s.gt_vertices is not None for s in scores)
    corner = angle = None
    if with_vertices:
        corner = Metric(mean([s.corner_precision for s in scores]), mean([s.corner_recall for s in scores]))
        angle = Metric(mean([s.angle_precision for s in scores]), mean([s.angle_recall for s in scores]))
    keys = ["gt_rooms", "pred_rooms", "correct_rooms"]
    if with_vertices:
        keys += ["gt_vertices", "pred_vertices", "corner_hits", "angle_hits"]
    totals = {key: int(sum(getattr(s, key) for s in scores)) for key in keys}
    return Report(
        scenes=len(scores),
        room=Metric(mean([s.room_precision for s in scores]), mean([s.room_recall for s in scores])),
        corner=corner,
        angle=angle,
        mean_iou=mean([s.mean_iou for s in scores]),
        totals=totals,
    )
