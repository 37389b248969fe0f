"""Room-segmentation recall and precision of Bormann et al. (ICRA 2016, "Room segmentation: survey,
implementation, and analysis"), on label maps.

Only pixels inside ground-truth rooms count. Recall: per ground-truth room, the largest overlap
with one predicted segment divided by the room's area, averaged over rooms. Precision: per
predicted segment, the largest overlap with one ground-truth room divided by the segment's area
inside ground-truth rooms, averaged over the segments that have such pixels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.errors import InputError
from services.eval.masks import labels_from_masks


@dataclass(frozen=True)
class SegmentationScore:
    """Bormann recall and precision (fractions 0-1) and the room / segment counts they average over."""

    recall: float
    precision: float
    gt_rooms: int
    segments: int

    def to_dict(self) -> dict[str, float | int]:
        return {
            "recall": self.recall,
            "precision": self.precision,
            "gt_rooms": self.gt_rooms,
            "segments": self.segments,
        }


def _labels(value: np.ndarray | Sequence[np.ndarray], size: tuple[int, int] | None) -> np.ndarray:
    if isinstance(value, np.ndarray) and value.ndim == 2 and np.issubdtype(value.dtype, np.integer):
        return value
    masks = list(value)
    if size is None:
        if not masks:
            raise InputError("cannot infer the frame of an empty list of masks; pass a label map")
        size = np.asarray(masks[0]).shape
    return labels_from_masks(masks, size)


def bormann_scores(
    pred_labels: np.ndarray | Sequence[np.ndarray], gt_labels: np.ndarray | Sequence[np.ndarray]
) -> SegmentationScore:
    """Scores of a predicted segmentation against ground-truth rooms.

    Each argument is an (H, W) integer label map (0 = no room / no segment) or a list of (H, W)
    boolean masks (where predicted masks overlap, the later one wins).
    """
    gt = _labels(gt_labels, None)
    pred = _labels(pred_labels, gt.shape)
    if pred.shape != gt.shape:
        raise InputError(f"prediction label map {pred.shape} and ground truth {gt.shape} differ in size")
    inside = gt > 0
    if not inside.any():
        raise InputError("the ground truth has no room pixels")
    _, gt_index = np.unique(gt[inside], return_inverse=True)
    pred_values, pred_index = np.unique(np.where(pred[inside] > 0, pred[inside], 0), return_inverse=True)
    rooms = int(gt_index.max()) + 1
    table = np.bincount(gt_index * len(pred_values) + pred_index, minlength=rooms * len(pred_values))
    table = table.reshape(rooms, len(pred_values))
    segments = table[:, pred_values > 0]  # pixels labelled 0 by the prediction belong to no segment
    room_area = table.sum(axis=1)
    recall = float(np.mean(segments.max(axis=1, initial=0) / room_area))
    segment_area = segments.sum(axis=0)
    present = segment_area > 0
    precision = float(np.mean(segments.max(axis=0)[present] / segment_area[present])) if present.any() else 0.0
    return SegmentationScore(recall, precision, len(room_area), int(present.sum()))
