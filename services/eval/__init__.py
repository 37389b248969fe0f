"""Floor-plan and layout metrics.

- ``floorplan``: the standard room / corner / angle metric (MonteFloor, HEAT, RoomFormer) and mean IoU:
  ``evaluate_scene``, ``evaluate_plan``, ``evaluate_masks``, ``aggregate``.
- ``segmentation``: Bormann et al. room-segmentation recall and precision (``bormann_scores``).
- ``masks``: polygon rasterisation, label maps and segmentation PNGs (``room_masks_from_label_png``).
- ``angles``: the evaluator's signed corner angles.
- ``inputs``: GeoJSON plans and Structured3D pixel files, single scenes and folders of scenes.
"""

from services.eval.floorplan import (
    ROOMFORMER_FILTER,
    Report,
    SceneScore,
    aggregate,
    evaluate_masks,
    evaluate_plan,
    evaluate_scene,
)
from services.eval.masks import room_labels_from_png, room_masks_from_label_png
from services.eval.segmentation import SegmentationScore, bormann_scores

__all__ = [
    "ROOMFORMER_FILTER",
    "Report",
    "SceneScore",
    "SegmentationScore",
    "aggregate",
    "bormann_scores",
    "evaluate_masks",
    "evaluate_plan",
    "evaluate_scene",
    "room_labels_from_png",
    "room_masks_from_label_png",
]
