"""Post-processing of the selected rooms: spikes cut off before the polygons go to metres."""

from __future__ import annotations

import numpy as np

from services.floorplan.postprocess import PostprocessConfig, drop_spikes, postprocess
from services.floorplan.transform import PixelTransform

# A room whose two vertices refinement dragged far out along a thin sliver (s3d-plans scene 3).
SPIKED = np.array([[220, 108], [172, 103], [156, 103], [156, 30], [70, 31], [70, 95], [30, 95]], float)


def test_spike_tips_are_dropped_sharpest_first() -> None:
    out = drop_spikes(SPIKED, 12.0)
    assert len(out) == 4  # the two tips, then the vertex the sliver's base became a spike at
    assert out[:, 0].min() >= 70 and out[:, 0].max() <= 156
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    assert len(drop_spikes(square, 12.0)) == 4


def test_postprocessed_room_is_the_rectangle_without_its_spike() -> None:
    frame = PixelTransform(origin_x=0.0, origin_y=10.0, metres_per_pixel=0.05, width=300, height=200)
    ((poly, index),) = postprocess([[SPIKED]], [1.0], frame, PostprocessConfig(complete=False))
    assert index == 0
    assert len(poly.exterior.coords) == 5  # four corners, closed
    x0, _, x1, _ = poly.bounds
    assert x0 >= 70 * 0.05 - 1e-6 and x1 <= 156 * 0.05 + 1e-6
