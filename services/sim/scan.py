"""Terrestrial-scanner simulation of a building: ray casting from stations, with occlusion and noise.

Each station casts ``azimuths x elevations`` rays (jittered, like a panorama). In the plan a ray
stops at the first obstacle edge whose solid height interval contains the ray's height there:
walls (floor to ceiling), door lintels (door top to ceiling), furniture sides (floor to box top),
windows (glass: the ray ends, no return); otherwise it meets the floor, the ceiling or a furniture
top. Line of sight is therefore exact in the plan and in height. Density falls with range as with
a real scanner; range noise grows with range; each station gets a small rigid misregistration;
outliers and unscanned wall patches are added on request.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from services.sim.clutter import Box, place_furniture, place_stations
from services.sim.plans import Building, Storey

WALL, LINTEL, FURNITURE, GLASS = 0, 1, 2, 3
FLOOR, CEILING, TOP, OUTLIER = 4, 5, 6, 7
NEAREST = 12  # obstacle hits kept per azimuth (a wall always ends the ray)
SCAN_MODELS = ("rays", "surface")


@dataclass(frozen=True)
class ScanSpec:
    """How a preset scans (ranges are uniform per scene)."""

    points: tuple[int, int] = (250_000, 450_000)  # target points per storey before outliers
    azimuths: int = 1024
    elevation_deg: float = 75.0  # rays from -this to +this
    m2_per_station: float = 35.0
    skip_room: float = 0.0  # probability that a small room has no station (unscanned rooms: "hard")
    furniture_per_room: float = 1.5
    range_noise_m: tuple[float, float] = (0.003, 0.001)  # sigma = a + b * range
    max_range_m: float = 25.0
    misregistration: tuple[float, float] = (0.15, 0.01)  # sigma of yaw (degrees) and shift (metres)
    outliers: float = 0.002  # fraction of points
    # Unscanned wall patches: each station (or the one surface sample) loses Poisson(dropout_patches x rooms / 4)
    # discs of wall of radius 0.3-1.5 m from its own points; another station may still see them.
    dropout_patches: float = 0.0
    return_rate: float = 1.0  # fraction of rays returning a point (dark or specular surfaces)
    vary: float = 0.0  # per-scene log-uniform spread of clutter, noise, misregistration and outliers
    model: str = "rays"  # "rays": stations casting rays (this module); "surface": every surface sampled (surface.py)


def varied(spec: ScanSpec, rng: np.random.Generator) -> ScanSpec:
    """``spec`` with clutter, noise, misregistration and outliers each scaled by exp(U(-vary, vary))."""
    if spec.vary <= 0:
        return spec

    def factor() -> float:
        return float(np.exp(rng.uniform(-spec.vary, spec.vary)))

    noise, mis = factor(), factor()
    return replace(
        spec,
        furniture_per_room=spec.furniture_per_room * factor(),
        range_noise_m=(spec.range_noise_m[0] * noise, spec.range_noise_m[1] * noise),
        misregistration=(spec.misregistration[0] * mis, spec.misregistration[1] * mis),
        outliers=spec.outliers * factor(),
        elevation_deg=float(np.clip(spec.elevation_deg + rng.uniform(-12.0, 8.0), 45.0, 85.0)),
    )


@dataclass
class Obstacles:
    """Edges (M, 4) x1 y1 x2 y2 metres, solid heights ``zlo, zhi`` (M,), ``kind`` (M,), ``box`` (M,) or -1."""

    edges: np.ndarray
    zlo: np.ndarray
    zhi: np.ndarray
    kind: np.ndarray
    box: np.ndarray


def scan_building(building: Building, spec: ScanSpec, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) float32 metres (z up from the lowest floor) and colours (N, 3) uint8 of ``building``."""
    spec = varied(spec, rng)
    if spec.model not in SCAN_MODELS:
        raise ValueError(f"unknown scan model {spec.model!r}; known: {', '.join(SCAN_MODELS)}")
    if spec.model == "surface":
        from services.sim.surface import sample_storey as scan_one  # surface.py builds on this module
    else:
        scan_one = scan_storey
    xyz, rgb = [], []
    for storey in building.storeys:
        points, colours = scan_one(storey, spec, rng)
        xyz.append(points)
        rgb.append(colours)
    points, colours = _add_outliers(np.concatenate(xyz), np.concatenate(rgb), spec, rng)
    return points.astype(np.float32), colours


