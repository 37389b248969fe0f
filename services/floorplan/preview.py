"""Preview image: the density map with the room polygons drawn over it (cv2), as PNG bytes; one per
level of a multi-storey plan, with an optional caption (the level and its heights) in the top-left corner."""

from __future__ import annotations

import colorsys

import cv2
import numpy as np

from services.floorplan.plan import FloorPlan
from services.floorplan.transform import PixelTransform

MIN_SIDE = 512
MAX_SIDE = 2048


def _colour(i: int) -> tuple[int, int, int]:
    r, g, b = colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.85, 0.95)
    return int(b * 255), int(g * 255), int(r * 255)


def draw_plan(image: np.ndarray, plan: FloorPlan, transform: PixelTransform, label: str | None = None) -> np.ndarray:
    """BGR uint8 picture: ``image`` (H, W) in [0, 1] inverted to dark-on-white, rooms filled lightly and
    outlined, ``label`` written in the top-left corner."""
    h, w = image.shape
    scale = 1.0
    if max(h, w) < MIN_SIDE:
        scale = MIN_SIDE / max(h, w)
    elif max(h, w) > MAX_SIDE:
        scale = MAX_SIDE / max(h, w)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    grey = (255 * (1.0 - np.clip(image, 0.0, 1.0))).astype(np.uint8)
    grey = cv2.resize(grey, size, interpolation=cv2.INTER_NEAREST if scale > 1 else cv2.INTER_AREA)
    canvas = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    fill = canvas.copy()
    thickness = max(1, round(scale))
    shift = 4  # sub-pixel drawing precision
    outlines = []
    for i, room in enumerate(plan.rooms):
        pts = []
        for ring in [room.polygon.exterior, *room.polygon.interiors]:
            uv = transform.to_pixels(np.asarray(ring.coords)[:, :2])
            pts.append(np.round(((uv + 0.5) * scale - 0.5) * (1 << shift)).astype(np.int32))
        cv2.fillPoly(fill, pts, _colour(i), lineType=cv2.LINE_AA, shift=shift)
        outlines.append((_colour(i), pts))
    canvas = cv2.addWeighted(fill, 0.35, canvas, 0.65, 0)
    for colour, pts in outlines:
        cv2.polylines(canvas, pts, True, colour, thickness, cv2.LINE_AA, shift=shift)
        for p in pts:
            for q in p:
                cv2.circle(canvas, (int(q[0]), int(q[1])), (thickness + 1) << shift, colour, -1, cv2.LINE_AA, shift)
    if label:
        _caption(canvas, label)
    return canvas


def _caption(canvas: np.ndarray, text: str) -> None:
    """Write ``text`` in black on a white box in the top-left corner of ``canvas`` (in place)."""
    scale = max(0.4, canvas.shape[1] / 1200)
    thickness = max(1, round(scale * 1.5))
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)
    pad = max(2, round(6 * scale))
    cv2.rectangle(canvas, (0, 0), (w + 2 * pad, h + base + 2 * pad), (255, 255, 255), -1)
    cv2.putText(canvas, text, (pad, pad + h), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), thickness, cv2.LINE_AA)


def preview_png(image: np.ndarray, plan: FloorPlan, transform: PixelTransform, label: str | None = None) -> bytes:
    """PNG bytes of ``draw_plan``."""
    ok, data = cv2.imencode(".png", draw_plan(image, plan, transform, label))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return data.tobytes()
