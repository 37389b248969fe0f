"""NumPy (``.npy``, ``.npz``) and raw float32 (``.bin``) point clouds.

NPY: an (N, k >= 3) numeric array (columns as named by ``fields``, or by count: 3 = x y z,
4 = x y z intensity, 6 = x y z r g b, 7 = x y z intensity r g b), or a structured array with
fields x, y, z (and red/green/blue or r/g/b); memory-mapped and read chunk by chunk.
NPZ: the array named ``points``, ``xyz``, ``coord`` or ``pos`` (else the first one), with colours
from ``rgb``, ``colors``, ``colours`` or ``color`` when present; loaded whole (zip members cannot
be memory-mapped).

Raw ``.bin``: little-endian float32, ``stride`` values per point, no header. The stride is
``len(fields)`` when ``fields`` is given (e.g. ``("x", "y", "z", "intensity")`` for KITTI
Velodyne files), else 6 (x y z r g b, ScanNet/mmdetection3d demo files) when the size divides
by 24 bytes, else 3 when it divides by 12. A raw file has no magic number, so nothing proves
it is one: only the ``.bin`` suffix or ``format="bin"`` makes MonteScan read a file this way.
"""

from __future__ import annotations

import zipfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from services.errors import InputError
from services.io.formats.base import RawChunk, RawSource, rgb_to_uint8
from services.io.formats.text import column_names, split_columns

_POINT_KEYS = ("points", "xyz", "coord", "coords", "pos", "positions")
_COLOUR_KEYS = ("rgb", "colors", "colours", "color", "colour")


def _table_chunks(table: np.ndarray, names: list[str], size: int) -> Iterator[RawChunk]:
    for start in range(0, len(table), size):
        yield split_columns(np.asarray(table[start : start + size], dtype=np.float64), names)


def _structured_chunks(table: np.ndarray, size: int, path: Path) -> Iterator[RawChunk]:
    names = set(table.dtype.names or ())
    if not {"x", "y", "z"} <= names:
        raise InputError(f"{path}: structured array has no x, y, z fields (found {sorted(names)})")
    colour = next((c for c in (("red", "green", "blue"), ("r", "g", "b")) if set(c) <= names), None)
    for start in range(0, len(table), size):
        part = table[start : start + size]
        xyz = np.stack([part["x"], part["y"], part["z"]], axis=1).astype(np.float64)
        rgb = rgb_to_uint8(np.stack([part[c] for c in colour], axis=1)) if colour else None
        yield xyz, rgb


def _check_table(table: np.ndarray, path: Path) -> None:
    if table.dtype.names is not None:
        return
    if table.ndim != 2 or table.shape[1] < 3:
        raise InputError(f"{path}: array of shape {table.shape} is not a point cloud (N x 3 or more)")
    if table.dtype.kind not in "fiu":
        raise InputError(f"{path}: array of dtype {table.dtype} is not numeric")


def open_npy(path: Path, fields: Sequence[str] | None = None) -> RawSource:
    try:
        table = np.load(path, mmap_mode="r", allow_pickle=False)
    except Exception as exc:  # ValueError for truncation or object arrays, OSError for bad headers
        raise InputError(f"{path}: malformed or truncated NPY: {exc}") from exc
    _check_table(table, path)

    def chunks(size: int) -> Iterator[RawChunk]:
        if table.dtype.names is not None:
            yield from _structured_chunks(table, size, path)
        else:
            yield from _table_chunks(table, column_names(table.shape[1], fields, None, path), size)

    return RawSource("npy", len(table), chunks)


def open_npz(path: Path, fields: Sequence[str] | None = None) -> RawSource:
    try:
        archive = np.load(path, allow_pickle=False)
        keys = list(archive.files)
        if not keys:
            raise InputError(f"{path}: NPZ archive holds no arrays")
        key = next((k for k in _POINT_KEYS if k in keys), keys[0])
        table = archive[key]
        colour_key = next((k for k in _COLOUR_KEYS if k in keys and k != key), None)
        colours = archive[colour_key] if colour_key else None
    except InputError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise InputError(f"{path}: malformed or truncated NPZ: {exc}") from exc
    _check_table(table, path)
    if colours is not None and colours.shape != (len(table), 3):
        raise InputError(
            f"{path}: NPZ colours {colour_key!r} of shape {colours.shape} do not match {len(table)} points"
        )

    def chunks(size: int) -> Iterator[RawChunk]:
        if table.dtype.names is not None:
            yield from _structured_chunks(table, size, path)
            return
        names = column_names(table.shape[1], fields, None, path)
        for start, (xyz, rgb) in zip(range(0, len(table), size), _table_chunks(table, names, size), strict=True):
            if colours is not None:
                rgb = rgb_to_uint8(colours[start : start + size])
            yield xyz, rgb

    return RawSource("npz", len(table), chunks)


def bin_stride(n_bytes: int, fields: Sequence[str] | None) -> int:
    """Values per point of a raw float32 file (see the module docstring)."""
    if fields is not None:
        return len(fields)
    if n_bytes % 24 == 0:
        return 6
    if n_bytes % 12 == 0:
        return 3
    raise InputError(
        f"raw float32 file of {n_bytes} bytes divides into neither 6 nor 3 values per point; "
        "give its fields explicitly (e.g. fields=('x', 'y', 'z', 'intensity'))"
    )


def open_bin(path: Path, fields: Sequence[str] | None = None) -> RawSource:
    n_bytes = path.stat().st_size
    stride = bin_stride(n_bytes, fields)
    if n_bytes % (4 * stride):
        raise InputError(f"{path}: {n_bytes} bytes is not a whole number of {stride}-float32 points (truncated?)")
    names = column_names(stride, fields, None, path)
    table = np.memmap(path, dtype="<f4", mode="r", shape=(n_bytes // (4 * stride), stride)) if n_bytes else None

    def chunks(size: int) -> Iterator[RawChunk]:
        if table is not None:
            yield from _table_chunks(table, names, size)

    return RawSource("bin", n_bytes // (4 * stride), chunks)
