"""Furniture boxes (clutter) and scanner stations placed in the rooms of a storey."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

from services.sim.plans import Storey


@dataclass(frozen=True)
class Box:
    """A furniture box: footprint ``polygon`` (metres), ``height`` above the floor, ``room`` index."""

    polygon: Polygon
    height: float
    room: int


def place_furniture(storey: Storey, rng: np.random.Generator, per_room: float) -> list[Box]:
    """About ``per_room`` boxes per room (Poisson): cabinets, beds, sofas against walls, tables free-standing."""
    doors = shapely.union_all([d.polygon.buffer(0.6) for d in storey.doors]) if storey.doors else Polygon()
    boxes: list[Box] = []
    for index, room in enumerate(storey.rooms):
        wanted = int(rng.poisson(per_room * min(1.5, max(0.3, room.area / 15.0))))
        placed: list[Polygon] = []
        for _ in range(4 * wanted):
            if len(placed) >= wanted:
                break
            candidate = _candidate(room, rng)
            if candidate is None:
                continue
            footprint, height = candidate
            if footprint.intersects(doors) or any(footprint.distance(p) < 0.1 for p in placed):
                continue
            if sum(p.area for p in placed) + footprint.area > 0.35 * room.area:
                continue
            placed.append(footprint)
            boxes.append(Box(footprint, min(height, storey.ceiling_m - 0.2), index))
    return boxes


def _candidate(room: Polygon, rng: np.random.Generator) -> tuple[Polygon, float] | None:
    coords = np.asarray(room.exterior.coords)
    lengths = np.hypot(*np.diff(coords, axis=0).T)
    if lengths.max() < 1.0:
        return None
    if rng.random() < 0.25:  # a free-standing table
        length, depth, height = rng.uniform(0.8, 1.8), rng.uniform(0.6, 1.0), rng.uniform(0.7, 0.8)
        centre = _random_points(room.buffer(-0.8), rng, 1)
        if len(centre) == 0:
            return None
        i = int(np.argmax(lengths))
        u = (coords[i + 1] - coords[i]) / lengths[i]
        origin = centre[0] - u * length / 2
        gap = -depth / 2
    else:  # against a wall: cabinet, bed, sofa, shelf
        i = int(rng.choice(len(lengths), p=lengths / lengths.sum()))
        if lengths[i] < 1.0:
            return None
        length = rng.uniform(0.5, min(2.2, lengths[i] - 0.2))
        depth, height = rng.uniform(0.35, 1.0), rng.choice([rng.uniform(0.4, 0.9), rng.uniform(1.6, 2.2)])
        u = (coords[i + 1] - coords[i]) / lengths[i]
        origin = coords[i] + u * rng.uniform(0.05, lengths[i] - length - 0.05)
        gap = rng.uniform(0.02, 0.1)
    inward = np.array([-u[1], u[0]])  # rooms are counter-clockwise: interior on the left
    a = origin + inward * gap
    b = a + u * length
    footprint = Polygon([a, b, b + inward * depth, a + inward * depth])
    if not room.buffer(-0.01).contains(footprint):
        return None
    return footprint, float(height)


def place_stations(
    storey: Storey, boxes: list[Box], rng: np.random.Generator, *, skip_room: float, m2_per_station: float
) -> np.ndarray:
    """(S, 3) scanner positions in metres (z in the storey's frame): one or more per scanned room."""
    obstacles = shapely.union_all([b.polygon for b in boxes]) if boxes else Polygon()
    stations = []
    for room in storey.rooms:
        if rng.random() < skip_room and room.area < 40:
            continue
        count = 1 + int(room.area // m2_per_station)
        clear = room.buffer(-0.35).difference(obstacles.buffer(0.3))
        for xy in _random_points(clear, rng, count):
            z = float(rng.uniform(1.2, min(1.7, storey.ceiling_m - 0.3)))
            stations.append((xy[0], xy[1], z))
    if not stations:  # every room skipped: scan the largest one anyway
        room = max(storey.rooms, key=lambda r: r.area)
        point = room.representative_point()
        stations.append((point.x, point.y, min(1.5, storey.ceiling_m - 0.3)))
    return np.asarray(stations, dtype=np.float64)


def _random_points(region, rng: np.random.Generator, count: int) -> np.ndarray:
    """Up to ``count`` uniform random points of ``region`` (rejection sampling in its bounds)."""
    if region.is_empty or count <= 0:
        return np.zeros((0, 2))
    minx, miny, maxx, maxy = region.bounds
    shapely.prepare(region)
    found = np.zeros((0, 2))
    for _ in range(20):
        xy = rng.uniform((minx, miny), (maxx, maxy), size=(64 * count, 2))
        found = np.vstack([found, xy[shapely.contains_xy(region, xy[:, 0], xy[:, 1])]])
        if len(found) >= count:
            break
    return found[:count]
