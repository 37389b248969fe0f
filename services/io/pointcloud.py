"""Reading point clouds of any supported format as float32 metres, z up, in bounded memory.

Formats (detected from content by ``services.io.sniff``, not the suffix): PLY, LAS/LAZ, E57,
PCD (ascii, binary, binary_compressed), XYZ/PTS/TXT, NPY/NPZ and raw float32 ``.bin``
(see ``services.io.formats.*`` for each format's rules).

Every reader yields chunks; ``iter_points`` streams them after three steps:
1. non-finite points are dropped (counted, and reported with a ``NonFinitePointsWarning``);
2. coordinates are scaled from ``units`` (m, cm, mm, ft, in) to metres;
3. the cloud is rotated so that ``up_axis`` (x, y, z, -x, -y, -z) becomes +z (a proper
   rotation, handedness kept). With ``up_axis=None`` the up axis is detected first, from a
   bounded sample read in a first pass (``detect_up_axis``), so the file is read twice: give
   ``up_axis`` to read once.

Georeferenced coordinates (more than 10 km from the origin) are shifted by a round offset
(``large_coordinate_offset``, reported in ``ScanStats.offset`` and ``PointCloud.offset``) so that
float32 keeps millimetres.

Limits, all explicit: more than ``max_points`` points (the header count is checked before
reading), an extent above ``max_extent_m`` on any axis -> LimitExceeded; no points, only
non-finite points, all points in one plane (less than ``min_height_m`` of height), a file
that is truncated or lies about its format -> InputError.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.errors import InputError, LimitExceeded
from services.floorplan.levels import find_slabs
from services.io.formats.arrays import open_bin, open_npy, open_npz
from services.io.formats.base import RawSource
from services.io.formats.e57 import open_e57
from services.io.formats.las import open_las
from services.io.formats.pcd import open_pcd
from services.io.formats.ply import open_ply
from services.io.formats.text import open_text
from services.io.sniff import POINT_FORMATS, sniff_format

log = logging.getLogger(__name__)

UNITS_TO_METRES = {"m": 1.0, "cm": 0.01, "mm": 0.001, "ft": 0.3048, "in": 0.0254}
UP_AXES = ("x", "y", "z", "-x", "-y", "-z")
DEFAULT_CHUNK_SIZE = 1_000_000
DEFAULT_MAX_POINTS = 100_000_000  # Settings.max_points; entry points pass the configured value
DEFAULT_MAX_EXTENT_M = 10_000.0
DEFAULT_MIN_HEIGHT_M = 0.1
SAMPLE_SIZE = 400_000
LARGE_COORDINATE_M = 10_000.0
WALLS_ONLY_PEAK_MASS = 0.03
# Another axis must score this many times the default's to be taken as up: a small apartment's long
# exterior wall can out-score its floor (a 3-room row scored 1.25x), while a truly y-up scan scores >= 2.4x.
DEFAULT_AXIS_MARGIN = 1.5


class NonFinitePointsWarning(UserWarning):
    """Some points had NaN or infinite coordinates and were dropped."""


@dataclass
class PointCloud:
    """A point cloud in memory: ``xyz`` (N, 3) float32 metres z up, ``rgb`` (N, 3) uint8 or None.

    ``offset`` (3,) metres, z up: subtracted from every point (non-zero only for georeferenced
    coordinates, see ``large_coordinate_offset``); the file's coordinates are ``xyz + offset``.
    """

    xyz: np.ndarray
    rgb: np.ndarray | None = None
    up_axis: str = "z"
    format: str = ""
    n_nonfinite: int = 0
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __len__(self) -> int:
        return len(self.xyz)

    def __array__(self, dtype: np.dtype | None = None, copy: bool | None = None) -> np.ndarray:
        """``np.asarray(cloud)`` is ``cloud.xyz`` (N, 3)."""
        return self.xyz.astype(dtype) if dtype is not None else self.xyz


@dataclass(frozen=True)
class ScanStats:
    """First-pass statistics of a file: counts, bounds in metres z up, and the up axis used.

    ``n_points``: finite points; ``n_nonfinite``: dropped points; ``bounds_min``/``bounds_max``
    (3,) metres; ``up_axis``: the file axis turned to +z; ``up_axis_detected``: whether it was
    detected (else given); ``sample``: up to ``SAMPLE_SIZE`` evenly strided points (M, 3) float32;
    ``offset`` (3,): subtracted from all points and bounds (see ``large_coordinate_offset``).
    """

    format: str
    n_points: int
    n_nonfinite: int
    bounds_min: np.ndarray
    bounds_max: np.ndarray
    up_axis: str
    up_axis_detected: bool
    sample: np.ndarray
    offset: np.ndarray

    @property
    def extent(self) -> np.ndarray:
        return self.bounds_max - self.bounds_min


def up_axis_rotation(up_axis: str) -> np.ndarray:
    """Rotation (3, 3), det +1, taking the file axis ``up_axis`` to +z: ``out = xyz @ R.T``.

    The new x is the first remaining file axis (positive), the new y completes a right-handed
    frame; e.g. ``y`` up (phone and OpenGL exports) maps (x, y, z) -> (x, -z, y).
    """
    if up_axis not in UP_AXES and up_axis.lstrip("+") not in UP_AXES:
        raise InputError(f"unknown up axis {up_axis!r} (one of {', '.join(UP_AXES)})")
    up_axis = up_axis.lstrip("+")
    axis = "xyz".index(up_axis[-1])
    up = np.zeros(3)
    up[axis] = -1.0 if up_axis.startswith("-") else 1.0
    first = np.zeros(3)
    first[min(i for i in range(3) if i != axis)] = 1.0
    return np.stack([first, np.cross(up, first), up])


def _scale(units: str) -> float:
    if units not in UNITS_TO_METRES:
        raise InputError(f"unknown units {units!r} (one of {', '.join(UNITS_TO_METRES)})")
    return UNITS_TO_METRES[units]


def open_source(path: str | Path, *, format: str | None = None, fields: Sequence[str] | None = None) -> RawSource:
    """Open a point-cloud file with the reader its content calls for (``format`` forces one)."""
    path = Path(path)
    fmt = format or sniff_format(path)
    if fmt not in POINT_FORMATS:
        raise InputError(f"{path}: a {fmt} file is not a point cloud")
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    if fmt == "ply":
        return open_ply(path)
    if fmt in ("las", "laz"):
        return open_las(path)
    if fmt == "e57":
        return open_e57(path)
    if fmt == "pcd":
        return open_pcd(path)
    if fmt == "npy":
        return open_npy(path, fields)
    if fmt == "npz":
        return open_npz(path, fields)
    if fmt == "bin":
        return open_bin(path, fields)
    return open_text(path, fields)


class _Stream:
    """Chunks of one file, validated: finite, scaled to metres, rotated, within the limits."""

    def __init__(
        self, source: RawSource, path: Path, *, scale: float, rotation: np.ndarray, max_points: int, max_extent_m: float
    ) -> None:
        self.source, self.path, self.scale, self.rotation = source, path, scale, rotation
        self.max_points, self.max_extent_m = max_points, max_extent_m
        if source.count is not None and source.count > max_points:
            raise LimitExceeded(f"{path}: {source.count:,} points exceed the limit of {max_points:,}")
        self.n_read = 0
        self.n_nonfinite = 0
        self.offset: np.ndarray | None = None
        self.lo = np.full(3, np.inf)
        self.hi = np.full(3, -np.inf)

    def chunks(self, chunk_size: int, with_rgb: bool) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
        if chunk_size < 1:
            raise InputError("chunk_size must be at least 1")
        for xyz, rgb in self.source.chunks(chunk_size):
            self.n_read += len(xyz)
            if self.n_read > self.max_points:
                raise LimitExceeded(f"{self.path}: more than {self.max_points:,} points (the limit)")
            finite = np.isfinite(xyz).all(axis=1)
            if not finite.all():
                self.n_nonfinite += int((~finite).sum())
                xyz = xyz[finite]
                rgb = rgb[finite] if rgb is not None else None
            if len(xyz) == 0:
                continue
            metres = xyz @ (self.rotation.T * self.scale)
            if self.offset is None:
                self.offset = large_coordinate_offset(metres[0])
            out = (metres - self.offset).astype(np.float32)
            self.lo = np.minimum(self.lo, out.min(axis=0))
            self.hi = np.maximum(self.hi, out.max(axis=0))
            if (extent := float((self.hi - self.lo).max())) > self.max_extent_m:
                raise LimitExceeded(
                    f"{self.path}: the points span {extent:,.0f} m, more than the limit of {self.max_extent_m:,.0f} m "
                    "(wrong units, or stray points far away?)"
                )
            yield out, (rgb if with_rgb else None)
        self.finish()

    def finish(self) -> None:
        if self.n_read == 0:
            raise InputError(f"{self.path}: the file holds no points")
        if self.n_nonfinite == self.n_read:
            raise InputError(f"{self.path}: all {self.n_read:,} points have NaN or infinite coordinates")
        if self.n_nonfinite:
            message = f"{self.path}: dropped {self.n_nonfinite:,} of {self.n_read:,} points with NaN/inf coordinates"
            log.warning(message)
            warnings.warn(message, NonFinitePointsWarning, stacklevel=4)


def large_coordinate_offset(first_point: np.ndarray) -> np.ndarray:
    """The offset (3,) metres subtracted from every point: on each axis where the first point lies
    more than ``LARGE_COORDINATE_M`` from the origin (georeferenced scans: UTM eastings and
    northings), where float32 would lose centimetres, that coordinate rounded to 100 m; else 0."""
    first_point = np.asarray(first_point, np.float64)
    return np.where(np.abs(first_point) > LARGE_COORDINATE_M, np.round(first_point / 100.0) * 100.0, 0.0)


def _planar_error(path: Path, detail: str) -> InputError:
    return InputError(f"{path}: the points lie in a single plane ({detail}); no floor, ceiling or walls can be found")


def check_not_planar(xyz: np.ndarray, path: Path, min_height_m: float = DEFAULT_MIN_HEIGHT_M) -> None:
    """InputError when the points' thinnest direction (PCA) spans less than ``min_height_m``."""
    if len(xyz) < 4:
        raise _planar_error(path, f"only {len(xyz)} points")
    centred = xyz.astype(np.float64) - xyz.mean(axis=0)
    _, _, vt = np.linalg.svd(centred[:: max(1, len(centred) // 100_000)], full_matrices=False)
    along = centred @ vt[-1]
    thickness = float(np.percentile(along, 99.5) - np.percentile(along, 0.5))
    if thickness < min_height_m:
        raise _planar_error(path, f"{thickness:.3f} m thick")


#: Below this share of the points between floor and ceiling in the lower half, a scan is upside down.
UPSIDE_DOWN_LOWER_SHARE = 0.3


def detect_up_axis(xyz: np.ndarray, default: str = "z") -> str:
    """The file axis pointing up, from points (M, 3) in metres in the file's frame.

    The up axis is the one whose histogram has the strongest slab (the floor, or the ceiling:
    each spans the whole footprint, a wall only its length), per square root of the axis's
    extent (rooms are lower than they are wide); the strongest slab, not the two strongest,
    so that scans without a ceiling (meshes, phone scans) are not penalised. ``default`` wins
    unless another axis scores ``DEFAULT_AXIS_MARGIN`` times as much. A scan of walls alone (no
    floor or ceiling slab) has no slab across its shortest axis, which is then up. The sign puts
    the floor down: between the lowest and the highest strong slab (floor and ceiling), furniture
    makes the lower half denser, but door openings thin it out again (40 simulated scans of four
    presets gave 0.44-0.61 in the lower half), so the sign is negative only when the upper half
    is much denser (lower share < ``UPSIDE_DOWN_LOWER_SHARE``).
    With one slab only (no ceiling scanned) it is the floor.
    """
    xyz = np.asarray(xyz, np.float64)
    scores, peak_mass, extents = np.zeros(3), np.zeros(3), np.zeros(3)
    pairs: list[tuple[float, float] | None] = []
    for a in range(3):
        values = xyz[:, a]
        extents[a] = float(np.percentile(values, 99.5) - np.percentile(values, 0.5))
        slabs = sorted(find_slabs(values, relative_mass=0.0), key=lambda s: -s.mass)
        peak_mass[a] = sum(s.mass for s in slabs[:2])
        scores[a] = (slabs[0].mass if slabs else 0.0) / np.sqrt(max(extents[a], 0.1))
        strong = [s.z for s in slabs if s.mass >= 0.3 * slabs[0].mass] if slabs else []
        pairs.append((min(strong), max(strong)) if strong else None)
    lowest = int(np.argmin(extents))
    if peak_mass[lowest] < WALLS_ONLY_PEAK_MASS:  # walls only: no slab across the shortest axis
        return "xyz"[lowest]
    best = int(np.argmax(scores))
    default_axis = "xyz".index(default.lstrip("+-"))
    if scores[default_axis] >= scores[best] / DEFAULT_AXIS_MARGIN:
        best = default_axis
    pair, values = pairs[best], xyz[:, best]
    if pair is None:
        return "xyz"[best]
    lo, hi = pair
    if hi - lo < 1.0:  # one slab only (a floor without a scanned ceiling): it is nearer the bottom
        bottom, top = np.percentile(values, [0.5, 99.5])
        return "-" + "xyz"[best] if top - hi < lo - bottom else "xyz"[best]
    inner = values[(values > lo + 0.15) & (values < hi - 0.15)]
    if inner.size and float(np.mean(inner < (lo + hi) / 2)) < UPSIDE_DOWN_LOWER_SHARE:
        return "-" + "xyz"[best]
    return "xyz"[best]


class _Sampler:
    """An evenly strided sample of a stream, at most ``cap`` points (stride doubles when full)."""

    def __init__(self, cap: int = SAMPLE_SIZE) -> None:
        self.cap, self.stride, self.seen = cap, 1, 0
        self.parts: list[np.ndarray] = []
        self.size = 0

    def add(self, xyz: np.ndarray) -> None:
        start = (-self.seen) % self.stride
        self.seen += len(xyz)
        part = xyz[start :: self.stride].copy()  # a copy: a view would keep the whole chunk alive
        self.parts.append(part)
        self.size += len(part)
        if self.size > self.cap:
            whole = np.concatenate(self.parts)
            while len(whole) > self.cap:
                whole, self.stride = whole[::2].copy(), self.stride * 2
            self.parts, self.size = [whole], len(whole)

    def array(self) -> np.ndarray:
        return np.concatenate(self.parts) if self.parts else np.zeros((0, 3), np.float32)


def scan_stats(
    path: str | Path,
    *,
    up_axis: str | None = None,
    units: str = "m",
    fields: Sequence[str] | None = None,
    format: str | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    max_points: int = DEFAULT_MAX_POINTS,
    max_extent_m: float = DEFAULT_MAX_EXTENT_M,
    min_height_m: float = DEFAULT_MIN_HEIGHT_M,
) -> ScanStats:
    """One pass over a file: counts, bounds (metres, z up), up axis (detected when None), a sample."""
    path = Path(path)
    if up_axis is not None:
        up_axis_rotation(up_axis)  # reject a bad option before reading the file
    source = open_source(path, format=format, fields=fields)
    stream = _Stream(
        source, path, scale=_scale(units), rotation=np.eye(3), max_points=max_points, max_extent_m=max_extent_m
    )
    sampler = _Sampler()
    for xyz, _ in stream.chunks(chunk_size, with_rgb=False):
        sampler.add(xyz)
    sample = sampler.array()
    check_not_planar(sample, path, min_height_m)
    detected = up_axis is None
    axis = detect_up_axis(sample, source.default_up or "z") if up_axis is None else up_axis
    rotation = up_axis_rotation(axis)
    ends = np.stack([stream.lo, stream.hi]).astype(np.float64) @ rotation.T  # a signed permutation: boxes stay boxes
    return ScanStats(
        format=source.format,
        n_points=stream.n_read - stream.n_nonfinite,
        n_nonfinite=stream.n_nonfinite,
        bounds_min=ends.min(axis=0),
        bounds_max=ends.max(axis=0),
        up_axis=axis.lstrip("+"),
        up_axis_detected=detected,
        sample=(sample.astype(np.float64) @ rotation.T).astype(np.float32),
        offset=(stream.offset if stream.offset is not None else np.zeros(3)) @ rotation.T,
    )


def iter_points(
    path: str | Path,
    *,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    up_axis: str | None = None,
    units: str = "m",
    fields: Sequence[str] | None = None,
    format: str | None = None,
    max_points: int = DEFAULT_MAX_POINTS,
    max_extent_m: float = DEFAULT_MAX_EXTENT_M,
    min_height_m: float = DEFAULT_MIN_HEIGHT_M,
) -> Iterator[np.ndarray]:
    """Stream a point cloud as chunks (n <= chunk_size, 3) float32, metres, z up.

    ``up_axis=None`` detects the up axis in a first pass (see ``scan_stats``). Errors about the
    whole file (no points, a single plane) are raised when the stream ends.
    """
    yield from (xyz for xyz, _ in _iter(path, chunk_size, up_axis, units, fields, format, max_points, max_extent_m,
                                        min_height_m, with_rgb=False))  # fmt: skip


def _iter(
    path: str | Path,
    chunk_size: int,
    up_axis: str | None,
    units: str,
    fields: Sequence[str] | None,
    format: str | None,
    max_points: int,
    max_extent_m: float,
    min_height_m: float,
    *,
    with_rgb: bool,
) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
    path = Path(path)
    if up_axis is None:
        up_axis = scan_stats(
            path, units=units, fields=fields, format=format, chunk_size=chunk_size, max_points=max_points,
            max_extent_m=max_extent_m, min_height_m=min_height_m,
        ).up_axis  # fmt: skip
    rotation = up_axis_rotation(up_axis)
    source = open_source(path, format=format, fields=fields)
    stream = _Stream(
        source, path, scale=_scale(units), rotation=rotation, max_points=max_points, max_extent_m=max_extent_m
    )
    yield from stream.chunks(chunk_size, with_rgb=with_rgb)
    if float(stream.hi[2] - stream.lo[2]) < min_height_m:
        raise _planar_error(path, f"{float(stream.hi[2] - stream.lo[2]):.3f} m of height along the up axis")


def read_points(
    path: str | Path,
    *,
    up_axis: str | None = None,
    units: str = "m",
    fields: Sequence[str] | None = None,
    format: str | None = None,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    max_points: int = DEFAULT_MAX_POINTS,
    max_extent_m: float = DEFAULT_MAX_EXTENT_M,
    min_height_m: float = DEFAULT_MIN_HEIGHT_M,
) -> PointCloud:
    """Read a whole (small) point cloud into memory, metres, z up (detected when ``up_axis`` is None)."""
    path = Path(path)
    if up_axis is not None:
        up_axis_rotation(up_axis)
    source = open_source(path, format=format, fields=fields)
    stream = _Stream(
        source, path, scale=_scale(units), rotation=np.eye(3), max_points=max_points, max_extent_m=max_extent_m
    )
    parts, colours = [], []
    for xyz, rgb in stream.chunks(chunk_size, with_rgb=True):
        parts.append(xyz)
        colours.append(rgb)
    xyz = np.concatenate(parts)
    check_not_planar(xyz, path, min_height_m)
    axis = (up_axis or detect_up_axis(xyz[:: max(1, len(xyz) // SAMPLE_SIZE)], source.default_up or "z")).lstrip("+")
    rotation = up_axis_rotation(axis)
    xyz = (xyz.astype(np.float64) @ rotation.T).astype(np.float32)
    rgb = np.concatenate(colours) if colours and all(c is not None for c in colours) else None
    offset = (stream.offset if stream.offset is not None else np.zeros(3)) @ rotation.T
    return PointCloud(xyz, rgb, up_axis=axis, format=source.format, n_nonfinite=stream.n_nonfinite, offset=offset)


def scan_bounds(path: str | Path, **options: object) -> tuple[np.ndarray, np.ndarray]:
    """(min (3,), max (3,)) metres, z up, relative to ``scan_stats(...).offset``; options as ``scan_stats``."""
    stats = scan_stats(path, **options)  # type: ignore[arg-type]
    return stats.bounds_min, stats.bounds_max
