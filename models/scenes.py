"""Scenes the learned parts train and are scored on: a density map with its ground-truth rooms in pixels.

Sources: the scan simulator (``services.sim``), real occupancy maps with human room segmentations
(walls = dense, as the pipeline reads them), and occupancy-like renderings of simulated plans (thin
walls with door gaps, clutter and speckle) so that the segmenter also generalises to laser maps.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from models import data
from services.errors import InputError

OCCUPIED_BELOW = 128  # grey level under which an occupancy-map pixel is an obstacle (black = wall)
FREE_ABOVE = 250  # grey level from which it is free floor (white)
FREE_LEVEL = 0.1  # density given to free floor


@dataclass
class Scene:
    """``density`` (H, W) float32 in [0, 1]; ``rooms_px``: ground-truth room polygons (n, 2) in (u, v) pixels
    (may be empty when only masks are known); ``masks`` (R, H, W) bool ground-truth rooms."""

    density: np.ndarray
    rooms_px: list[np.ndarray]
    metres_per_pixel: float
    masks: np.ndarray = field(default=None)  # type: ignore[assignment]
    name: str = ""

    def __post_init__(self) -> None:
        if self.masks is None:
            self.masks = data.plan_masks(self.rooms_px, self.density.shape)

    @property
    def labels(self) -> np.ndarray:
        return data.label_image(self.masks)


def plan_to_pixels(plan, transform) -> list[np.ndarray]:
    """FloorPlan rooms (metres) -> exterior rings in (u, v) pixels of ``transform``, without closing vertex."""
    rooms = []
    for room in plan.rooms:
        ring = np.asarray(room.polygon.exterior.coords, dtype=np.float64)[:-1]
        rooms.append(transform.to_pixels(ring))
    return rooms


def simulated_scene(preset: str, seed: int, size: int = 256) -> Scene:
    """One simulator scene: its density map framed in ``size`` px and its ground-truth rooms."""
    from services import sim

    result = sim.simulate_plan(preset=preset, seed=seed, size=size)
    density, transform, plan = result.density.image, result.density.transform, result.plan
    return Scene(
        np.clip(density.astype(np.float32), 0, 1),
        plan_to_pixels(plan, transform),
        transform.metres_per_pixel,
        name=f"{preset}-{seed}",
    )


def _cached(path: Path | None, make) -> Scene:
    if path is not None and path.is_file():
        with np.load(path) as f:
            rooms = [f[f"room{i}"] for i in range(int(f["count"]))]
            return Scene(f["density"], rooms, float(f["mpp"]), name=str(f["name"]))
    scene = make()
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        rooms = {f"room{i}": r for i, r in enumerate(scene.rooms_px)}
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(
            tmp, density=scene.density, mpp=scene.metres_per_pixel, name=scene.name, count=len(scene.rooms_px), **rooms
        )
        tmp.replace(path)
    return scene


def simulated_scenes(
    preset: str, count: int, seed: int, size: int = 256, cache_dir: Path | None = None, progress=None
) -> list[Scene]:
    """``count`` simulator scenes reproducible from ``seed`` (scene i uses seed ``seed * 100003 + i``).

    ``cache_dir``: keep each simulated scene there as .npz and reuse it (simulation is deterministic).
    """
    scenes = []
    for i in range(count):
        scene_seed = seed * 100_003 + i
        path = Path(cache_dir) / f"{preset}-{size}-{scene_seed}.npz" if cache_dir is not None else None
        scenes.append(_cached(path, lambda s=scene_seed: simulated_scene(preset, s, size)))
        if progress:
            progress(i + 1, count)
    return scenes


def occupancy_to_density(grey: np.ndarray, free_level: float = FREE_LEVEL) -> np.ndarray:
    """8-bit occupancy map (black = obstacle, white = free, grey = unknown) -> density (H, W) like a scan's:
    obstacles 1, free floor ``free_level`` (a scanned floor has points), unknown 0."""
    grey = np.asarray(grey)
    if grey.ndim != 2:
        raise InputError(f"an occupancy map must be a 2-D grey image, got shape {grey.shape}")
    density = np.where(grey >= FREE_ABOVE, free_level, 0.0).astype(np.float32)
    density[grey < OCCUPIED_BELOW] = 1.0
    return density


def occupancy_scene(map_path: Path, segmentation_path: Path, metres_per_pixel: float = 0.05) -> Scene:
    """A real occupancy map and its ground-truth segmentation PNG (each white component one room)."""
    from services.eval.masks import room_masks_from_label_png

    grey = cv2.imread(str(map_path), cv2.IMREAD_GRAYSCALE)
    if grey is None:
        raise InputError(f"cannot read occupancy map {map_path}")
    masks = room_masks_from_label_png(segmentation_path)
    stack = np.stack(masks) if masks else np.zeros((0, *grey.shape), dtype=bool)
    return Scene(occupancy_to_density(grey), [], metres_per_pixel, masks=stack, name=Path(map_path).stem)


def occupancy_like(scene: Scene, rng: np.random.Generator) -> Scene:
    """An occupancy-map-like rendering of a scene's ground truth: thin walls on room outlines, door gaps
    between touching rooms and to the outside, furniture blobs and speckle; same ground-truth rooms."""
    labels = scene.labels
    h, w = labels.shape
    mpp = scene.metres_per_pixel
    lab = labels.astype(np.float32)
    band = cv2.dilate(lab, np.ones((3, 3), np.uint8)) != cv2.erode(lab, np.ones((3, 3), np.uint8))
    thickness = int(rng.integers(1, 4))
    walls = cv2.dilate(band.astype(np.uint8), np.ones((thickness, thickness), np.uint8))
    walls[cv2.dilate((labels > 0).astype(np.uint8), np.ones((5, 5), np.uint8)) == 0] = 0
    door = max(2, int(round(rng.uniform(0.7, 1.1) / mpp / 2)))  # half a door's width, px
    for room in range(1, int(labels.max()) + 1):
        near = cv2.dilate((labels == room).astype(np.uint8), np.ones((5, 5), np.uint8)) & walls
        vs, us = np.nonzero(near)
        for _ in range(int(rng.integers(1, 3))):
            if len(us) and rng.random() < 0.85:
                j = int(rng.integers(len(us)))
                cv2.rectangle(
                    walls, (int(us[j]) - door, int(vs[j]) - door), (int(us[j]) + door, int(vs[j]) + door), 0, -1
                )
    density = np.where(
        cv2.dilate((labels > 0).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0,
        np.float32(rng.uniform(0.0, 0.25)),
        np.float32(0.0),
    )
    density[walls > 0] = 1.0
    inside = np.argwhere(labels > 0)
    for _ in range(int(rng.integers(0, 12)) if len(inside) else 0):  # furniture: outlines or solid boxes
        v, u = inside[int(rng.integers(len(inside)))]
        hu, hv = (int(x) for x in rng.integers(1, max(2, int(0.4 / mpp)), size=2))
        fill = 1 if rng.random() < 0.5 else -1
        cv2.rectangle(density, (int(u) - hu, int(v) - hv), (int(u) + hu, int(v) + hv), 1.0, fill)
    speckle = rng.random((h, w)) < rng.uniform(0, 0.004)
    density[speckle] = 1.0
    return Scene(density, scene.rooms_px, mpp, masks=scene.masks, name=scene.name + "-occ")
