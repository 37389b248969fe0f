"""Top-view density maps of point clouds (MonteFloor's input image), with their pixel <-> metre map.

Pixel value = number of points falling in the pixel, normalised to [0, 1] (MonteFloor Sec. 4.1;
the recipe of Structured3D-based floor-plan work). Unlike that recipe, which pads x and y
independently and stretches the scene to a square, the map here keeps one scale on both axes so
that every pixel maps back to metres exactly through its :class:`PixelTransform`.

Two framings:

- ``size=256``: the scene's xy bounds, padded by ``margin`` (a fraction of the longer side on each
  side), fitted into a ``size x size`` frame and centred (the paper's evaluation frame);
- ``resolution_m=0.05``: fixed metres per pixel, the frame grows with the floor (padded by
  ``margin`` of the longer side, at least ``min_margin_px`` pixels), up to ``max_side`` pixels.

Or render into a given ``transform`` (points outside it are dropped and counted).

Points may be an (N, 2|3) array or a re-iterable source of such chunks (a list of arrays, or a
callable returning a fresh iterator); they are binned chunk by chunk with ``np.bincount`` so memory
stays bounded whatever N. A one-shot iterator works when ``bounds`` or ``transform`` is given.

Optionally (``z_bin_m``) a pixel counts its distinct occupied height bins instead of its points,
like the Structured3D recipe's quantisation: walls are bright and the floor under a station is not.

Normalisation: the paper divides by the maximum count. A few outlier-dense pixels (under a
scanner station, a registration seam) would then dim the whole map, so by default counts are
divided by the 99.5th percentile of the non-empty pixels and clipped at 1 (``percentile=None``
divides by the maximum, as the paper).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from services.errors import InputError, LimitExceeded
from services.floorplan.transform import PixelTransform

DEFAULT_MARGIN = 0.1
DEFAULT_PERCENTILE = 99.5
MAX_SIDE = 4096
MIN_EXTENT_M = 0.1
CHUNK = 1_000_000
MAX_OCCUPANCY_CELLS = 1 << 28  # booleans: 256 MiB

PointSource = np.ndarray | Iterable[np.ndarray] | Callable[[], Iterator[np.ndarray]]
Bounds = tuple[float, float, float, float]


@dataclass
class DensityMap:
    """A normalised top-view density map.

    ``image``: (H, W) float32 in [0, 1], row 0 at the top (largest y); ``counts``: (H, W) int64
    points per pixel; ``transform``: pixel <-> metre map; ``points``: points binned; ``dropped``:
    non-finite points, points outside the frame or outside ``z_range``.
    """

    image: np.ndarray
    transform: PixelTransform
    counts: np.ndarray
    points: int
    dropped: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.image.shape  # type: ignore[return-value]


def fit_transform(
    bounds_xy: Bounds,
    *,
    size: int | None = None,
    resolution_m: float | None = None,
    margin: float = DEFAULT_MARGIN,
    min_margin_px: int = 2,
    max_side: int = MAX_SIDE,
) -> PixelTransform:
    """The pixel frame showing ``bounds_xy`` = (xmin, ymin, xmax, ymax) metres, centred, square pixels.

    Exactly one of ``size`` (square frame, pixels per side) or ``resolution_m`` (metres per pixel).
    Raises LimitExceeded when the frame would exceed ``max_side`` pixels on a side.
    """
    if (size is None) == (resolution_m is None):
        raise InputError("give exactly one of size or resolution_m")
    if not 0 <= margin < 1:
        raise InputError(f"margin must be a fraction in [0, 1), got {margin}")
    xmin, ymin, xmax, ymax = (float(b) for b in bounds_xy)
    if not all(math.isfinite(b) for b in (xmin, ymin, xmax, ymax)) or xmax < xmin or ymax < ymin:
        raise InputError(f"invalid bounds {bounds_xy}")
    extent = max(xmax - xmin, ymax - ymin, MIN_EXTENT_M)
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    if size is not None:
        size = int(size)
        if size < 2:
            raise InputError(f"size must be at least 2 pixels, got {size}")
        if size > max_side:
            raise LimitExceeded(f"density map size {size} exceeds the limit of {max_side} pixels per side")
        mpp = extent * (1 + 2 * margin) / (size - 1)
        width = height = size
    else:
        mpp = float(resolution_m)  # type: ignore[arg-type]
        if not math.isfinite(mpp) or mpp <= 0:
            raise InputError(f"resolution_m must be positive, got {resolution_m}")
        pad = max(margin * extent, min_margin_px * mpp)
        width = int(math.ceil((xmax - xmin + 2 * pad) / mpp)) + 1
        height = int(math.ceil((ymax - ymin + 2 * pad) / mpp)) + 1
        if max(width, height) > max_side:
            raise LimitExceeded(
                f"density map of {width}x{height} pixels at {mpp} m/px exceeds the limit of {max_side} "
                f"pixels per side (scene {xmax - xmin:.1f} x {ymax - ymin:.1f} m); use a coarser resolution"
            )
    # pixel centres at integers: the frame's centre (W-1)/2, (H-1)/2 sits on the bounds' centre
    return PixelTransform(
        origin_x=cx - (width - 1) / 2 * mpp,
        origin_y=cy + (height - 1) / 2 * mpp,
        metres_per_pixel=mpp,
        width=width,
        height=height,
    )


def density_map(
    points: PointSource,
    *,
    size: int | None = None,
    resolution_m: float | None = None,
    transform: PixelTransform | None = None,
    bounds: Bounds | None = None,
    margin: float = DEFAULT_MARGIN,
    max_side: int = MAX_SIDE,
    z_range: tuple[float, float] | None = None,
    percentile: float | None = DEFAULT_PERCENTILE,
    z_bin_m: float | None = None,
) -> DensityMap:
    """Bin ``points`` (metres; (N, 2|3) or chunks of them) into a normalised top-view density map.

    Framing: ``transform`` as given, else ``fit_transform(bounds, size=..|resolution_m=..)`` where
    ``bounds`` default to the xy bounds of the (finite, within ``z_range``) points, found in a first
    pass. ``percentile``: normaliser (see module docstring); None divides by the maximum.
    ``z_bin_m``: count, per pixel, the distinct occupied height bins of this size instead of the
    points (the vertical extent, as the Structured3D recipe's z quantisation; walls bright whatever
    the sampling density); needs (N, 3) points and ``z_range`` or a re-iterable source.
    """
    if transform is None:
        if size is None and resolution_m is None:
            raise InputError("give size, resolution_m or transform")
        if bounds is None:
            bounds = points_bounds(points, z_range=z_range)
        transform = fit_transform(bounds, size=size, resolution_m=resolution_m, margin=margin, max_side=max_side)
    elif size is not None or resolution_m is not None:
        raise InputError("give either a transform or a size/resolution_m, not both")
    if max(transform.width, transform.height) > max_side:
        raise LimitExceeded(
            f"density map of {transform.width}x{transform.height} exceeds the limit of {max_side} pixels per side"
        )
    width, height = transform.width, transform.height
    if z_bin_m is not None:
        return _occupancy_map(points, transform, z_range, percentile, float(z_bin_m))
    bins = width * height + 1  # the last bin collects dropped points
    counts = np.zeros(bins, dtype=np.int64)
    total = 0
    pending: list[np.ndarray] = []  # pixel indices buffered until a bincount pays for its O(W * H) pass
    buffered = 0
    for chunk in _chunks(points):
        total += len(chunk)
        pending.append(_flat_pixels(chunk, transform, z_range))
        buffered += len(chunk)
        if buffered >= bins:
            counts += np.bincount(np.concatenate(pending), minlength=bins)
            pending, buffered = [], 0
    if pending:
        counts += np.bincount(np.concatenate(pending), minlength=bins)
    binned = total - int(counts[-1])
    counts = counts[:-1]
    if total == 0:
        raise InputError("the point cloud is empty")
    counts = counts.reshape(height, width)
    return DensityMap(normalise(counts, percentile), transform, counts, binned, total - binned)


def _flat_pixels(chunk: np.ndarray, transform: PixelTransform, z_range) -> np.ndarray:
    """(n,) int64 row-major pixel index of each point; W * H for dropped points (outside, non-finite)."""
    width, height = transform.width, transform.height
    inv = 1.0 / transform.metres_per_pixel
    # u = (x - origin_x) / mpp, v = (origin_y - y) / mpp; pixel = floor(. + 0.5) (centres at integers)
    u = chunk[:, 0].astype(np.float64)
    u -= transform.origin_x
    u *= inv
    u += 0.5
    v = chunk[:, 1].astype(np.float64)
    v -= transform.origin_y
    v *= -inv
    v += 0.5
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)  # False for NaN and inf too
    if z_range is not None:
        inside &= _in_z_range(chunk, z_range)
    with np.errstate(invalid="ignore"):  # NaN/inf casts land in the dropped bin below
        flat = v.astype(np.int64)
        flat *= width
        flat += u.astype(np.int64)
    flat[~inside] = width * height
    return flat


def _occupancy_map(points, transform: PixelTransform, z_range, percentile, z_bin: float) -> DensityMap:
    """Per pixel, the number of distinct occupied height bins (a boolean (H * W * nz) grid)."""
    if not math.isfinite(z_bin) or z_bin <= 0:
        raise InputError(f"z_bin_m must be positive, got {z_bin}")
    if z_range is None:
        if _one_shot(points):
            raise InputError("z_bin_m on a one-shot iterator needs z_range")
        z_range = _z_bounds(points)
    nz = int(math.floor((z_range[1] - z_range[0]) / z_bin)) + 1
    pixels = transform.width * transform.height
    if pixels * nz > MAX_OCCUPANCY_CELLS:
        raise LimitExceeded(
            f"occupancy grid of {pixels} pixels x {nz} height bins exceeds {MAX_OCCUPANCY_CELLS} cells; "
            "use a larger z_bin_m, a narrower z_range or a coarser map"
        )
    occupied = np.zeros(pixels * nz + 1, dtype=bool)
    total = binned = 0
    for chunk in _chunks(points):
        if chunk.shape[1] < 3:
            raise InputError("z_bin_m needs (N, 3) points")
        total += len(chunk)
        flat = _flat_pixels(chunk, transform, z_range)
        dropped = flat == pixels
        binned += len(flat) - int(np.count_nonzero(dropped))
        with np.errstate(invalid="ignore"):  # non-finite z belong to dropped points
            zi = ((chunk[:, 2] - z_range[0]) * (1.0 / z_bin)).astype(np.int64)
        np.clip(zi, 0, nz - 1, out=zi)
        flat *= nz
        flat += zi
        flat[dropped] = pixels * nz
        occupied[flat] = True
    if total == 0:
        raise InputError("the point cloud is empty")
    counts = occupied[:-1].reshape(pixels, nz).sum(axis=1).reshape(transform.height, transform.width)
    return DensityMap(normalise(counts, percentile), transform, counts.astype(np.int64), binned, total - binned)


def _z_bounds(points: PointSource) -> tuple[float, float]:
    lo, hi = np.inf, -np.inf
    for chunk in _chunks(points):
        if chunk.shape[1] < 3:
            raise InputError("z_bin_m needs (N, 3) points")
        z = chunk[:, 2]
        z = z[np.isfinite(z)]
        if z.size:
            lo, hi = min(lo, float(z.min())), max(hi, float(z.max()))
    if not math.isfinite(lo):
        raise InputError("the point cloud has no finite heights")
    return lo, hi


def sampling_rate(counts: np.ndarray) -> float:
    """Points per occupied pixel of a map's ``counts`` (H, W), as a Poisson rate lambda: the one whose share
    of single-point pixels among the occupied ones, lambda / (e^lambda - 1), is the map's. Robust to the dense
    pixels under a scanner station, unlike the mean; ``inf`` when no pixel holds a single point, 0 when none is
    occupied."""
    occupied = counts[counts > 0]
    if occupied.size == 0:
        return 0.0
    single = float(np.mean(occupied == 1))
    if single <= 0.0:
        return math.inf
    if single >= 1.0:
        return 1e-3
    lo, hi = 1e-3, 50.0
    for _ in range(60):  # lambda / (e^lambda - 1) falls monotonically from 1 at 0
        mid = 0.5 * (lo + hi)
        if mid / math.expm1(mid) > single:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def normalise(counts: np.ndarray, percentile: float | None = DEFAULT_PERCENTILE) -> np.ndarray:
    """Counts (H, W) -> float32 in [0, 1]: divided by the maximum or by a percentile of non-empty pixels, clipped."""
    nonzero = counts[counts > 0]
    if nonzero.size == 0:
        return np.zeros(counts.shape, dtype=np.float32)
    scale = float(nonzero.max()) if percentile is None else float(np.percentile(nonzero, percentile))
    return np.clip(counts.astype(np.float32) / max(scale, 1.0), 0.0, 1.0)


def points_bounds(points: PointSource, *, z_range: tuple[float, float] | None = None) -> Bounds:
    """(xmin, ymin, xmax, ymax) of the finite points (within ``z_range``), one pass over the chunks."""
    if _one_shot(points):
        raise InputError("a one-shot iterator of chunks cannot be read twice: give bounds or a transform")
    lo = np.array([np.inf, np.inf])
    hi = -lo
    for chunk in _chunks(points):
        for axis in (0, 1):
            values = chunk[:, axis]
            if z_range is not None:
                values = values[_in_z_range(chunk, z_range)]
            if values.size == 0:
                continue
            vmin, vmax = values.min(), values.max()
            if not (np.isfinite(vmin) and np.isfinite(vmax)):
                values = values[np.isfinite(values)]
                if values.size == 0:
                    continue
                vmin, vmax = values.min(), values.max()
            lo[axis] = min(lo[axis], float(vmin))
            hi[axis] = max(hi[axis], float(vmax))
    if not np.all(np.isfinite(lo)):
        raise InputError("the point cloud has no finite points to frame")
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _one_shot(points: PointSource) -> bool:
    return not isinstance(points, np.ndarray) and not callable(points) and iter(points) is points  # type: ignore[arg-type]


def _chunks(points: PointSource) -> Iterator[np.ndarray]:
    """Yield (n, 2|3) arrays of at most CHUNK rows from any accepted source."""
    if isinstance(points, np.ndarray):
        source: Iterable[np.ndarray] = (points,)
    elif callable(points):
        source = points()
    else:
        source = points
    for array in source:
        array = np.asarray(array)
        if array.ndim != 2 or array.shape[1] < 2:
            raise InputError(f"points must be an (N, 2) or (N, 3) array, got shape {array.shape}")
        for start in range(0, len(array), CHUNK):
            yield array[start : start + CHUNK]


def _in_z_range(chunk: np.ndarray, z_range: tuple[float, float]) -> np.ndarray:
    """(n,) bool: the chunk's points with z_range[0] <= z <= z_range[1]."""
    if chunk.shape[1] < 3:
        raise InputError("z_range needs (N, 3) points")
    z = chunk[:, 2]
    return (z >= z_range[0]) & (z <= z_range[1])
