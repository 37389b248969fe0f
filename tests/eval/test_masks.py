"""Cropped room masks behave exactly like full-frame cv2.fillPoly masks, erosion included."""

from __future__ import annotations

import cv2
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from services.eval.masks import masks_from_arrays, masks_from_labels, rasterise

SIZE = (64, 80)
points = st.lists(st.tuples(st.integers(-20, 100), st.integers(-20, 84)), min_size=3, max_size=8)


@settings(max_examples=60, deadline=None)
@given(points, points)
def test_crops_match_full_frame_fill_and_erosion(a: list, b: list) -> None:
    rings = [np.array(a), np.array(b)]
    kernel = np.ones((5, 5), np.uint8)
    full = []
    for ring in rings:
        image = np.zeros(SIZE, np.uint8)
        cv2.fillPoly(image, [ring.astype(np.int32)], 1)
        full.append(image)
    crops = [rasterise([ring], SIZE) for ring in rings]
    for crop, image in zip(crops, full, strict=True):
        assert np.array_equal(crop.full(SIZE), image.astype(bool))
        assert np.array_equal(crop.eroded(5).full(SIZE), cv2.erode(image, kernel).astype(bool))
    assert crops[0].intersection(crops[1]) == int((full[0] & full[1]).sum())
    eroded = [cv2.erode(image, kernel) for image in full]
    assert crops[0].eroded(5).intersection(crops[1].eroded(5)) == int((eroded[0] & eroded[1]).sum())
    from_arrays = masks_from_arrays([image.astype(bool) for image in full])
    assert [m.area for m in from_arrays] == [int(image.sum()) for image in full]
    labels = full[0].astype(np.int32)
    labels[full[1] > 0] = 2
    from_labels = masks_from_labels(labels)
    assert sum(m.area for m in from_labels) == int((labels > 0).sum())
