"""ClassicalMetric's shape checks on the segments the pipeline feeds it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from services.floorplan.evidence import compute_evidence
from services.floorplan.metric import ClassicalMetric
from services.floorplan.segments import ClassicalSegmenter
from tests.floorplan.synthetic import WALL, draw_map, rect


@pytest.fixture(scope="module")
def stub_scene():
    """Two 3.4 x 4.9 m rooms split by a wall stub that leaves a 2 m opening (bridged by a virtual wall)."""
    image = draw_map((120, 160), [rect(10, 10, 150, 110)], wall_px=6)
    cv2.line(image, (80, 110), (80, 50), WALL, 6)
    evidence = compute_evidence(image, 0.05)
    assert evidence.bridged
    segments = ClassicalSegmenter()(evidence)
    return evidence, segments


def _inner_walls(metric: ClassicalMetric, mask: np.ndarray) -> float:
    h, w = mask.shape
    return metric.shape_penalties(torch.tensor(mask.astype(np.float32)), (0, 0, w, h))[1]


def test_rooms_on_either_side_of_a_bridged_opening_have_no_inner_walls(stub_scene):
    evidence, segments = stub_scene
    metric = ClassicalMetric(evidence)
    left = [s for s in segments if s.mask[60, 40] and not s.mask[60, 120]]
    right = [s for s in segments if s.mask[60, 120] and not s.mask[60, 40]]
    merged = [s for s in segments if s.mask[60, 40] and s.mask[60, 120]]
    assert left and right and merged
    # The virtual wall lies on the stub's face, the segments meet on its centre line: no penalty.
    assert max(_inner_walls(metric, s.mask) for s in left + right) < 0.03
    # The room drawn across the stub and the opening keeps its penalty.
    assert min(_inner_walls(metric, s.mask) for s in merged) > 0.2


def test_a_virtual_wall_deep_inside_a_room_is_penalised(stub_scene):
    evidence, _ = stub_scene
    metric = ClassicalMetric(evidence)
    across_opening = np.zeros(evidence.shape, bool)
    across_opening[12:50, 12:149] = True  # the strip above the stub: only the virtual wall crosses it
    assert _inner_walls(metric, across_opening) > 0.05
