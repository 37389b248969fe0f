"""PLY point clouds (ascii and binary) through plyfile; only the ``vertex`` element is read.

Binary files are memory-mapped by plyfile and read chunk by chunk; ascii files are parsed
whole by plyfile (PLY ascii is a small-file format in practice).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from plyfile import PlyData

from services.errors import InputError
from services.io.formats.base import RawChunk, RawSource, rgb_to_uint8

_COLOURS = (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue"))


def _header_count(path: Path) -> int:
    with open(path, "rb") as fh:
        head = fh.read(65536)
    end = head.find(b"end_header")
    if end < 0:
        raise InputError(f"{path}: PLY header has no end_header line (truncated or not PLY)")
    match = re.search(rb"^element\s+vertex\s+(\d+)\s*$", head[:end], flags=re.MULTILINE)
    if match is None:
        raise InputError(f"{path}: PLY file has no vertex element")
    return int(match.group(1))


def open_ply(path: Path) -> RawSource:
    count = _header_count(path)

    def chunks(size: int) -> Iterator[RawChunk]:
        try:
            ply = PlyData.read(str(path), mmap="r")
            vertex = ply["vertex"].data
        except InputError:
            raise
        except Exception as exc:  # plyfile raises several types for truncated or malformed data
            raise InputError(f"{path}: malformed or truncated PLY: {exc}") from exc
        names = vertex.dtype.names or ()
        if not {"x", "y", "z"} <= set(names):
            raise InputError(f"{path}: PLY vertices have no x, y, z properties (found {list(names)})")
        colour = next((c for c in _COLOURS if set(c) <= set(names)), None)
        for start in range(0, len(vertex), size):
            part = vertex[start : start + size]
            xyz = np.stack([part["x"], part["y"], part["z"]], axis=1).astype(np.float64)
            rgb = None
            if colour is not None:
                rgb = rgb_to_uint8(np.stack([part[c] for c in colour], axis=1))
            yield xyz, rgb

    return RawSource("ply", count, chunks)
