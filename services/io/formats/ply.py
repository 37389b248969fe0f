"""PLY point clouds (ascii and binary) through plyfile; only the ``vertex`` element is read.

Binary files are memory-mapped by plyfile and read chunk by chunk. Ascii files whose first
element is the vertices (with scalar properties) are streamed row by row; other ascii files are
parsed whole by plyfile.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from itertools import islice
from pathlib import Path

import numpy as np
from plyfile import PlyData

from services.errors import InputError
from services.io.formats.base import RawChunk, RawSource, rgb_to_uint8
from services.io.formats.text import iter_table

_COLOURS = (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue"))


@dataclass
class _Header:
    format: str
    count: int
    vertex_first: bool
    properties: list[str]  # scalar vertex properties in order; empty when one is a list
    body_offset: int
    body_line: int  # 1-based line number of the first body line


def _header(path: Path) -> _Header:
    with open(path, "rb") as fh:
        head = fh.read(65536)
    end = head.find(b"end_header")
    if end < 0:
        raise InputError(f"{path}: PLY header has no end_header line (truncated or not PLY)")
    body = head.find(b"\n", end) + 1
    lines = [ln.split() for ln in head[:end].decode("ascii", errors="replace").splitlines()]
    fmt = next((ln[1] for ln in lines if len(ln) >= 2 and ln[0] == "format"), "")
    elements = [(i, ln[1], ln[2]) for i, ln in enumerate(lines) if len(ln) >= 3 and ln[0] == "element"]
    vertex = next((e for e in elements if e[1] == "vertex"), None)
    if vertex is None:
        raise InputError(f"{path}: PLY file has no vertex element")
    try:
        count = int(vertex[2])
    except ValueError as exc:
        raise InputError(f"{path}: PLY vertex count {vertex[2]!r} is not a number") from exc
    properties = []
    for ln in lines[vertex[0] + 1 :]:
        if ln and ln[0] == "element":
            break
        if ln and ln[0] == "property":
            if len(ln) < 3 or ln[1] == "list":
                properties = []
                break
            properties.append(ln[-1])
    return _Header(fmt, count, elements[0][1] == "vertex", properties, body, head[:body].count(b"\n") + 1)


def _ascii_chunks(path: Path, header: _Header, size: int) -> Iterator[RawChunk]:
    """Stream the vertex rows of an ascii PLY whose first element is the vertices (no plyfile pass)."""
    names = header.properties
    xyz_idx = [names.index(c) for c in "xyz"]
    colour = next((c for c in _COLOURS if set(c) <= set(names)), None)
    read = 0
    with open(path, encoding="ascii", errors="strict") as fh:
        fh.seek(header.body_offset)
        for table in iter_table(islice(fh, header.count), len(names), size, header.body_line, path):  # type: ignore[arg-type]
            read += len(table)
            rgb = rgb_to_uint8(table[:, [names.index(c) for c in colour]]) if colour else None
            yield table[:, xyz_idx], rgb
    if read != header.count:
        raise InputError(f"{path}: truncated PLY: the header declares {header.count} vertices, {read} were read")


def open_ply(path: Path) -> RawSource:
    header = _header(path)
    count = header.count
    streamable = header.format == "ascii" and header.vertex_first and {"x", "y", "z"} <= set(header.properties)

    def chunks(size: int) -> Iterator[RawChunk]:
        if streamable:
            yield from _ascii_chunks(path, header, size)
            return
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
