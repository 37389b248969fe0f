"""E57 point clouds through pye57 (libE57Format), every scan, read in chunks.

Each scan's points are put in the file's common frame with the scan pose (rotation and
translation), as pye57's ``read_scan(transform=True)`` does; spherical scans are converted to
cartesian; points flagged invalid are skipped.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pye57
from pye57.utils import convert_spherical_to_cartesian

from services.errors import InputError
from services.io.formats.base import RawChunk, RawSource

_CARTESIAN = ("cartesianX", "cartesianY", "cartesianZ")
_SPHERICAL = ("sphericalRange", "sphericalAzimuth", "sphericalElevation")
_COLOUR = ("colorRed", "colorGreen", "colorBlue")


def _open(path: Path) -> pye57.E57:
    try:
        return pye57.E57(str(path))
    except Exception as exc:  # libE57 raises E57Exception for bad checksums, truncation, bad XML
        raise InputError(f"{path}: malformed or truncated E57: {exc}") from exc


def open_e57(path: Path) -> RawSource:
    e57 = _open(path)
    try:
        count = sum(int(e57.get_header(i).point_count) for i in range(e57.scan_count))
    except Exception as exc:
        raise InputError(f"{path}: malformed E57 scan headers: {exc}") from exc
    finally:
        e57.close()

    def chunks(size: int) -> Iterator[RawChunk]:
        e57 = _open(path)
        try:
            for index in range(e57.scan_count):
                yield from _scan_chunks(e57, index, size)
        except InputError:
            raise
        except Exception as exc:
            raise InputError(f"{path}: malformed or truncated E57 point data: {exc}") from exc
        finally:
            e57.close()

    return RawSource("e57", count, chunks, default_up="z")


def _scan_chunks(e57: pye57.E57, index: int, size: int) -> Iterator[RawChunk]:
    header = e57.get_header(index)
    present = set(header.point_fields)
    if set(_CARTESIAN) <= present:
        coords, invalid = _CARTESIAN, "cartesianInvalidState"
    elif set(_SPHERICAL) <= present:
        coords, invalid = _SPHERICAL, "sphericalInvalidState"
    else:
        raise InputError(f"E57 scan {index} has neither cartesian nor spherical coordinates")
    fields = list(coords)
    has_rgb = set(_COLOUR) <= present
    if has_rgb:
        fields += list(_COLOUR)
    if invalid in present:
        fields.append(invalid)
    capacity = max(1, min(size, int(header.point_count)))
    data, buffers = e57.make_buffers(fields, capacity)
    reader = header.points.reader(buffers)
    rotation = header.rotation_matrix if header.has_pose() else None
    translation = np.asarray(header.translation, np.float64) if header.has_pose() else None
    try:
        while (n := reader.read()) > 0:
            xyz = np.stack([data[c][:n] for c in coords], axis=1).astype(np.float64)
            if coords is _SPHERICAL:
                xyz = convert_spherical_to_cartesian(xyz)
            keep = data[invalid][:n] == 0 if invalid in data else slice(None)
            xyz = xyz[keep]
            if rotation is not None:
                xyz = xyz @ np.asarray(rotation, np.float64).T + translation
            rgb = np.stack([data[c][:n] for c in _COLOUR], axis=1)[keep].astype(np.uint8) if has_rgb else None
            yield xyz, rgb
    finally:
        reader.close()
