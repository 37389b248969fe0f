"""Floor, ceiling and storeys from the height histogram of a z-up point cloud.

Horizontal surfaces put many points at one height, so they are peaks of the histogram of z
(``HeightHistogram``, filled chunk by chunk). A peak is a *slab*; its kind is read from the
points beside it: a floor has the storey's walls and furniture above it and nothing (the
concrete slab or the outside) just below it, a ceiling the opposite. A storey is a floor slab
and the next ceiling slab above it, between ``min_storey_height`` and ``max_storey_height``
apart. A storey whose ceiling was not scanned ends at the highest point below the next floor.
``floor_and_ceiling`` picks the main storey (the most points); ``building_storeys`` the storeys
worth a floor plan each (the pipeline's levels).

For the density map, the paper (MonteFloor, Sec. 4.1) projects *all* points of the scene: the
walls dominate after normalisation because every wall point of a column falls into one pixel.
``storey_mask`` keeps all points of one storey (its floor slab to its ceiling slab, inclusive)
by default, which is the recommended input for a density map; ``exclude_slabs=True`` keeps only
the points strictly between floor + eps and ceiling - eps (walls and furniture only), which
sharpens walls in scans with dense floors and ceilings.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks, peak_widths

from services.errors import InputError

SlabKind = Literal["floor", "ceiling", "unknown"]


class HeightHistogram:
    """Counts of heights in fixed bins of ``bin_m`` metres, grown as chunks arrive.

    Bin ``i`` covers ``[(offset + i) * bin_m, (offset + i + 1) * bin_m)``.
    """

    def __init__(self, bin_m: float = 0.02) -> None:
        if not bin_m > 0:
            raise ValueError("bin_m must be positive")
        self.bin_m = float(bin_m)
        self.offset = 0
        self.counts = np.zeros(0, np.int64)

    @classmethod
    def from_heights(cls, z: np.ndarray, bin_m: float = 0.02) -> HeightHistogram:
        hist = cls(bin_m)
        hist.add(z)
        return hist

    @property
    def total(self) -> int:
        return int(self.counts.sum())

    def centres(self) -> np.ndarray:
        """Height of each bin centre, metres (n_bins,)."""
        return (self.offset + np.arange(len(self.counts)) + 0.5) * self.bin_m

    def add(self, z: np.ndarray) -> None:
        """Add heights (n,) in metres; non-finite values are ignored."""
        z = np.asarray(z, dtype=np.float64).ravel()
        z = z[np.isfinite(z)]
        if z.size == 0:
            return
        index = np.floor(z / self.bin_m).astype(np.int64)
        lo, hi = int(index.min()), int(index.max())
        if self.counts.size == 0:
            self.offset, self.counts = lo, np.zeros(hi - lo + 1, np.int64)
        else:
            new_lo, new_hi = min(lo, self.offset), max(hi, self.offset + len(self.counts) - 1)
            if new_lo < self.offset or new_hi >= self.offset + len(self.counts):
                grown = np.zeros(new_hi - new_lo + 1, np.int64)
                grown[self.offset - new_lo : self.offset - new_lo + len(self.counts)] = self.counts
                self.offset, self.counts = new_lo, grown
        self.counts += np.bincount(index - self.offset, minlength=len(self.counts))


@dataclass(frozen=True)
class Slab:
    """A horizontal surface: a peak of the height histogram.

    ``z``: height of the peak, metres. ``mass``: fraction of all points in the peak above the
    local background (the walls that cross its height).
    ``above``/``below``: density of points in a band just above/below it (other peaks masked),
    relative to the mean density of the whole histogram. ``kind``: floor (points above, none below),
    ceiling (the opposite) or unknown (points on both sides: a table top, a mezzanine).
    """

    z: float
    mass: float
    above: float
    below: float
    kind: SlabKind


@dataclass(frozen=True)
class Storey:
    """One storey: ``floor_z`` and ``ceiling_z`` in metres (z up), with whether each was a detected slab
    (False: taken from the lowest/highest points instead). ``index`` counts from 0 at the bottom."""

    index: int
    floor_z: float
    ceiling_z: float
    floor_detected: bool
    ceiling_detected: bool

    @property
    def height(self) -> float:
        return self.ceiling_z - self.floor_z


def _as_histogram(heights: HeightHistogram | np.ndarray, bin_m: float) -> HeightHistogram:
    if isinstance(heights, HeightHistogram):
        return heights
    return HeightHistogram.from_heights(np.asarray(heights), bin_m)


def find_slabs(
    heights: HeightHistogram | np.ndarray,
    *,
    bin_m: float = 0.02,
    min_mass: float = 0.02,
    relative_mass: float = 0.15,
    band_m: float = 0.12,
    side_ratio: float = 2.0,
) -> list[Slab]:
    """Horizontal slabs of a z-up cloud, lowest first.

    A peak qualifies when its points above the local background (within one full width at half
    maximum of the peak) are at least
    ``min_mass`` of all points and ``relative_mass`` of the strongest peak's. Its kind compares
    the point density in bands of ``band_m`` metres just outside the peak, above and below,
    with all peaks masked out (a slab between storeys is thin: the next storey's floor is only
    its thickness away): ``side_ratio`` times denser above = floor, below = ceiling.
    """
    hist = _as_histogram(heights, bin_m)
    total = hist.total
    if total == 0:
        return []
    pad = 16
    counts = np.concatenate([np.zeros(pad), hist.counts.astype(np.float64), np.zeros(pad)])
    smooth = gaussian_filter1d(counts, sigma=max(0.02 / hist.bin_m, 0.5), mode="constant")
    wlen = 2 * int(round(0.5 / hist.bin_m)) + 1  # prominence and width against the background within 0.5 m
    peaks, props = find_peaks(
        smooth, distance=max(1, int(round(0.1 / hist.bin_m))), prominence=smooth.max() * 0.02, wlen=wlen
    )
    if peaks.size == 0:
        return []
    widths = peak_widths(smooth, peaks, rel_height=0.5, prominence_data=(props["prominences"], props["left_bases"],
                                                                         props["right_bases"]))[0]  # fmt: skip
    reach = np.maximum(widths, 2.0)  # +- one full width at half maximum (about +- 2.4 sigma)
    lo = np.floor(peaks - reach).astype(int)
    hi = np.ceil(peaks + reach).astype(int) + 1
    cumulative = np.concatenate([[0.0], np.cumsum(counts)])
    base = smooth[peaks] - props["prominences"]  # the local background (walls crossing this height)
    masses = np.maximum(cumulative[hi] - cumulative[lo] - base * (hi - lo), 0.0) / total
    keep = (masses >= min_mass) & (masses >= relative_mass * masses.max())
    background = counts.copy()
    for k in np.flatnonzero(keep):
        background[lo[k] : hi[k]] = np.nan
    mean_density = total / max(len(hist.counts), 1)
    band = max(1, int(round(band_m / hist.bin_m)))

    def density(a: int, b: int) -> float:
        values = background[max(a, 0) : max(min(b, len(background)), 0)]
        values = values[np.isfinite(values)]
        return float(values.mean()) / mean_density if values.size else 0.0

    slabs = []
    for k in np.flatnonzero(keep):
        above = density(hi[k], hi[k] + band)
        below = density(lo[k] - band, lo[k])
        kind: SlabKind = "unknown"
        if above > side_ratio * below + 0.05:
            kind = "floor"
        elif below > side_ratio * above + 0.05:
            kind = "ceiling"
        z = (hist.offset + (peaks[k] - pad) + 0.5) * hist.bin_m
        slabs.append(Slab(float(z), float(masses[k]), above, below, kind))
    return slabs


def _extreme(hist: HeightHistogram, lo: float, hi: float, which: Literal["min", "max"]) -> float:
    """Lowest or highest occupied bin centre within [lo, hi]."""
    centres = hist.centres()
    inside = (hist.counts > 0) & (centres >= lo) & (centres <= hi)
    if not inside.any():
        return lo if which == "min" else hi
    return float(centres[inside].min() if which == "min" else centres[inside].max())


def detect_storeys(
    heights: HeightHistogram | np.ndarray,
    *,
    bin_m: float = 0.02,
    min_storey_height: float = 1.8,
    max_storey_height: float = 8.0,
) -> list[Storey]:
    """Storeys (floor z, ceiling z) of a z-up cloud from its height histogram, lowest first.

    Floors are floor slabs at least ``min_storey_height`` apart (the strongest wins a clash);
    each storey's ceiling is the strongest ceiling slab between ``min_storey_height`` above its
    floor and the next floor (within ``max_storey_height``), else the highest point there.
    Points below the lowest floor slab (at least 5% of all, spanning ``min_storey_height``) form
    a storey whose floor was not seen. Without any floor slab the whole cloud is one storey from
    its lowest to its highest point.
    Raises InputError when the heights are empty.
    """
    hist = _as_histogram(heights, bin_m)
    if hist.total == 0:
        raise InputError("no points to find storeys in")
    z_min = _extreme(hist, -np.inf, np.inf, "min")
    z_max = _extreme(hist, -np.inf, np.inf, "max")
    slabs = find_slabs(hist)
    floors: list[Slab] = []
    for slab in sorted((s for s in slabs if s.kind == "floor"), key=lambda s: -s.mass):
        if all(abs(slab.z - f.z) >= min_storey_height for f in floors):
            floors.append(slab)
    floors.sort(key=lambda s: s.z)
    if not floors:
        lowest_ceiling = [s for s in slabs if s.kind == "ceiling" and s.z - z_min >= min_storey_height]
        top = max(lowest_ceiling, key=lambda s: s.mass).z if lowest_ceiling else z_max
        return [Storey(0, z_min, top, False, bool(lowest_ceiling))]
    storeys = []
    for i, floor in enumerate(floors):
        limit = min(floors[i + 1].z if i + 1 < len(floors) else np.inf, floor.z + max_storey_height)
        ceilings = [s for s in slabs if s.kind == "ceiling" and floor.z + min_storey_height <= s.z < limit]
        if ceilings:
            ceiling = max(ceilings, key=lambda s: s.mass)
            storeys.append(Storey(i, floor.z, ceiling.z, True, True))
        else:
            top_limit = floors[i + 1].z - 0.1 if i + 1 < len(floors) else z_max
            storeys.append(Storey(i, floor.z, _extreme(hist, floor.z, top_limit, "max"), True, False))
    below = int(hist.counts[hist.centres() < storeys[0].floor_z - 0.1].sum())
    if z_min < storeys[0].floor_z - min_storey_height and below >= 0.05 * hist.total:  # an unseen-floor storey
        storeys.insert(0, Storey(0, z_min, _extreme(hist, z_min, storeys[0].floor_z - 0.1, "max"), False, False))
        storeys = [
            Storey(i, s.floor_z, s.ceiling_z, s.floor_detected, s.ceiling_detected) for i, s in enumerate(storeys)
        ]
    return storeys


def storey_counts(heights: HeightHistogram | np.ndarray, storeys: list[Storey], *, bin_m: float = 0.02) -> np.ndarray:
    """Points of each storey (n_storeys,): heights from ``floor_z - 0.1`` to ``ceiling_z + 0.1`` metres."""
    hist = _as_histogram(heights, bin_m)
    centres = hist.centres()
    return np.array(
        [int(hist.counts[(centres >= s.floor_z - 0.1) & (centres <= s.ceiling_z + 0.1)].sum()) for s in storeys],
        dtype=np.int64,
    )


def floor_and_ceiling(heights: HeightHistogram | np.ndarray, *, bin_m: float = 0.02) -> Storey:
    """Floor and ceiling of a single-storey scan: the storey holding the most points."""
    hist = _as_histogram(heights, bin_m)
    storeys = detect_storeys(hist)
    return storeys[int(np.argmax(storey_counts(hist, storeys)))]


def building_storeys(
    heights: HeightHistogram | np.ndarray, *, bin_m: float = 0.02, min_relative: float = 0.25
) -> list[Storey]:
    """The storeys worth a floor plan each, lowest first, renumbered from 0: those of ``detect_storeys``
    holding at least ``min_relative`` times the points of the main storey (``floor_and_ceiling``),
    which is always among them. A few points below the lowest floor or above the roof (an unseen-floor
    "storey" of stray returns) are no storey of their own. Raises InputError when the heights are empty.
    """
    hist = _as_histogram(heights, bin_m)
    storeys = detect_storeys(hist)
    counts = storey_counts(hist, storeys)
    kept = [s for s, n in zip(storeys, counts, strict=True) if n >= min_relative * counts.max()]
    return [Storey(i, s.floor_z, s.ceiling_z, s.floor_detected, s.ceiling_detected) for i, s in enumerate(kept)]


def storey_mask(z: np.ndarray, storey: Storey, *, exclude_slabs: bool = False, eps_m: float = 0.1) -> np.ndarray:
    """Boolean mask (n,) of heights ``z`` (n,) in one storey.

    Default: all points from ``floor_z - eps_m/2`` to ``ceiling_z + eps_m/2`` (slab surfaces
    included; half of ``eps_m`` stays below a typical 0.2 m slab, so the next storey is not
    reached). ``exclude_slabs``: only ``floor_z + eps_m < z < ceiling_z - eps_m``.
    """
    z = np.asarray(z)
    if exclude_slabs:
        return (z > storey.floor_z + eps_m) & (z < storey.ceiling_z - eps_m)
    return (z >= storey.floor_z - eps_m / 2) & (z <= storey.ceiling_z + eps_m / 2)


def iter_storey_points(
    chunks: Iterable[np.ndarray], storey: Storey, *, exclude_slabs: bool = False, eps_m: float = 0.1
) -> Iterator[np.ndarray]:
    """Filter a stream of (n, 3) z-up point chunks to one storey (see ``storey_mask``)."""
    for xyz in chunks:
        yield xyz[storey_mask(xyz[:, 2], storey, exclude_slabs=exclude_slabs, eps_m=eps_m)]