def scan_storey(storey: Storey, spec: ScanSpec, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) float64 and colours (N, 3) uint8 of one storey, all stations merged."""
    boxes = place_furniture(storey, rng, spec.furniture_per_room)
    stations = place_stations(storey, boxes, rng, skip_room=spec.skip_room, m2_per_station=spec.m2_per_station)
    obstacles = build_obstacles(storey, boxes)
    budget = int(rng.integers(spec.points[0], spec.points[1] + 1))
    elevations = max(4, int(round(budget / (len(stations) * spec.azimuths))))
    palette = _palette(len(obstacles.edges), len(boxes), rng)
    xyz, rgb = [], []
    for station in stations:
        points, kinds, which = cast(station, obstacles, boxes, storey.ceiling_m, spec, elevations, rng)
        points = _misregister(points, station, spec, rng)
        colours = _colours(kinds, which, obstacles, palette, rng)
        if spec.dropout_patches > 0:
            keep = _dropout_mask(points, kinds, storey, spec, rng)
            points, colours = points[keep], colours[keep]
        xyz.append(points)
        rgb.append(colours)
    points = np.concatenate(xyz)
    points[:, 2] += storey.floor_z
    return points, np.concatenate(rgb)


def build_obstacles(storey: Storey, boxes: list[Box]) -> Obstacles:
    """The plan's obstacle edges: free-space boundary (walls), windows, door lintels, furniture sides."""
    ceiling = storey.ceiling_m
    free = shapely.union_all([*storey.rooms, *(d.polygon for d in storey.doors)])
    boundary = free.boundary
    if storey.glass:
        boundary = boundary.difference(shapely.union_all([g.buffer(0.02) for g in storey.glass]))
    rows: list[tuple[np.ndarray, float, float, int, int]] = []  # (segments (n, 4), zlo, zhi, kind, box)
    if storey.windows:
        strips = shapely.union_all([w.segment.buffer(0.03, cap_style="flat") for w in storey.windows])
        walls = boundary.difference(strips)
        for window in storey.windows:
            glass = _segments(boundary.intersection(window.segment.buffer(0.03, cap_style="flat")))
            rows += [(glass, 0.0, window.sill, WALL, -1), (glass, window.sill, window.head, GLASS, -1)]
            rows.append((glass, window.head, ceiling, WALL, -1))
    else:
        walls = boundary
    rows.append((_segments(walls), 0.0, ceiling, WALL, -1))
    for door in storey.doors:
        if door.height < ceiling - 1e-6:
            rows += [(_segments(face), door.height, ceiling, LINTEL, -1) for face in door.faces]
    for index, item in enumerate(boxes):
        rows.append((_segments(item.polygon.exterior), 0.0, item.height, FURNITURE, index))
    edges = np.concatenate([r[0] for r in rows]) if rows else np.zeros((0, 4))
    counts = [len(r[0]) for r in rows]
    expand = lambda k: np.repeat([r[k] for r in rows], counts)  # noqa: E731
    return Obstacles(edges, expand(1), expand(2), expand(3).astype(int), expand(4).astype(int))


