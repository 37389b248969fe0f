"""PCD point clouds (PCL's format, v0.5-0.7): ``DATA ascii``, ``binary`` and ``binary_compressed``.

The header lists FIELDS with their SIZE (bytes), TYPE (I signed, U unsigned, F float) and
COUNT (elements); WIDTH x HEIGHT = POINTS. ``binary`` stores points row by row (read by
memory map, chunk by chunk); ``binary_compressed`` stores two uint32 (compressed and
uncompressed sizes) then an LZF stream of the fields column by column (decoded whole, since
LZF cannot be entered midway: about 2x the point data in memory, decoded at ~15 MB/s).
Colour comes from a packed ``rgb``/``rgba`` field (as PCL packs it: 0x00RRGGBB in 4 bytes) or
separate ``r g b`` fields. VIEWPOINT (the sensor pose) is not applied, as PCL's loader does not.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.errors import InputError
from services.io.formats.base import RawChunk, RawSource, rgb_to_uint8
from services.io.formats.lzf import lzf_decompress
from services.io.formats.text import iter_table

_KINDS = {"I": "i", "U": "u", "F": "f"}
_MAX_HEADER = 65536


@dataclass
class PcdHeader:
    fields: list[str]
    sizes: list[int]
    types: list[str]
    counts: list[int]
    points: int
    data: str
    data_offset: int
    data_line: int  # 1-based line number of the first data line

    def dtype(self) -> np.dtype:
        """Row dtype of the binary layout (one sub-array per field with COUNT > 1)."""
        parts = []
        for i, (name, size, kind, count) in enumerate(
            zip(self.fields, self.sizes, self.types, self.counts, strict=True)
        ):
            unique = name if name not in self.fields[:i] and name != "_" else f"_pad{i}"
            parts.append((unique, np.dtype(f"<{_KINDS[kind]}{size}"), (count,) if count > 1 else ()))
        return np.dtype(parts)


def read_header(path: Path) -> PcdHeader:
    with open(path, "rb") as fh:
        head = fh.read(_MAX_HEADER)
    values: dict[str, list[str]] = {}
    offset = 0
    for raw in head.split(b"\n"):
        offset += len(raw) + 1
        line = raw.decode("ascii", errors="replace").strip()
        if not line or line.startswith("#"):
            continue
        key, *rest = line.split()
        values[key.upper()] = rest
        if key.upper() == "DATA":
            break
    else:
        raise InputError(f"{path}: PCD header has no DATA line (truncated or not PCD)")
    try:
        fields = values["FIELDS"]
        sizes = [int(s) for s in values["SIZE"]]
        types = [t.upper() for t in values["TYPE"]]
        counts = [int(c) for c in values.get("COUNT", ["1"] * len(fields))]
        width, height = int(values["WIDTH"][0]), int(values.get("HEIGHT", ["1"])[0])
        points = int(values["POINTS"][0]) if "POINTS" in values else width * height
        data = values["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as exc:
        raise InputError(f"{path}: malformed PCD header ({exc!r} missing or not a number)") from exc
    if not len(fields) == len(sizes) == len(types) == len(counts):
        raise InputError(f"{path}: PCD header FIELDS, SIZE, TYPE and COUNT have different lengths")
    if any(t not in _KINDS for t in types) or any(s not in (1, 2, 4, 8) for s in sizes):
        raise InputError(f"{path}: PCD header has an unknown TYPE or SIZE ({types}, {sizes})")
    if data not in ("ascii", "binary", "binary_compressed"):
        raise InputError(f"{path}: PCD DATA {data!r} is not ascii, binary or binary_compressed")
    if points < 0:
        raise InputError(f"{path}: PCD header declares a negative point count")
    return PcdHeader(fields, sizes, types, counts, points, data, offset, head[:offset].count(b"\n") + 1)


def _split(records: np.ndarray, header: PcdHeader, path: Path) -> RawChunk:
    names = records.dtype.names or ()
    if not {"x", "y", "z"} <= set(names):
        raise InputError(f"{path}: PCD fields {header.fields} do not include x, y and z")
    xyz = np.stack([records["x"], records["y"], records["z"]], axis=1).astype(np.float64)
    rgb = None
    packed = next((n for n in ("rgb", "rgba") if n in names), None)
    if packed is not None and records[packed].dtype.itemsize == 4:
        value = np.ascontiguousarray(records[packed]).view(np.uint32)
        rgb = np.stack([(value >> 16) & 255, (value >> 8) & 255, value & 255], axis=1).astype(np.uint8)
    elif {"r", "g", "b"} <= set(names):
        rgb = rgb_to_uint8(np.stack([records["r"], records["g"], records["b"]], axis=1))
    return xyz, rgb


def _column_chunks(raw: bytes, header: PcdHeader, size: int) -> Iterator[np.ndarray]:
    """binary_compressed layout (all of field 1, then all of field 2, ...) -> structured rows, chunk by chunk."""
    dtype = header.dtype()
    columns = {}
    offset = 0
    for name in dtype.names or ():
        field = dtype.fields[name][0]
        count = header.points * (field.itemsize // field.base.itemsize)
        columns[name] = np.frombuffer(raw, dtype=field.base, count=count, offset=offset).reshape(
            (header.points, *field.shape)
        )
        offset += field.itemsize * header.points
    for first in range(0, header.points, size):
        records = np.empty(min(size, header.points - first), dtype=dtype)
        for name, column in columns.items():
            records[name] = column[first : first + len(records)]
        yield records


def open_pcd(path: Path) -> RawSource:
    header = read_header(path)
    dtype = header.dtype()
    file_size = path.stat().st_size

    def chunks(size: int) -> Iterator[RawChunk]:
        if header.data == "ascii":
            ncols = sum(header.counts)
            names = list(dtype.names or ())
            read = 0
            with open(path, encoding="ascii", errors="strict") as fh:
                fh.seek(header.data_offset)
                for table in iter_table(fh, ncols, size, header.data_line, path):
                    read += len(table)
                    yield _split(_table_to_records(table, dtype, names), header, path)
            if read != header.points:
                raise InputError(f"{path}: PCD header declares {header.points} points, the ascii data has {read}")
            return
        if header.data == "binary":
            needed = header.data_offset + header.points * dtype.itemsize
            if file_size < needed:
                raise InputError(
                    f"{path}: truncated PCD: {header.points} points need {needed} bytes, the file has {file_size}"
                )
            records = np.memmap(path, dtype=dtype, mode="r", offset=header.data_offset, shape=(header.points,))
            for start in range(0, header.points, size):
                yield _split(np.asarray(records[start : start + size]), header, path)
            return
        with open(path, "rb") as fh:
            fh.seek(header.data_offset)
            sizes = fh.read(8)
            if len(sizes) < 8:
                raise InputError(f"{path}: truncated PCD: the compressed block sizes are missing")
            compressed_size, raw_size = (int(v) for v in np.frombuffer(sizes, dtype="<u4"))
            if raw_size != header.points * dtype.itemsize:
                raise InputError(
                    f"{path}: PCD compressed block decodes to {raw_size} bytes, "
                    f"{header.points} points of {dtype.itemsize} bytes need {header.points * dtype.itemsize}"
                )
            payload = fh.read(compressed_size)
        if len(payload) < compressed_size:
            raise InputError(
                f"{path}: truncated PCD: {compressed_size} compressed bytes declared, {len(payload)} found"
            )
        raw = lzf_decompress(payload, raw_size)
        del payload
        for records in _column_chunks(raw, header, size):
            yield _split(records, header, path)

    return RawSource("pcd", header.points, chunks)


def _table_to_records(table: np.ndarray, dtype: np.dtype, names: list[str]) -> np.ndarray:
    records = np.empty(len(table), dtype=dtype)
    col = 0
    for name in names:
        field = dtype.fields[name][0]
        width = int(np.prod(field.shape)) if field.shape else 1
        values = table[:, col : col + width]
        if name in ("rgb", "rgba") and field.base.kind == "f" and field.base.itemsize == 4:
            # PCL writes a packed float rgb in ascii as its uint32 bit pattern; older writers print the float
            column = values[:, 0]
            integral = bool(np.all((column == np.round(column)) & (column >= 0) & (column < 2**32)))
            bits = column.astype(np.uint32) if integral else column.astype(np.float32).view(np.uint32)
            records[name] = bits.view(np.float32)
        else:
            records[name] = (
                values.reshape((len(table), *field.shape)).astype(field.base) if field.shape else values[:, 0]
            )
        col += width
    return records
