"""What every point-cloud format reader returns: a header view and a chunk iterator."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

#: One chunk as read from a file: xyz (n, 3) float64 in file units and frame, rgb (n, 3) uint8 or None.
RawChunk = tuple[np.ndarray, np.ndarray | None]


@dataclass
class RawSource:
    """A point-cloud file opened by a format reader.

    ``count`` is the point count the header declares (None where the format has no header, as
    text), ``bounds`` the (min (3,), max (3,)) box the header declares (LAS only), ``chunks(n)``
    yields the points in chunks of at most ``n``.
    """

    format: str
    count: int | None
    chunks: Callable[[int], Iterator[RawChunk]]
    bounds: tuple[np.ndarray, np.ndarray] | None = None
    default_up: str | None = None


def rgb_to_uint8(values: np.ndarray) -> np.ndarray:
    """Colour columns (n, 3) of any numeric type -> uint8: 0-1 floats scaled, 16-bit shifted, others clipped."""
    values = np.asarray(values)
    if values.size == 0:
        return np.zeros((len(values), 3), np.uint8)
    finite = values[np.isfinite(values)] if values.dtype.kind == "f" else values
    top = float(finite.max()) if finite.size else 0.0
    if values.dtype.kind == "f" and top <= 1.0:
        values = values * 255.0
    elif top > 255:
        values = values / 257.0
    return np.clip(np.nan_to_num(values, nan=0.0), 0, 255).astype(np.uint8)