def cast(
    station: np.ndarray,
    obstacles: Obstacles,
    boxes: list[Box],
    ceiling: float,
    spec: ScanSpec,
    elevations: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rays from ``station`` (3,): points (n, 3) in the storey frame, surface kind (n,), edge/box index (n,)."""
    n_az = spec.azimuths
    azimuth = 2 * np.pi * (np.arange(n_az) + rng.random(n_az)) / n_az
    direction = np.column_stack([np.cos(azimuth), np.sin(azimuth)])
    dist = _ray_edge_distances(station[:2], direction, obstacles.edges)  # (K, M)
    keep = min(NEAREST, dist.shape[1])
    nearest = (
        np.argpartition(dist, keep - 1, axis=1)[:, :keep]
        if dist.shape[1] > keep
        else np.tile(np.arange(dist.shape[1]), (n_az, 1))
    )
    nd = np.take_along_axis(dist, nearest, axis=1)
    order = np.argsort(nd, axis=1)
    nearest, nd = np.take_along_axis(nearest, order, axis=1), np.take_along_axis(nd, order, axis=1)

    limit = np.radians(spec.elevation_deg)
    phi = -limit + 2 * limit * (np.arange(elevations)[None, :] + rng.random((n_az, elevations))) / elevations
    tan = np.tan(phi)  # (K, J)
    z = station[2] + nd[:, None, :] * tan[:, :, None]  # (K, J, L) ray height at each hit
    solid = (z >= obstacles.zlo[nearest][:, None, :]) & (z <= obstacles.zhi[nearest][:, None, :])
    solid &= np.isfinite(nd)[:, None, :]
    first = np.argmax(solid, axis=2)
    hit = np.take_along_axis(solid, first[..., None], axis=2)[..., 0]
    edge = np.take_along_axis(np.broadcast_to(nearest[:, None, :], z.shape), first[..., None], axis=2)[..., 0]
    d = np.where(
        hit, np.take_along_axis(np.broadcast_to(nd[:, None, :], z.shape), first[..., None], axis=2)[..., 0], np.inf
    )
    kind = np.where(hit, obstacles.kind[edge], -1)
    which = np.where(hit, edge, -1)

    with np.errstate(divide="ignore"):
        surface = np.where(tan < 0, station[2] / -tan, (ceiling - station[2]) / tan)
    closer = surface < d
    d = np.where(closer, surface, d)
    kind = np.where(closer, np.where(tan < 0, FLOOR, CEILING), kind)
    which = np.where(closer, -1, which)
    d, kind, which = _furniture_tops(station, dist, obstacles, boxes, tan, d, kind, which)

    returned = (kind != GLASS) & np.isfinite(d)
    if spec.return_rate < 1.0:
        returned &= rng.random(d.shape) < spec.return_rate
    rng3 = d / np.cos(phi)
    returned &= rng3 <= spec.max_range_m
    sigma = spec.range_noise_m[0] + spec.range_noise_m[1] * rng3
    scale = 1.0 + rng.normal(0.0, 1.0, d.shape) * sigma / np.maximum(rng3, 1e-6)
    dn = (d * scale)[returned]
    kx = np.broadcast_to(direction[:, None, :], (*d.shape, 2))[returned]
    points = np.column_stack(
        [
            station[0] + dn * kx[:, 0],
            station[1] + dn * kx[:, 1],
            station[2] + dn * np.broadcast_to(tan, d.shape)[returned],
        ]
    )
    return points, kind[returned], which[returned]


def _ray_edge_distances(origin: np.ndarray, direction: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(K, M) distance along each ray (unit ``direction`` (K, 2)) to each edge (M, 4); inf when missed."""
    p, e = edges[:, :2], edges[:, 2:] - edges[:, :2]
    w = p - origin
    denom = direction[:, :1] * e[None, :, 1] - direction[:, 1:] * e[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        d = (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0])[None, :] / denom
        t = (w[None, :, 0] * direction[:, 1:] - w[None, :, 1] * direction[:, :1]) / denom
    ok = (np.abs(denom) > 1e-12) & (d > 1e-6) & (t >= 0.0) & (t <= 1.0)
    return np.where(ok, d, np.inf)


def _furniture_tops(station, dist, obstacles: Obstacles, boxes: list[Box], tan, d, kind, which):
    """Rays passing over a box side and dropping onto its top (a horizontal face at the box height)."""
    for index, item in enumerate(boxes):
        if item.height >= station[2]:
            continue
        cols = np.flatnonzero(obstacles.box == index)
        hits = dist[:, cols]
        finite = np.isfinite(hits)
        if not finite.any():
            continue
        d_in = np.where(finite, hits, np.inf).min(axis=1)
        d_out = np.where(finite, hits, -np.inf).max(axis=1)
        with np.errstate(divide="ignore"):
            top = np.where(tan < 0, (station[2] - item.height) / -tan, np.inf)
        on = (top >= d_in[:, None]) & (top <= d_out[:, None]) & (top < d)
        d = np.where(on, top, d)
        kind = np.where(on, TOP, kind)
        which = np.where(on, index, which)
    return d, kind, which


def _misregister(points: np.ndarray, station: np.ndarray, spec: ScanSpec, rng: np.random.Generator) -> np.ndarray:
    """A small rigid motion of one station's points: yaw about the station and a shift (metres)."""
    yaw = np.radians(rng.normal(0.0, spec.misregistration[0]))
    shift = rng.normal(0.0, spec.misregistration[1], 3) * np.array([1.0, 1.0, 0.3])
    c, s = np.cos(yaw), np.sin(yaw)
    rel = points[:, :2] - station[:2]
    out = points.copy()
    out[:, 0] = station[0] + c * rel[:, 0] - s * rel[:, 1] + shift[0]
    out[:, 1] = station[1] + s * rel[:, 0] + c * rel[:, 1] + shift[1]
    out[:, 2] += shift[2]
    return out


def _dropout_mask(points, kinds, storey: Storey, spec: ScanSpec, rng: np.random.Generator) -> np.ndarray:
    """False for wall points inside Poisson(``dropout_patches`` x rooms / 4) random unscanned patches (discs of
    radius 0.3-1.5 m in the plan, whole height) centred on wall points; drawn anew for each call (each station)."""
    walls = np.flatnonzero(kinds == WALL)
    patches = int(rng.poisson(spec.dropout_patches * len(storey.rooms) / 4))
    keep = np.ones(len(points), dtype=bool)
    if patches == 0 or len(walls) == 0:
        return keep
    centres = points[rng.choice(walls, size=patches), :2]
    radii = rng.uniform(0.3, 1.5, patches)
    for centre, radius in zip(centres, radii, strict=True):
        keep &= ~((np.hypot(*(points[:, :2] - centre).T) < radius) & (kinds == WALL))
    return keep


def _add_outliers(points, colours, spec: ScanSpec, rng: np.random.Generator):
    """Uniform outliers in the scan's bounding box grown by 1 m (0.5 m in z)."""
    count = int(rng.binomial(len(points), spec.outliers)) if spec.outliers > 0 else 0
    if count == 0:
        return points, colours
    lo = points.min(axis=0) - np.array([1.0, 1.0, 0.5])
    hi = points.max(axis=0) + np.array([1.0, 1.0, 0.5])
    extra = rng.uniform(lo, hi, size=(count, 3))
    tint = rng.integers(0, 256, size=(count, 3), dtype=np.uint8)
    return np.vstack([points, extra]), np.vstack([colours, tint])


def _palette(n_edges: int, n_boxes: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    wall = rng.choice([[235, 230, 220], [210, 215, 225], [225, 210, 190], [200, 220, 200]], size=1)[0]
    return {
        "wall": np.clip(wall + rng.normal(0, 8, (n_edges, 3)), 0, 255),
        "box": rng.uniform(40, 220, (max(n_boxes, 1), 3)),
        "floor": rng.choice([[160, 120, 80], [190, 190, 185], [120, 100, 90]], size=1)[0].astype(float),
        "ceiling": np.array([245.0, 245.0, 240.0]),
    }


def _colours(kinds: np.ndarray, which: np.ndarray, obstacles: Obstacles, palette: dict, rng) -> np.ndarray:
    """Colours (n, 3) uint8: a paint per wall edge, one floor and ceiling colour, a colour per box."""
    out = np.empty((len(kinds), 3))
    out[:] = palette["floor"]
    out[kinds == CEILING] = palette["ceiling"]
    walls = (kinds == WALL) | (kinds == LINTEL)
    out[walls] = palette["wall"][which[walls]]
    sides = kinds == FURNITURE
    out[sides] = palette["box"][obstacles.box[which[sides]]]
    tops = kinds == TOP
    out[tops] = palette["box"][which[tops]]
    out += rng.normal(0.0, 6.0, out.shape)
    return np.clip(out, 0, 255).astype(np.uint8)


def _segments(geometry) -> np.ndarray:
    """(n, 4) straight segments of any (multi)line or polygon ring geometry."""
    if geometry is None or geometry.is_empty:
        return np.zeros((0, 4))
    if isinstance(geometry, Polygon):
        geometry = geometry.boundary
    out = []
    for part in shapely.get_parts(geometry):
        if not isinstance(part, LineString) or part.is_empty:
            continue
        coords = np.asarray(part.coords)[:, :2]
        if len(coords) >= 2:
            out.append(np.hstack([coords[:-1], coords[1:]]))
    segs = np.concatenate(out) if out else np.zeros((0, 4))
    lengths = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    return segs[lengths > 1e-6]
