"""Plans from real data: the Structured3D test plans (pixel frame) turned into metric buildings."""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import numpy as np
from shapely.geometry import Polygon

from services.errors import InputError
from services.sim.plans import Building, PlanSpec, building_from_rooms

REAL_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "real_data"
S3D_GT = Path("structured3d_test") / "gt"
EXTENT_M = (9.0, 18.0)  # the longer side of a Structured3D apartment, metres (the frame has no scale)


def real_data_folder(folder: Path | None = None) -> Path | None:
    """The shared real-data folder (``ROOT.parent / shared / real_data``) or None when absent."""
    folder = REAL_DATA if folder is None else Path(folder)
    return folder if folder.is_dir() else None


@lru_cache(maxsize=4)
def structured3d_plans(folder: str) -> tuple[tuple[str, tuple[np.ndarray, ...]], ...]:
    """(scene name, room rings (n, 2) in the 256 x 256 pixel frame, y down) of every test plan."""
    gt = Path(folder) / S3D_GT
    files = sorted(gt.glob("*.json")) if gt.is_dir() else []
    if not files:
        raise InputError(f"the s3d-plans preset needs the Structured3D test plans in {gt}, which is absent")
    plans = []
    for path in files:
        rooms = json.loads(path.read_text())["rooms"]
        plans.append((path.stem, tuple(np.asarray(room, dtype=float) for room in rooms if len(room) >= 3)))
    return tuple(plans)


def structured3d_building(index: int, spec: PlanSpec, rng: np.random.Generator, folder: Path | None = None) -> Building:
    """Plan ``index`` (cycling) of the Structured3D test set at a plausible scale, as a building.

    Pixels become metres with one random scale (longer side ``EXTENT_M``) and y flipped up; walls are
    the gaps between the rooms; doors are cut between neighbours.
    """
    base = real_data_folder(folder)
    if base is None:
        raise InputError(f"the s3d-plans preset needs the real-data folder {REAL_DATA}, which is absent")
    plans = structured3d_plans(str(base))
    name, rings = plans[index % len(plans)]
    every = np.concatenate(rings)
    extent_px = float(max(np.ptp(every[:, 0]), np.ptp(every[:, 1]), 1.0))
    mpp = float(rng.uniform(*EXTENT_M)) / extent_px
    rooms = [Polygon(np.column_stack([ring[:, 0] * mpp, -ring[:, 1] * mpp])) for ring in rings]
    building = building_from_rooms(rooms, spec, rng, family="structured3d")
    building.metadata.update({"source_scene": name, "source_metres_per_pixel": round(mpp, 6)})
    return building
