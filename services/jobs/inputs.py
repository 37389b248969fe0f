"""Cheap checks of an uploaded file before a job is queued: format, point count, pixels.

The format comes from the content (``services.io.sniff``); point counts from the readers' headers
(``services.io.pointcloud.open_source``), or by counting lines for text point lists; images and maps
by their header size. The pipeline still validates the content when the job runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.errors import InputError, LimitExceeded
from services.io.sniff import IMAGE_FORMATS, POINT_FORMATS, sniff_format

INPUT_KINDS = ("pointcloud", "density", "occupancy")


@dataclass
class InputInfo:
    """What the header says: format, the declared input kind (None: the pipeline decides), size."""

    format: str
    input_kind: str | None
    points: int | None = None
    width: int | None = None
    height: int | None = None


def _check_points(points: int, max_points: int) -> None:
    if points <= 0:
        raise InputError("the point cloud holds no points")
    if points > max_points:
        raise LimitExceeded(f"the point cloud holds {points:,} points; the limit is {max_points:,}")


def _text_lines(path: Path) -> int:
    with path.open("rb") as f:
        return sum(chunk.count(b"\n") for chunk in iter(lambda: f.read(1 << 20), b"")) + 1


def image_size(path: Path, max_pixels: int, what: str = "image") -> tuple[int, int]:
    """(width, height) of an image from its header; InputError when unreadable, LimitExceeded when big."""
    from PIL import Image

    try:
        with Image.open(path) as image:
            width, height = image.size
            image.verify()
    except Image.DecompressionBombError as exc:
        raise LimitExceeded(f"the {what} has too many pixels (limit {max_pixels})") from exc
    except Exception as exc:
        raise InputError(f"the {what} is not a readable image: {exc}") from exc
    if width * height > max_pixels:
        raise LimitExceeded(f"the {what} has {width}x{height} = {width * height} pixels; the limit is {max_pixels}")
    if width < 2 or height < 2:
        raise InputError(f"the {what} is {width}x{height} pixels; that is too small")
    return width, height


def inspect_floorplan_input(path: Path, input_kind: str | None, max_points: int, max_raster_pixels: int) -> InputInfo:
    """Check a floor-plan input (point cloud, density or occupancy map) by its content and header."""
    if input_kind is not None and input_kind not in INPUT_KINDS:
        raise InputError(f"input kind must be one of {', '.join(INPUT_KINDS)}")
    fmt = sniff_format(path)
    if fmt == "ros_yaml":
        raise InputError("a ROS map.yaml alone is not a map; upload the map image (and give resolution_m)")
    if fmt in IMAGE_FORMATS:
        if input_kind == "pointcloud":
            raise InputError(f"a {fmt} image is not a point cloud")
        width, height = image_size(path, max_raster_pixels, "map")
        return InputInfo(fmt, input_kind, width=width, height=height)
    if fmt == "npy":
        try:
            shape = tuple(np.load(path, mmap_mode="r", allow_pickle=False).shape)
        except Exception as exc:
            raise InputError(f"not a readable .npy array: {exc}") from exc
        if len(shape) == 2 and (input_kind in ("density", "occupancy") or (input_kind is None and shape[1] > 7)):
            if shape[0] * shape[1] > max_raster_pixels:
                raise LimitExceeded(f"the map has {shape[1]}x{shape[0]} pixels; the limit is {max_raster_pixels:,}")
            return InputInfo(fmt, input_kind, width=shape[1], height=shape[0])
    if fmt not in POINT_FORMATS:
        raise InputError(f"unsupported input format {fmt}")
    if input_kind not in (None, "pointcloud"):
        raise InputError(f"a {fmt} file is a point cloud, not a {input_kind} map")
    from services.io.pointcloud import open_source

    count = open_source(path, format=fmt).count
    points = count if count is not None else _text_lines(path)
    _check_points(points, max_points)
    return InputInfo(fmt, "pointcloud", points=points)
