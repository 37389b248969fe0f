"""Bormann room-segmentation scores, mask-only room metric and segmentation PNGs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from services.errors import InputError
from services.eval.floorplan import evaluate_masks
from services.eval.masks import room_labels_from_png, room_masks_from_label_png
from services.eval.segmentation import bormann_scores


def two_rooms() -> np.ndarray:
    labels = np.zeros((40, 60), dtype=np.int32)
    labels[5:35, 5:25] = 1  # 600 px
    labels[5:35, 30:55] = 2  # 750 px
    return labels


def test_bormann_perfect_segmentation() -> None:
    gt = two_rooms()
    score = bormann_scores(gt * 7, gt)  # label values need not agree
    assert (score.recall, score.precision, score.gt_rooms, score.segments) == (1.0, 1.0, 2, 2)


def test_bormann_undersegmentation_keeps_recall_and_loses_precision() -> None:
    gt = two_rooms()
    merged = (gt > 0).astype(np.int32)
    merged[0:5, :] = 1  # pixels outside ground-truth rooms do not count
    score = bormann_scores(merged, gt)
    assert score.recall == 1.0
    assert score.precision == pytest.approx(750 / 1350)


def test_bormann_oversegmentation_keeps_precision_and_loses_recall() -> None:
    gt = two_rooms()
    split = gt.copy()
    split[5:35, 15:25] = 3  # room 1 cut in halves of 300 px
    score = bormann_scores(split, gt)
    assert score.precision == 1.0
    assert score.recall == pytest.approx((300 / 600 + 1.0) / 2)
    assert score.segments == 3


def test_bormann_unsegmented_room_has_zero_recall_and_accepts_masks() -> None:
    gt = two_rooms()
    score = bormann_scores([gt == 2], [gt == 1, gt == 2])
    assert score.recall == pytest.approx(0.5) and score.precision == 1.0


def test_bormann_errors() -> None:
    with pytest.raises(InputError, match="differ in size"):
        bormann_scores(np.zeros((3, 3), np.int32), two_rooms())
    with pytest.raises(InputError, match="no room pixels"):
        bormann_scores(two_rooms(), np.zeros((40, 60), np.int32))


def test_mask_room_metric_on_label_maps() -> None:
    gt = two_rooms()
    pred = gt.copy()
    pred[pred == 2] = 0
    score = evaluate_masks(pred, gt)
    assert (score.correct_rooms, score.room_precision, score.room_recall) == (1, 1.0, 0.5)
    assert score.gt_vertices is None and score.corner_precision is None


def test_label_png_rooms_are_white_components(tmp_path: Path) -> None:
    image = np.full((50, 80), 180, dtype=np.uint8)  # grey: outside the rooms
    image[5:45, 5:75] = 254  # near-white, as some maps store it
    rows = np.arange(5, 45)
    image[rows, rows + 15] = 0  # a one-pixel diagonal door line: rooms touch only diagonally across it
    image[20, 2] = 255  # a one-pixel speck is not a room
    path = tmp_path / "seg.png"
    Image.fromarray(np.stack([image] * 3, axis=-1)).save(path)
    labels = room_labels_from_png(path)
    assert labels.max() == 2
    masks = room_masks_from_label_png(path)
    left = sum(r + 15 - 5 for r in rows)
    assert sorted(int(m.sum()) for m in masks) == sorted([left, 40 * 70 - 40 - left])


def test_label_png_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(InputError, match="cannot read"):
        room_labels_from_png(bad)
