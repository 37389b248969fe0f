"""Writing simulated datasets: PLY scans, GeoJSON ground truth, optional density maps, an index."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from services.errors import InputError, LimitExceeded
from services.floorplan.density import density_map
from services.io.geojson import write_plan
from services.io.ply import write_ply
from services.sim.presets import get_preset
from services.sim.scene import generate_scene, scene_paths

MAX_SCENES = 100_000


def write_scene(
    preset: str, seed: int, index: int, out_dir: Path, density: bool = False, z_bin_m: float | None = None
) -> dict:
    """Generate scene ``index`` and write its files (each written whole, then renamed); its stats.

    ``density``: also the 256 x 256 density map in the evaluation frame (``z_bin_m``: height-bin counting).
    """
    start = time.perf_counter()
    scene = generate_scene(preset, seed, index)
    paths = scene_paths(out_dir, index)
    _atomic(paths["ply"], lambda tmp: write_ply(tmp, scene.points, scene.colors))
    _atomic(paths["geojson"], lambda tmp: write_plan(scene.plan, tmp))
    if density:
        image = density_map(scene.points, transform=scene.eval_transform, z_bin_m=z_bin_m).image
        _atomic(paths["density"], lambda tmp: np.save(tmp, image))
    stats = scene.stats()
    stats["seconds"] = round(time.perf_counter() - start, 3)
    stats["files"] = [p.name for key, p in paths.items() if density or key != "density"]
    return stats


def write_dataset(
    preset: str,
    count: int,
    seed: int,
    out_dir: str | Path,
    *,
    density: bool = False,
    z_bin_m: float | None = None,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Write ``count`` scenes of ``preset`` to ``out_dir`` (``scene_00000.ply``, ``.geojson``, ...)
    and ``index.json`` (preset, seed, count, per-scene stats); returns the index."""
    get_preset(preset)
    if count < 1:
        raise InputError(f"count must be at least 1, got {count}")
    if count > MAX_SCENES:
        raise LimitExceeded(f"count {count} exceeds the limit of {MAX_SCENES} scenes")
    if workers < 1:
        raise InputError(f"workers must be at least 1, got {workers}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    scenes: list[dict] = [{}] * count
    if workers == 1:
        for index in range(count):
            scenes[index] = write_scene(preset, seed, index, out, density, z_bin_m)
            if progress:
                progress(index + 1, count)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(write_scene, preset, seed, i, out, density, z_bin_m): i for i in range(count)}
            for done, future in enumerate(futures, start=1):
                scenes[futures[future]] = future.result()
                if progress:
                    progress(done, count)
    index = {
        "preset": preset,
        "description": get_preset(preset).description,
        "seed": int(seed),
        "count": int(count),
        "density": {"written": density, "size": 256, "z_bin_m": z_bin_m} if density else None,
        "seconds": round(time.perf_counter() - start, 2),
        "summary": summarise(scenes),
        "scenes": scenes,
    }
    _atomic(out / "index.json", lambda tmp: Path(tmp).write_text(json.dumps(index, indent=1)))
    return index


def summarise(scenes: list[dict]) -> dict:
    """Min / mean / max of the per-scene figures."""
    summary = {}
    for key in ("points", "rooms", "area_m2", "min_room_m2", "max_room_m2", "doors", "seconds"):
        values = np.array([s[key] for s in scenes], dtype=float)
        summary[key] = {"min": float(values.min()), "mean": round(float(values.mean()), 3), "max": float(values.max())}
    return summary


def _atomic(path: Path, write: Callable[[str], object]) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}{path.suffix}")
    try:
        write(str(tmp))
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
