"""Reading scenes to score: MonteScan GeoJSON plans (metres) and Structured3D pixel formats.

- ``.geojson``: a FloorPlan in metres (``services/io/geojson.py``). The ground truth's top-level
  ``montescan.transform`` (``PixelTransform.to_dict()``) gives the evaluation frame; without it a
  256 x 256 frame is fitted to the ground truth's bounds with a 10 % margin.
- ``.json``: ``{"rooms": [ring, ...]}`` in the pixel frame, a ring being ``[[x, y], ...]`` (open
  or closed); a room with holes is a list of rings ``[exterior, hole, ...]``.
- ``.npy``: an array of closed rings (an object array, or a regular (R, n, 2) array), as the
  RoomFormer reproductions ship them. Object arrays need pickle: load only files you trust.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from shapely.errors import GEOSException

from services.errors import InputError
from services.eval.floorplan import (
    PolygonLike,
    SceneScore,
    evaluate_plan,
    evaluate_scene,
    fit_transform,
    plan_to_pixel_polygons,
)
from services.floorplan.plan import FloorPlan
from services.floorplan.transform import PixelTransform
from services.io.geojson import read_plan

SUFFIXES = (".geojson", ".json", ".npy")  # order of preference when a stem has several
DEFAULT_SIZE = (256, 256)


def read_pixel_rooms(path: str | Path) -> list[PolygonLike]:
    """Rooms of a pixel-frame file (.json or .npy) as polygons for :func:`evaluate_scene`."""
    path = Path(path)
    if path.suffix == ".npy":
        try:
            array = np.load(path, allow_pickle=True)
        except (OSError, ValueError, EOFError) as exc:
            raise InputError(f"cannot read prediction array {path}: {exc}") from exc
        if array.dtype != object and (array.ndim != 3 or array.shape[-1] != 2):
            raise InputError(f"{path}: expected rings of shape (R, n, 2) or an object array, got {array.shape}")
        return list(array)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read JSON rooms {path}: {exc}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("rooms"), list):
        raise InputError(f'{path}: expected an object {{"rooms": [[[x, y], ...], ...]}}')
    return data["rooms"]


def _read_plan(path: Path) -> FloorPlan:
    try:
        return read_plan(path)
    except (KeyError, TypeError, ValueError, AttributeError, GEOSException) as exc:
        raise InputError(f"malformed GeoJSON floor plan {path}: {exc!r}") from exc


def _stored_transform(plan: FloorPlan, path: Path) -> PixelTransform | None:
    stored = plan.metadata.get("transform")
    if stored is None:
        return None
    try:
        transform = PixelTransform.from_dict(stored)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: malformed montescan.transform {stored!r}: {exc!r}") from exc
    if transform.metres_per_pixel <= 0 or transform.width <= 0 or transform.height <= 0:
        raise InputError(f"{path}: montescan.transform needs positive metres_per_pixel, width and height")
    return transform


def load_scene(
    pred_path: str | Path, gt_path: str | Path, size: tuple[int, int] = DEFAULT_SIZE
) -> tuple[list[PolygonLike], list[PolygonLike], tuple[int, int]]:
    """Prediction and ground-truth rooms of one scene in one pixel frame, and that frame's (H, W)."""
    pred_path, gt_path = Path(pred_path), Path(gt_path)
    for path in (pred_path, gt_path):
        if path.suffix not in SUFFIXES:
            raise InputError(f"{path}: unsupported file type (expected one of {', '.join(SUFFIXES)})")
        if not path.is_file():
            raise InputError(f"{path}: no such file")
    transform: PixelTransform | None = None
    if gt_path.suffix == ".geojson":
        gt_plan = _read_plan(gt_path)
        transform = _stored_transform(gt_plan, gt_path) or fit_transform(gt_plan)
        gt_rooms: list[PolygonLike] = plan_to_pixel_polygons(gt_plan, transform)
    else:
        gt_rooms = read_pixel_rooms(gt_path)
    if pred_path.suffix == ".geojson":
        pred_plan = _read_plan(pred_path)
        transform = transform or _stored_transform(pred_plan, pred_path)
        if transform is None:
            raise InputError(
                f"{pred_path} is in metres but neither it nor the pixel ground truth {gt_path} carries a "
                "montescan.transform to map it to pixels"
            )
        pred_rooms: list[PolygonLike] = plan_to_pixel_polygons(pred_plan, transform)
    else:
        pred_rooms = read_pixel_rooms(pred_path)
    if transform is not None:
        size = (transform.height, transform.width)
    return pred_rooms, gt_rooms, size


def evaluate_files(
    pred_path: str | Path, gt_path: str | Path, size: tuple[int, int] = DEFAULT_SIZE, **options: Any
) -> SceneScore:
    """Score one prediction file against one ground-truth file (see the module doc for formats).
    Two GeoJSON plans of which one has storeys (rooms with ``level``) are scored level by level."""
    if Path(pred_path).suffix == Path(gt_path).suffix == ".geojson":
        load_scene(pred_path, gt_path, size)  # the same checks as for one storey
        pred_plan, gt_plan = _read_plan(Path(pred_path)), _read_plan(Path(gt_path))
        if any(room.level is not None for room in (*pred_plan.rooms, *gt_plan.rooms)):
            try:
                return evaluate_plan(pred_plan, gt_plan, name=Path(gt_path).stem, **options)
            except InputError as exc:
                raise InputError(f"{pred_path} vs {gt_path}: {exc}") from exc
    pred, gt, frame = load_scene(pred_path, gt_path, size)
    try:
        return evaluate_scene(pred, gt, size=frame, name=Path(gt_path).stem, **options)
    except InputError as exc:
        raise InputError(f"{pred_path} vs {gt_path}: {exc}") from exc


def _by_stem(folder: Path) -> dict[str, Path]:
    files: dict[str, Path] = {}
    for suffix in reversed(SUFFIXES):
        for path in folder.glob(f"*{suffix}"):
            if path.is_file():
                files[path.stem] = path
    return files


def evaluate_folders(
    pred_dir: str | Path, gt_dir: str | Path, size: tuple[int, int] = DEFAULT_SIZE, **options: Any
) -> tuple[list[SceneScore], list[str]]:
    """Score every ground-truth scene of ``gt_dir`` against the prediction with the same file stem.

    Returns the scores (sorted by stem) and the stems without a prediction; those score 0 (an empty
    prediction), as a method that produced nothing would. Predictions without truth are ignored.
    """
    pred_dir, gt_dir = Path(pred_dir), Path(gt_dir)
    for folder in (pred_dir, gt_dir):
        if not folder.is_dir():
            raise InputError(f"{folder}: not a folder")
    gt_files, pred_files = _by_stem(gt_dir), _by_stem(pred_dir)
    if not gt_files:
        raise InputError(f"{gt_dir}: no ground-truth files ({', '.join(SUFFIXES)})")
    scores, missing = [], []
    for stem in sorted(gt_files):
        if stem in pred_files:
            scores.append(evaluate_files(pred_files[stem], gt_files[stem], size, **options))
        else:
            missing.append(stem)
            _, gt, frame = load_scene(gt_files[stem], gt_files[stem], size)
            scores.append(evaluate_scene([], gt, size=frame, name=stem))
    return scores, missing
