"""The map between top-view pixels and metres.

Pixel coordinates (u, v) are continuous, u to the right (columns) and v down (rows), with
integer values at pixel *centres* (OpenCV's convention, as used by ``cv2.fillPoly`` and the
floor-plan evaluator). World coordinates (x, y) are metres in the scan's own frame, y up:

    x = origin_x + u * metres_per_pixel
    y = origin_y - v * metres_per_pixel

so ``origin`` is the world position of the centre of pixel (0, 0), the top-left one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PixelTransform:
    """Top-view pixel frame of a map: ``origin_x, origin_y`` in metres, square pixels."""

    origin_x: float
    origin_y: float
    metres_per_pixel: float
    width: int
    height: int

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Metres (..., 2) -> continuous pixel coordinates (..., 2) as (u, v)."""
        xy = np.asarray(xy, dtype=np.float64)
        u = (xy[..., 0] - self.origin_x) / self.metres_per_pixel
        v = (self.origin_y - xy[..., 1]) / self.metres_per_pixel
        return np.stack([u, v], axis=-1)

    def to_metres(self, uv: np.ndarray) -> np.ndarray:
        """Continuous pixel coordinates (..., 2) as (u, v) -> metres (..., 2)."""
        uv = np.asarray(uv, dtype=np.float64)
        x = self.origin_x + uv[..., 0] * self.metres_per_pixel
        y = self.origin_y - uv[..., 1] * self.metres_per_pixel
        return np.stack([x, y], axis=-1)

    def to_dict(self) -> dict[str, float | int]:
        return {
            "origin_x": self.origin_x,
            "origin_y": self.origin_y,
            "metres_per_pixel": self.metres_per_pixel,
            "width": self.width,
            "height": self.height,
        }

    @classmethod
    def from_dict(cls, data: dict) -> PixelTransform:
        return cls(
            float(data["origin_x"]),
            float(data["origin_y"]),
            float(data["metres_per_pixel"]),
            int(data["width"]),
            int(data["height"]),
        )
