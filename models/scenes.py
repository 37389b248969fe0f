"""Scenes the learned parts train and are scored on: a density map with its ground-truth rooms in pixels.

Sources: the scan simulator (``services.sim``), real occupancy maps with human room segmentations
(walls = dense, as the pipeline reads them), and occupancy-like renderings of simulated plans (thin
walls with door gaps, clutter and speckle) so that the segmenter also generalises to laser maps.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from models import data


@dataclass
class Scene:
    """``density`` (H, W) float32 in [0, 1]; ``rooms_px``: ground-truth room polygons (n, 2) in (u, v) pixels
    (may be empty when only masks are known); ``masks`` (R, H, W) bool ground-truth rooms."""

    density: np.ndarray
    rooms_px: list[np.ndarray]
    metres_per_pixel: float
    masks: np.ndarray = field(default=None)  # type: ignore[assignment]
    name: str = ""
    free: np.ndarray | None = None  # known free space (occupancy maps)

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


def simulated_scene(preset: str, seed: int, index: int, size: int = 256) -> Scene:
    """Scene ``index`` of the simulator (``services.sim.generate_scene``): the density map of its scan in the
    ``size`` px frame (``services.floorplan.density``) and its ground-truth rooms (first storey)."""
    from services.floorplan.density import density_map
    from services.sim import generate_scene

    sim_scene = generate_scene(preset, seed, index)
    density = density_map(sim_scene.points, size=size)
    plan = sim_scene.plan
    plan.rooms = [room for room in plan.rooms if room.level in (None, 0)]
    return Scene(
        density.image.astype(np.float32),
        plan_to_pixels(plan, density.transform),
        density.transform.metres_per_pixel,
        name=f"{preset}-{seed}-{index}",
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
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez_compressed(
            tmp, density=scene.density, mpp=scene.metres_per_pixel, name=scene.name, count=len(scene.rooms_px), **rooms
        )
        tmp.replace(path)
    return scene


def simulated_scenes(
    preset: str, count: int, seed: int, size: int = 256, cache_dir: Path | None = None, progress=None
) -> list[Scene]:
    """``count`` simulator scenes reproducible from ``seed`` (scene i: ``generate_scene(preset, seed, i)``).

    ``preset``: a preset name, or several separated by commas, used in turn (scene i: preset i mod k).

    ``cache_dir``: keep each simulated scene there as .npz and reuse it (simulation is deterministic).
    """
    names = [name.strip() for name in preset.split(",") if name.strip()]
    scenes = []
    for i in range(count):
        name = names[i % len(names)]
        path = Path(cache_dir) / f"{name}-{size}-{seed}-{i}.npz" if cache_dir is not None else None
        scenes.append(_cached(path, lambda n=name, i=i: simulated_scene(n, seed, i, size)))
        if progress:
            progress(i + 1, count)
    return scenes


def occupancy_scene(map_path: Path, segmentation_path: Path, metres_per_pixel: float = 0.05) -> Scene:
    """A real occupancy map read as the pipeline reads it (``services.io.raster.read_top_view``: walls = 1)
    and its ground-truth segmentation PNG (each white component one room); ``free``: known free space."""
    from services.eval.masks import room_masks_from_label_png
    from services.io.raster import read_top_view

    top = read_top_view(map_path, kind="occupancy", resolution_m=metres_per_pixel)
    masks = room_masks_from_label_png(segmentation_path)
    stack = np.stack(masks) if masks else np.zeros((0, *top.shape), dtype=bool)
    density = top.density.astype(np.float32)
    return Scene(density, [], top.transform.metres_per_pixel, masks=stack, name=Path(map_path).stem, free=top.free)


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
