"""Training data for the learned parts: rasters of plans, the IoU target, plan perturbations, augmentation.

All geometry here is in pixels of the density map: a plan is a list of rooms, each an (n, 2) float
array of (u, v) vertices (u right, v down, pixel centres at integers, as ``PixelTransform``).

- ``plan_score``: the metric network's target, the IoU of a plan against the ground truth after
  one-to-one matching of rooms (MonteFloor, "Training the metric network").
- ``perturbed_plan``: the paper's recipe (full plan with p 0.3, else rooms kept with p 0.5; a room
  rotated by 90/180/270 degrees with p 0.5, shifted by up to 50 px with p 0.1, a vertex moved by up to
  10 px with p 0.01), plus small perturbations (vertex jitter, edge shifts of a few pixels) so that the
  network also ranks plans near the ground truth.
- ``proposal_plan``: plans made like the pipeline's proposals: Douglas-Peucker polygons
  (eps = d * perimeter, d in {0.04, 0.02, 0.01}) of noisy, merged or split room segments.
- ``augment_scene``: the same 90-degree rotation, mirror and shift applied to the density map and plans.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

D_SET = (0.04, 0.02, 0.01)
SUBPIXEL_BITS = 4

Plan = list[np.ndarray]


def room_mask(polygon: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Filled polygon (n, 2) (u, v) pixels -> (H, W) bool, pixel centres tested at sub-pixel precision."""
    mask = np.zeros(shape, dtype=np.uint8)
    points = np.round(np.asarray(polygon, dtype=np.float64) * (1 << SUBPIXEL_BITS)).astype(np.int32)
    if len(points) >= 3:
        cv2.fillPoly(mask, [points.reshape(-1, 1, 2)], 1, lineType=cv2.LINE_8, shift=SUBPIXEL_BITS)
    return mask.astype(bool)


def plan_masks(plan: Sequence[np.ndarray], shape: tuple[int, int]) -> np.ndarray:
    """Plan -> (R, H, W) bool masks, one per room."""
    if not plan:
        return np.zeros((0, *shape), dtype=bool)
    return np.stack([room_mask(p, shape) for p in plan])


