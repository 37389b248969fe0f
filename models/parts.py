"""The learned parts by name, as the pipeline takes them (``FloorplanOptions.segmenter`` / ``.metric``).

``learned_parts("learned", "network")`` -> {"segmenter": LearnedSegmenter(), "metric": NetworkMetric(f)};
"classical" leaves a part out, so the pipeline uses its classical stand-in. Weights load lazily, once per
process, on first use (``models.loading``).
"""

from __future__ import annotations

from typing import Any

from services.errors import InputError

SEGMENTERS = ("classical", "learned")
METRICS = ("classical", "network")


def learned_parts(segmenter: str = "classical", metric: str = "classical", device: str | None = None) -> dict[str, Any]:
    """FloorplanOptions fields for the named room segmenter and metric (see the module doc)."""
    if segmenter not in SEGMENTERS:
        raise InputError(f"unknown segmenter {segmenter!r}; choose from {', '.join(SEGMENTERS)}")
    if metric not in METRICS:
        raise InputError(f"unknown metric {metric!r}; choose from {', '.join(METRICS)}")
    parts: dict[str, Any] = {}
    if segmenter == "learned":
        from models.segmenter import LearnedSegmenter

        parts["segmenter"] = LearnedSegmenter(device=device)
    if metric == "network":
        from models.metric import load_metric_network
        from services.floorplan.metric import NetworkMetric

        parts["metric"] = NetworkMetric(load_metric_network(device))
    return parts
