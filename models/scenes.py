"""Scenes the learned parts train and are scored on: a density map with its ground-truth rooms in pixels.

Sources: the scan simulator (``services.sim``), real occupancy maps with human room segmentations
(walls = dense, as the pipeline reads them), and occupancy-like renderings of simulated plans (thin
walls with door gaps, clutter and speckle, known free floor) so that the segmenter also generalises to
laser maps.

A simulated scene comes in two framings: the paper's 256 x 256 density map (``Scene.density``, what the
metric network sees) and, in ``Scene.pipeline``, the map the pipeline itself builds from the scan
(``services.floorplan.pipeline.load_levels``: its resolution, its framing, and the vertical extent of
the points as wall evidence), from which ``scene_evidence`` computes the pipeline's ``Evidence``:
what the room segmenter sees at run time.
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
    wall_extent: np.ndarray | None = None  # vertical extent of the points (point clouds, see ``compute_evidence``)
    upper_extent: np.ndarray | None = None  # the same for the storey's top band
    slab_seen: np.ndarray | None = None  # pixels holding floor or ceiling points (point clouds)
    pipeline: Scene | None = None  # the same scene as the pipeline loads it (simulated scenes)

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


def scene_evidence(scene: Scene):
    """The pipeline's ``Evidence`` of ``scene`` (``compute_evidence`` as ``pipeline.py`` calls it: known
    free space of occupancy maps, vertical extents of point clouds, else the density map alone)."""
    from services.floorplan.evidence import compute_evidence

    return compute_evidence(
        scene.density,
        scene.metres_per_pixel,
        scene.free,
        wall_extent=scene.wall_extent,
        upper_extent=scene.upper_extent,
        slab_seen=scene.slab_seen,
    )


def pipeline_view(scene: Scene) -> Scene:
    """The scene as the pipeline loads it: ``scene.pipeline`` where there is one, else the scene itself."""
    return scene.pipeline if scene.pipeline is not None else scene


def _first_storey_rooms(plan) -> None:
    plan.rooms = [room for room in plan.rooms if room.level in (None, 0)]


def simulated_scene(preset: str, seed: int, index: int, size: int = 256) -> Scene:
    """Scene ``index`` of the simulator (``services.sim.generate_scene``): the density map of its scan in the
    ``size`` px frame (``services.floorplan.density``) and its ground-truth rooms (first storey); in
    ``pipeline`` the same scan loaded by the pipeline (``load_levels``, first level, default options)."""
    from services.floorplan.density import density_map
    from services.floorplan.pipeline import FloorplanOptions, load_levels
    from services.sim import generate_scene

    sim_scene = generate_scene(preset, seed, index)
    density = density_map(sim_scene.points, size=size)
    plan = sim_scene.plan
    _first_storey_rooms(plan)
    name = f"{preset}-{seed}-{index}"
    level = load_levels(sim_scene.points, FloorplanOptions())[0]
    transform = level.density.transform
    pipeline = Scene(
        level.density.image.astype(np.float32),
        plan_to_pixels(plan, transform),
        transform.metres_per_pixel,
        name=name + "-pipeline",
        wall_extent=None if level.wall_extent is None else level.wall_extent.astype(np.uint16),
        upper_extent=None if level.upper_extent is None else level.upper_extent.astype(np.uint16),
        slab_seen=level.slab_seen,
    )
    return Scene(
        density.image.astype(np.float32),
        plan_to_pixels(plan, density.transform),
        density.transform.metres_per_pixel,
        name=name,
        pipeline=pipeline,
    )


CACHE_VERSION = "v3"  # v2: with the pipeline's framing and wall extents; v3: and the floor and ceiling seen


SIDE_ARRAYS = ("wall_extent", "upper_extent", "slab_seen")


def _scene_arrays(scene: Scene, prefix: str) -> dict[str, np.ndarray]:
    out = {f"{prefix}density": scene.density, f"{prefix}mpp": scene.metres_per_pixel, f"{prefix}name": scene.name}
    out[f"{prefix}count"] = len(scene.rooms_px)
    out.update({f"{prefix}room{i}": r for i, r in enumerate(scene.rooms_px)})
    for key in SIDE_ARRAYS:
        if getattr(scene, key) is not None:
            out[prefix + key] = getattr(scene, key)
    return out


def _scene_from(f, prefix: str) -> Scene:
    rooms = [f[f"{prefix}room{i}"] for i in range(int(f[f"{prefix}count"]))]
    extents = {k: f.get(prefix + k) for k in SIDE_ARRAYS}
    return Scene(f[f"{prefix}density"], rooms, float(f[f"{prefix}mpp"]), name=str(f[f"{prefix}name"]), **extents)


def _cached(path: Path | None, make) -> Scene:
    if path is not None and path.is_file():
        with np.load(path) as f:
            scene = _scene_from(f, "")
            if "p_density" in f:
                scene.pipeline = _scene_from(f, "p_")
            return scene
    scene = make()
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = _scene_arrays(scene, "")
        if scene.pipeline is not None:
            arrays.update(_scene_arrays(scene.pipeline, "p_"))
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez_compressed(tmp, **arrays)
        tmp.replace(path)
    return scene


def simulated_scenes(
    preset: str, count: int, seed: int, size: int = 256, cache_dir: Path | None = None, progress=None
) -> list[Scene]:
    """``count`` simulator scenes reproducible from ``seed`` (scene i: ``generate_scene(preset, seed, i)``).

    ``preset``: a preset name, or several separated by commas, used in turn (scene i: preset i mod k).

    ``cache_dir``: keep each simulated scene (both framings) there as .npz and reuse it (simulation is
    deterministic).
    """
    names = [name.strip() for name in preset.split(",") if name.strip()]
    scenes = []
    for i in range(count):
        name = names[i % len(names)]
        path = Path(cache_dir) / f"{name}-{size}-{seed}-{i}.{CACHE_VERSION}.npz" if cache_dir is not None else None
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
    """An occupancy-map-like rendering of a scene's ground truth, as ``occupancy_scene`` reads a laser map:
    density 1 on thin walls along the room outlines (door gaps between touching rooms and to the outside),
    furniture blobs and speckle, 0 elsewhere; ``free``: the known free floor in and just around the rooms.
    Same ground-truth rooms."""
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
    near_rooms = cv2.dilate((labels > 0).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    density = np.zeros((h, w), np.float32)
    density[walls > 0] = 1.0
    inside = np.argwhere(labels > 0)
    for _ in range(int(rng.integers(0, 8)) if len(inside) else 0):  # furniture: outlines or solid boxes
        v, u = inside[int(rng.integers(len(inside)))]
        hu, hv = (int(x) for x in rng.integers(1, max(2, int(0.4 / mpp)), size=2))
        fill = 1 if rng.random() < 0.5 else -1
        cv2.rectangle(density, (int(u) - hu, int(v) - hv), (int(u) + hu, int(v) + hv), 1.0, fill)
    speckle = (rng.random((h, w)) < rng.uniform(0, 0.004)) & near_rooms
    density[speckle] = 1.0
    free = near_rooms & (density == 0)
    return Scene(density, scene.rooms_px, mpp, masks=scene.masks, name=scene.name + "-occ", free=free)