def index_image(masks: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    """F(P) = sum_i i R(P_i) (MonteFloor, Eq. F) of (R, H, W) masks, indices 1..R shuffled when ``rng`` is given."""
    count = len(masks)
    labels = np.arange(1, count + 1, dtype=np.float32)
    if rng is not None:
        labels = rng.permutation(labels)
    if count == 0:
        return np.zeros(masks.shape[1:], dtype=np.float32)
    return np.tensordot(labels, masks.astype(np.float32), axes=1)


def iou_matrix(gt: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """(G, H, W), (P, H, W) bool -> (G, P) IoU with the evaluator's |g & p| / (|g | p| + 1)."""
    if len(gt) == 0 or len(pred) == 0:
        return np.zeros((len(gt), len(pred)))
    g = gt.reshape(len(gt), -1).astype(np.float32)
    p = pred.reshape(len(pred), -1).astype(np.float32)
    inter = g @ p.T
    union = g.sum(1)[:, None] + p.sum(1)[None, :] - inter
    return inter / (union + 1.0)


def plan_score(gt: np.ndarray, pred: np.ndarray) -> float:
    """Target of the metric network: sum of IoUs of one-to-one matched rooms / max(#gt, #pred), in [0, 1].

    Rooms are matched to maximise the summed IoU (Hungarian); missing and extra rooms count as IoU 0.
    """
    if len(gt) == 0 and len(pred) == 0:
        return 1.0
    if len(gt) == 0 or len(pred) == 0:
        return 0.0
    ious = iou_matrix(gt, pred)
    rows, cols = linear_sum_assignment(-ious)
    return float(ious[rows, cols].sum() / max(len(gt), len(pred)))


def _rotate_room(polygon: np.ndarray, quarter_turns: int) -> np.ndarray:
    centre = polygon.mean(axis=0)
    angle = quarter_turns * np.pi / 2
    c, s = np.cos(angle), np.sin(angle)
    return (polygon - centre) @ np.array([[c, s], [-s, c]]) + centre


def paper_perturbation(gt_plan: Plan, rng: np.random.Generator) -> Plan:
    """MonteFloor's recipe: the full plan (p 0.3), else each room kept with p 0.5; per room: rotation by
    90/180/270 degrees (p 0.5), shift in [-50, 50] px (p 0.1), each vertex moved in [-10, 10] px (p 0.01)."""
    if rng.random() < 0.3:
        return [p.copy() for p in gt_plan]
    plan = []
    for room in gt_plan:
        if rng.random() >= 0.5:
            continue
        room = room.astype(np.float64).copy()
        if rng.random() < 0.5:
            room = _rotate_room(room, int(rng.integers(1, 4)))
        if rng.random() < 0.1:
            room = room + rng.uniform(-50, 50, size=2)
        moved = rng.random(len(room)) < 0.01
        room[moved] += rng.uniform(-10, 10, size=(int(moved.sum()), 2))
        plan.append(room)
    return plan


def fine_perturbation(gt_plan: Plan, rng: np.random.Generator, strength: float) -> Plan:
    """Small errors near the ground truth: vertex jitter, shifted rooms and shifted edges of up to ``strength`` px."""
    plan = []
    for room in gt_plan:
        room = room.astype(np.float64).copy()
        if rng.random() < 0.5:
            room += rng.normal(0, strength / 2, size=room.shape)
        if rng.random() < 0.3:
            room += rng.uniform(-strength, strength, size=2)
        if rng.random() < 0.3 and len(room) >= 3:
            i = int(rng.integers(len(room)))
            j = (i + 1) % len(room)
            edge = room[j] - room[i]
            normal = np.array([-edge[1], edge[0]]) / max(np.linalg.norm(edge), 1e-6)
            offset = normal * rng.uniform(-2 * strength, 2 * strength)
            room[i] += offset
            room[j] += offset
        plan.append(room)
    if len(plan) > 1 and rng.random() < 0.2:
        plan.pop(int(rng.integers(len(plan))))
    return plan


def polygonise(mask: np.ndarray, d: float) -> np.ndarray | None:
    """Douglas-Peucker polygon (eps = d * perimeter) of the largest outer contour of a mask, or None."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    contour = max(contours, key=cv2.contourArea)
    approx = cv2.approxPolyDP(contour, d * cv2.arcLength(contour, True), True).reshape(-1, 2)
    return approx.astype(np.float64) if len(approx) >= 3 else None


def noisy_segment(mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A room mask made like a network's segment: smoothed, eroded or dilated, with blotchy boundary noise."""
    mask = mask.astype(np.uint8)
    radius = int(rng.integers(-3, 4))
    if radius:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(radius) + 1, 2 * abs(radius) + 1))
        mask = cv2.dilate(mask, kernel) if radius > 0 else cv2.erode(mask, kernel)
    noise = cv2.GaussianBlur(rng.normal(0, 1, mask.shape).astype(np.float32), (0, 0), float(rng.uniform(2, 6)))
    noise /= noise.std() + 1e-6
    blurred = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), float(rng.uniform(1, 4)))
    return blurred + rng.uniform(0.0, 0.25) * noise > 0.5


