"""One simulated scene: a building of a preset, its scan, and the ground truth in the paper's frame."""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.errors import InputError
from services.floorplan.density import density_map
from services.floorplan.plan import FloorPlan
from services.floorplan.transform import PixelTransform
from services.sim.plans import Building, building_from_rooms, generate_building
from services.sim.presets import Preset, get_preset
from services.sim.scan import ScanSpec, scan_building
from services.sim.sources import real_data_folder, structured3d_building

EVAL_SIZE = 256  # the paper's density-map frame


@dataclass
class SimScene:
    """A simulated scan: ``points`` (N, 3) float32 metres, ``colors`` (N, 3) uint8, ground-truth
    ``plan`` (metres, same frame), ``eval_transform`` (the 256 x 256 frame of ``density_map(points,
    size=256)``), and the ``building`` it was scanned from (doors, windows, storeys)."""

    points: np.ndarray
    colors: np.ndarray
    plan: FloorPlan
    eval_transform: PixelTransform
    building: Building
    preset: str
    seed: int
    index: int

    def stats(self) -> dict:
        """Counts and sizes for the dataset index."""
        areas = [room.area_m2 for room in self.plan.rooms]
        return {
            "index": self.index,
            "points": int(len(self.points)),
            "rooms": len(self.plan.rooms),
            "storeys": len(self.building.storeys),
            "family": self.building.family,
            "area_m2": round(float(sum(areas)), 2),
            "min_room_m2": round(float(min(areas)), 2),
            "max_room_m2": round(float(max(areas)), 2),
            "doors": sum(len(s.doors) for s in self.building.storeys),
            "ceiling_m": [round(s.ceiling_m, 3) for s in self.building.storeys],
        }


def scene_rng(preset: str, seed: int, index: int, stream: int) -> np.random.Generator:
    """The generator of scene ``index`` of ``preset`` under ``seed`` (stream 0: plan, 1: scan);
    independent of how many scenes are generated."""
    return np.random.default_rng([zlib.crc32(preset.encode()), int(seed), int(index), stream])


def simulate_building(preset: str | Preset, rng: np.random.Generator, *, index: int = 0) -> Building:
    """A building of ``preset`` (plans with walls, doors, windows); ``index`` picks the real plan of
    the ``s3d-plans`` preset. Raises InputError when a preset's real data is absent."""
    preset = get_preset(preset) if isinstance(preset, str) else preset
    if preset.source == "structured3d":
        return structured3d_building(index, preset.plan, rng)
    real_data = real_data_folder()
    if preset.source == "matterport" and (
        real_data is None or not (real_data / "room_shapes" / "matterport_layout_trainval.zip").is_file()
    ):
        raise InputError(f"the {preset.name} preset needs ../shared/real_data/room_shapes, which is absent")
    return generate_building(preset.plan, rng, real_data=real_data)


def simulate_plan(preset: str | Preset, rng: np.random.Generator, *, index: int = 0) -> FloorPlan:
    """Ground-truth floor plan only (fast, ~20 ms): room interiors in metres, ``level`` on two storeys."""
    return simulate_building(preset, rng, index=index).floorplan()


def scan_plan(
    plan: Building | FloorPlan, rng: np.random.Generator, preset: str | Preset = "s3d-like"
) -> tuple[np.ndarray, np.ndarray]:
    """Scan a building (or a bare floor plan, walls = the gaps between its rooms) with ``preset``'s
    scanner: points (N, 3) float32 metres and colours (N, 3) uint8."""
    preset = get_preset(preset) if isinstance(preset, str) else preset
    if isinstance(plan, FloorPlan):
        if not plan.rooms:
            raise InputError("cannot scan a floor plan without rooms")
        if len({room.level for room in plan.rooms}) > 1:
            raise InputError("scan_plan of a bare FloorPlan supports one level; pass a Building")
        plan = building_from_rooms([room.polygon for room in plan.rooms], preset.plan, rng, family="given")
    return scan_building(plan, preset.scan, rng)


def generate_scene(preset: str, seed: int, index: int, *, scan: ScanSpec | None = None) -> SimScene:
    """Scene ``index`` of ``preset`` under ``seed``: deterministic, whatever the dataset size.

    ``scan`` overrides the preset's scanner (e.g. fewer points for fast training data); the plan
    stays the same.
    """
    spec = get_preset(preset)
    building = simulate_building(spec, scene_rng(preset, seed, index, 0), index=index)
    points, colors = scan_building(building, scan or spec.scan, scene_rng(preset, seed, index, 1))
    transform = density_map(points, size=EVAL_SIZE).transform
    plan = building.floorplan()
    plan.metadata.update(
        {
            "preset": preset,
            "seed": int(seed),
            "index": int(index),
            "transform": transform.to_dict(),
            "storeys": [
                {"level": i, "floor_z": round(s.floor_z, 4), "ceiling_m": round(s.ceiling_m, 4)}
                for i, s in enumerate(building.storeys)
            ],
        }
    )
    return SimScene(points, colors, plan, transform, building, preset, int(seed), int(index))


def scene_paths(out_dir: Path, index: int) -> dict[str, Path]:
    stem = f"scene_{index:05d}"
    return {
        "ply": out_dir / f"{stem}.ply",
        "geojson": out_dir / f"{stem}.geojson",
        "density": out_dir / f"{stem}_density.npy",
    }
