"""Wall and free-space evidence read off a top-view density (or occupancy) map.

Every later stage of MonteFloor looks at the scene through these maps: the classical segmenter
cuts the free space into rooms, and the classical metric (``metric.py``) asks whether room
boundaries lie on walls and room interiors on free space. Lengths are given in metres and turned
into pixels with the map's resolution, so the same settings work at any scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage
from skimage.filters import threshold_otsu


@dataclass(frozen=True)
class EvidenceConfig:
    """Lengths in metres; ``wall_quantile`` picks the robust "full wall" density level."""

    wall_quantile: float = 0.98
    footprint_closing_m: float = 0.25
    max_filled_hole_m2: float = 1.5
    wall_blur_m: float = 0.1


@dataclass
class Evidence:
    """Per-pixel evidence, all (H, W).

    ``density``: the map scaled so that a typical wall is 1 (clipped to [0, 1]);
    ``wall``: boolean wall pixels; ``free``: boolean free floor (scanned, not wall);
    ``interior``: ``free`` with small holes (furniture, clutter) filled, the area rooms should cover;
    ``footprint``: the scanned area; ``wall_soft``: blurred wall evidence in [0, 1] used to score
    room boundaries.
    """

    density: np.ndarray
    wall: np.ndarray
    free: np.ndarray
    interior: np.ndarray
    footprint: np.ndarray
    wall_soft: np.ndarray
    metres_per_pixel: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.density.shape  # type: ignore[return-value]


def _disk(radius_px: float) -> np.ndarray:
    r = max(1, int(round(radius_px)))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def fill_small_holes(mask: np.ndarray, max_area_px: float) -> np.ndarray:
    """``mask`` with every hole (background component not touching the border) under ``max_area_px`` filled."""
    holes = ~mask
    labels, count = ndimage.label(holes)
    if count == 0:
        return mask.copy()
    sizes = np.bincount(labels.ravel(), minlength=count + 1)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    small = sizes <= max_area_px
    small[0] = False
    small[border] = False
    return mask | small[labels]


def wall_threshold(density: np.ndarray) -> float:
    """Density level separating walls from floor: Otsu's threshold on the non-empty pixels' log density."""
    values = density[density > 0]
    if values.size < 16 or np.ptp(values) <= 0:
        return 0.5
    logs = np.log(values)
    return float(np.exp(threshold_otsu(logs)))


def compute_evidence(
    image: np.ndarray,
    metres_per_pixel: float,
    known_free: np.ndarray | None = None,
    config: EvidenceConfig = EvidenceConfig(),
) -> Evidence:
    """Evidence from a density map ``image`` (H, W) >= 0 (walls dense); ``known_free`` (H, W) bool
    marks pixels known to be free (occupancy maps), else free space is inferred from the density."""
    image = np.nan_to_num(np.asarray(image, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    image = np.clip(image, 0.0, None)
    mpp = float(metres_per_pixel)
    filled_px = config.max_filled_hole_m2 / mpp**2
    if known_free is not None:
        free = np.asarray(known_free, dtype=bool) & (image < 0.5 * max(float(image.max()), 1e-9))
        wall = (image > 0) & ~free
        level = float(np.quantile(image[wall], config.wall_quantile)) if wall.any() else 1.0
        footprint = free | wall
    else:
        nonzero = image[image > 0]
        level = float(np.quantile(nonzero, config.wall_quantile)) if nonzero.size else 1.0
        scaled = image / max(level, 1e-12)
        wall = scaled >= wall_threshold(np.clip(scaled, 0, 1))
        scanned = image > 0
        closed = cv2.morphologyEx(scanned.astype(np.uint8), cv2.MORPH_CLOSE, _disk(config.footprint_closing_m / mpp))
        footprint = closed.astype(bool)
        # A map with walls but (almost) no floor points: the free space is what the walls enclose.
        enclosed = ndimage.binary_fill_holes(
            cv2.morphologyEx(wall.astype(np.uint8), cv2.MORPH_CLOSE, _disk(config.footprint_closing_m / mpp)) > 0
        )
        if enclosed.sum() > 0 and (footprint & enclosed & ~wall).sum() < 0.3 * (enclosed & ~wall).sum():
            footprint = enclosed | footprint
        free = footprint & ~wall
    density = np.clip(image / max(level, 1e-12), 0.0, 1.0)
    free = cv2.morphologyEx(free.astype(np.uint8), cv2.MORPH_OPEN, _disk(0.5)).astype(bool)
    interior = fill_small_holes(free, filled_px)
    wall_soft = np.maximum(density, wall.astype(np.float64))
    sigma = max(config.wall_blur_m / mpp, 0.5)
    wall_soft = cv2.GaussianBlur(wall_soft, (0, 0), sigma)
    wall_soft = wall_soft / max(float(wall_soft.max()), 1e-12)
    return Evidence(
        density=density.astype(np.float32),
        wall=wall,
        free=free,
        interior=interior,
        footprint=footprint,
        wall_soft=wall_soft.astype(np.float32),
        metres_per_pixel=mpp,
    )