def proposal_plan(gt_masks: np.ndarray, rng: np.random.Generator) -> Plan:
    """A plan chosen among pipeline-like proposals: noisy segments (some rooms merged with a neighbour,
    some split in two, some dropped), polygonised by Douglas-Peucker with d drawn from {0.04, 0.02, 0.01}."""
    segments: list[np.ndarray] = []
    used = np.zeros(len(gt_masks), dtype=bool)
    for i in rng.permutation(len(gt_masks)):
        if used[i]:
            continue
        used[i] = True
        mask = gt_masks[i]
        roll = rng.random()
        if roll < 0.1:
            continue
        if roll < 0.2:  # under-segmentation: merge with a touching room
            grown = cv2.dilate(mask.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
            neighbours = [j for j in range(len(gt_masks)) if not used[j] and (grown & gt_masks[j]).any()]
            if neighbours:
                j = int(rng.choice(neighbours))
                used[j] = True
                union = (mask | gt_masks[j]).astype(np.uint8)
                segments.append(cv2.morphologyEx(union, cv2.MORPH_CLOSE, np.ones((9, 9), np.uint8)).astype(bool))
                continue
        if roll < 0.3:  # over-segmentation: split along a random axis-aligned line
            vs, us = np.nonzero(mask)
            if len(us) > 50:
                if rng.random() < 0.5:
                    cut = rng.uniform(np.percentile(us, 25), np.percentile(us, 75))
                    half = us < cut
                else:
                    cut = rng.uniform(np.percentile(vs, 25), np.percentile(vs, 75))
                    half = vs < cut
                for part in (half, ~half):
                    piece = np.zeros_like(mask)
                    piece[vs[part], us[part]] = True
                    segments.append(piece)
                continue
        segments.append(mask)
    plan = []
    for segment in segments:
        polygon = polygonise(noisy_segment(segment, rng), float(rng.choice(D_SET)))
        if polygon is not None:
            plan.append(polygon)
    return plan


def sample_plan(gt_plan: Plan, gt_masks: np.ndarray, rng: np.random.Generator) -> Plan:
    """One plan for the metric network to judge: a mixture of the paper's, fine and proposal-like perturbations."""
    roll = rng.random()
    if roll < 0.35:
        return paper_perturbation(gt_plan, rng)
    if roll < 0.65:
        return fine_perturbation(gt_plan, rng, float(rng.choice([0.5, 1.0, 2.0, 4.0])))
    return proposal_plan(gt_masks, rng)


DENSITY_GAIN = (0.6, 4.0)  # range of the random gain on density maps (log-uniform), see ``random_gain``


def random_gain(density: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The density map times a log-uniform gain in DENSITY_GAIN, clipped to [0, 1]: maps normalised by a
    high percentile (``density.py``) and by the wall level (``evidence.py``) differ by a factor 1.5-4."""
    gain = float(np.exp(rng.uniform(np.log(DENSITY_GAIN[0]), np.log(DENSITY_GAIN[1]))))
    return np.clip(density * gain, 0.0, 1.0).astype(np.float32)


def nonempty(masks: np.ndarray) -> np.ndarray:
    """The masks (R, H, W) with at least one pixel."""
    return masks[masks.reshape(len(masks), -1).any(1)] if len(masks) else masks


def augment_scene(
    density: np.ndarray, plans: Sequence[Plan], rng: np.random.Generator, max_shift: int = 16
) -> tuple[np.ndarray, list[Plan]]:
    """Rotate by k * 90 degrees, maybe mirror, and shift (zero fill) a density map (H, W) (or a stack of
    maps (C, H, W), all transformed alike) and plans on it.

    Vertices are transformed exactly, so a plan's raster after augmentation is the augmented raster.
    """
    k = int(rng.integers(4))
    flip = bool(rng.random() < 0.5)
    du, dv = (int(x) for x in rng.integers(-max_shift, max_shift + 1, size=2))
    image = density
    plans = [[np.asarray(room, dtype=np.float64) for room in plan] for plan in plans]
    for _ in range(k):  # np.rot90 (counter-clockwise): (u, v) -> (v, W - 1 - u)
        width = image.shape[-1]
        image = np.rot90(image, axes=(-2, -1))
        plans = [[np.stack([r[:, 1], width - 1 - r[:, 0]], axis=1) for r in plan] for plan in plans]
    if flip:  # mirror: u -> W - 1 - u
        width = image.shape[-1]
        image = image[..., ::-1]
        plans = [[np.stack([width - 1 - r[:, 0], r[:, 1]], axis=1) for r in plan] for plan in plans]
    h, w = image.shape[-2:]
    shifted = np.zeros_like(image)
    shifted[..., max(0, dv) : min(h, h + dv), max(0, du) : min(w, w + du)] = image[
        ..., max(0, -dv) : min(h, h - dv), max(0, -du) : min(w, w - du)
    ]
    offset = np.array([du, dv], dtype=np.float64)
    return np.ascontiguousarray(shifted), [[r + offset for r in plan] for plan in plans]


def label_image(masks: np.ndarray) -> np.ndarray:
    """(R, H, W) bool -> (H, W) int32 labels 1..R (0 = no room; later rooms win overlaps)."""
    labels = np.zeros(masks.shape[1:], dtype=np.int32)
    for i, mask in enumerate(masks, start=1):
        labels[mask] = i
    return labels


def segmenter_targets(labels: np.ndarray, band: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Room labels (H, W) -> (interior, boundary) float32 maps: room pixels, and the room pixels within
    ``band // 2`` px of a label change (a room's outline, also across door openings)."""
    kernel = np.ones((band, band), np.uint8)
    lab = labels.astype(np.float32)
    changes = cv2.dilate(lab, kernel) != cv2.erode(lab, kernel)
    interior = labels > 0
    return interior.astype(np.float32), (changes & interior).astype(np.float32)


def config_record(config: Any) -> dict[str, Any]:
    """A dataclass config as JSON-ready values; paths inside the repository become relative."""
    root = Path(__file__).resolve().parent.parent
    record: dict[str, Any] = {}
    for key, value in asdict(config).items():
        if isinstance(value, Path):
            resolved = value.resolve()
            value = str(resolved.relative_to(root)) if resolved.is_relative_to(root) else str(value)
        record[key] = value
    return record
