"""LAS and LAZ point clouds through laspy (LAZ decompressed by lazrs), read in chunks."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import laspy
import numpy as np

from services.errors import InputError
from services.io.formats.base import RawChunk, RawSource, rgb_to_uint8


def open_las(path: Path) -> RawSource:
    try:
        with laspy.open(str(path)) as reader:
            header = reader.header
            count = int(header.point_count)
            bounds = (np.asarray(header.mins, np.float64), np.asarray(header.maxs, np.float64))
            compressed = bool(header.are_points_compressed)
            needed = int(header.offset_to_point_data) + count * int(header.point_format.size)
    except Exception as exc:  # laspy raises LaspyException, ValueError, OSError on bad headers
        raise InputError(f"{path}: malformed LAS/LAZ header: {exc}") from exc
    if not compressed and path.stat().st_size < needed:
        raise InputError(
            f"{path}: truncated LAS: {count} points need {needed} bytes, the file has {path.stat().st_size}"
        )

    def chunks(size: int) -> Iterator[RawChunk]:
        try:
            with laspy.open(str(path)) as reader:
                has_rgb = "red" in reader.header.point_format.dimension_names
                read = 0
                for points in reader.chunk_iterator(size):
                    read += len(points)
                    xyz = np.stack([np.asarray(points.x), np.asarray(points.y), np.asarray(points.z)], axis=1)
                    rgb = None
                    if has_rgb:
                        rgb = rgb_to_uint8(np.stack([points.red, points.green, points.blue], axis=1))
                    yield xyz.astype(np.float64, copy=False), rgb
        except InputError:
            raise
        except Exception as exc:
            raise InputError(f"{path}: malformed or truncated LAS/LAZ point data: {exc}") from exc
        if read < count:
            raise InputError(f"{path}: truncated LAS/LAZ: the header declares {count} points, {read} were read")

    return RawSource("laz" if compressed else "las", count, chunks, bounds=bounds, default_up="z")
