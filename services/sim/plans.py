"""Simulated buildings: floor plans with walls, doors, windows and glass partitions (metres).

A storey is made by recursive partition of a (possibly concave) footprint into cells (wall centre
lines), optionally carving a corridor or a ring corridor first and merging neighbours into
concave rooms; each room is its cell shrunk by half the interior wall thickness and kept clear of
the exterior walls, so walls are the gaps between neighbouring rooms. Doors and openings are cut
in the walls shared by neighbouring rooms (a spanning tree, so every room is reachable).
Room polygons are the *interior* free space of each room (wall inner faces), as in Structured3D.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import shapely
from shapely.geometry import LineString, MultiPolygon, Point, Polygon, box
from shapely.strtree import STRtree

from services.errors import InputError
from services.floorplan.plan import FloorPlan, Room
from services.sim import shapes
from services.sim.shapes import MITRE, clean

MIN_ROOM_M2 = 2.0
MAX_ROOM_M2 = 80.0
MAX_GAP_M = 0.45  # rooms closer than this are neighbours separated by a wall


@dataclass(frozen=True)
class Door:
    """An opening through the wall between two rooms: ``polygon`` bridges the gap, ``faces`` are its
    two sides on the rooms' wall faces; ``height`` is its top above the floor (metres)."""

    polygon: Polygon
    faces: tuple[LineString, LineString]
    rooms: tuple[int, int]
    height: float


@dataclass(frozen=True)
class Window:
    """Glass in an exterior wall face: ``segment`` on the face, from ``sill`` to ``head`` metres."""

    segment: LineString
    sill: float
    head: float


@dataclass
class Storey:
    """One level: rooms (interior polygons), their kind ("room", "corridor"), openings, and heights."""

    rooms: list[Polygon]
    kinds: list[str]
    doors: list[Door] = field(default_factory=list)
    windows: list[Window] = field(default_factory=list)
    glass: list[Polygon] = field(default_factory=list)  # interior walls made of glass (wall strips)
    ceiling_m: float = 2.7
    floor_z: float = 0.0
    wall_interior_m: float = 0.12
    wall_exterior_m: float = 0.25


@dataclass
class Building:
    """Storeys stacked from z = 0 up; ``family`` names the generator; ``slab_m`` the floor slab."""

    storeys: list[Storey]
    family: str
    slab_m: float = 0.0
    metadata: dict = field(default_factory=dict)

    def floorplan(self) -> FloorPlan:
        """Ground truth: one Room per interior polygon (``level`` set on multi-storey buildings)."""
        multi = len(self.storeys) > 1
        rooms = [
            Room(polygon, level=level if multi else None, properties={"kind": kind})
            for level, storey in enumerate(self.storeys)
            for polygon, kind in zip(storey.rooms, storey.kinds, strict=True)
        ]
        return FloorPlan(rooms, metadata={"family": self.family, **self.metadata})

    def transformed(self, angle_deg: float, offset: tuple[float, float]) -> Building:
        """The building rotated about the origin by ``angle_deg`` then moved by ``offset`` metres."""

        def move(geometry):
            return shapes.transform_plan_geometry(geometry, angle_deg, offset)

        storeys = []
        for storey in self.storeys:
            doors = [
                replace(d, polygon=move(d.polygon), faces=(move(d.faces[0]), move(d.faces[1]))) for d in storey.doors
            ]
            windows = [replace(w, segment=move(w.segment)) for w in storey.windows]
            storeys.append(
                replace(
                    storey,
                    rooms=[move(r) for r in storey.rooms],
                    doors=doors,
                    windows=windows,
                    glass=[move(g) for g in storey.glass],
                )
            )
        return replace(self, storeys=storeys)


@dataclass(frozen=True)
class PlanSpec:
    """What a preset asks of its plans (ranges are inclusive, uniform)."""

    families: tuple[tuple[str, float], ...] = (("apartment", 1.0),)
    rooms: tuple[int, int] = (3, 15)
    room_m2: tuple[float, float] = (8.0, 22.0)  # mean room area, sets the footprint area
    rotate: float = 0.0  # probability of a rotation by an arbitrary angle
    concave: float = 0.5  # probability of merging neighbours into concave rooms
    wall_interior_m: tuple[float, float] = (0.08, 0.2)
    wall_exterior_m: tuple[float, float] = (0.15, 0.35)
    ceiling_m: tuple[float, float] = (2.3, 3.5)
    slab_m: tuple[float, float] = (0.2, 0.4)
    storeys: int = 1
    door_extra: float = 0.15  # probability of a door on a non-tree adjacency
    opening: float = 0.25  # probability that a door is a full-height opening
    window: float = 0.35  # probability of a window on an exterior face
    glass: float = 0.0  # probability that an interior wall is glass
    courtyard: float = 0.0  # probability of a light well inside a large room
    real_footprint: float = 0.0  # probability of a real Matterport3D outline as footprint


def generate_building(spec: PlanSpec, rng: np.random.Generator, *, real_data=None) -> Building:
    """A random building following ``spec``; deterministic in ``rng``.

    ``real_data``: the shared real-data folder (Path) or None; used only by ``real_footprint``.
    """
    names = [name for name, _ in spec.families]
    weights = np.array([w for _, w in spec.families], dtype=float)
    family = names[int(rng.choice(len(names), p=weights / weights.sum()))]
    storeys = []
    floor_z = 0.0
    slab = float(rng.uniform(*spec.slab_m)) if spec.storeys > 1 else 0.0
    footprint = None
    for _ in range(spec.storeys):
        storey, footprint = _storey(spec, family, rng, footprint, real_data)
        storey.floor_z = floor_z
        storeys.append(storey)
        floor_z += storey.ceiling_m + slab
    building = Building(storeys, family=family, slab_m=slab)
    if rng.random() < spec.rotate:
        angle = float(rng.uniform(0.0, 360.0))
        building = building.transformed(angle, (0.0, 0.0))
        building.metadata["rotation_deg"] = round(angle, 3)
    offset = (float(rng.uniform(-30, 30)), float(rng.uniform(-30, 30)))
    return building.transformed(0.0, offset)


def _storey(spec: PlanSpec, family: str, rng: np.random.Generator, footprint, real_data) -> tuple[Storey, Polygon]:
    """One storey (retrying until every room is valid); reuses ``footprint`` for upper storeys."""
    for _attempt in range(40):
        n_rooms = int(rng.integers(spec.rooms[0], spec.rooms[1] + 1))
        t_int = float(rng.uniform(*spec.wall_interior_m))
        t_ext = float(rng.uniform(max(t_int, spec.wall_exterior_m[0]), spec.wall_exterior_m[1]))
        outline = footprint if footprint is not None else _footprint(spec, family, n_rooms, rng, real_data)
        cells, kinds = _cells(spec, family, outline, n_rooms, rng)
        if cells is None:
            continue
        rooms = _interiors(cells, outline, t_int, t_ext)
        if rooms is None or not spec.rooms[0] <= len(rooms) <= spec.rooms[1]:
            continue
        if family == "rings" or rng.random() < spec.courtyard:
            rooms = _courtyard(rooms, rng, t_ext)
        storey = Storey(rooms, kinds, ceiling_m=float(rng.uniform(*spec.ceiling_m)))
        storey.wall_interior_m, storey.wall_exterior_m = t_int, t_ext
        add_openings(storey, spec, rng)
        return storey, outline
    raise InputError(f"no valid {family} storey with {spec.rooms} rooms in 40 attempts: the plan spec is infeasible")


def _footprint(spec: PlanSpec, family: str, n_rooms: int, rng: np.random.Generator, real_data) -> Polygon:
    area = n_rooms * float(rng.uniform(*spec.room_m2))
    real = rng.random() < spec.real_footprint  # drawn with or without the real data: same scenes on every machine
    if real and real_data is not None:
        outline = shapes.real_footprint(rng, real_data / "room_shapes" / "matterport_layout_trainval.zip", area)
        if outline is not None and not shapes.is_thin(outline, 2.5):
            return outline
    if family == "office":
        return shapes.manhattan_footprint(rng, area, str(rng.choice(["rect", "rect", "L"])))
    if family == "rings":
        return shapes.manhattan_footprint(rng, area, "rect")
    outline = shapes.manhattan_footprint(rng, area)
    if family == "nonmanhattan":
        outline = shapes.chamfer(outline, rng, cuts=int(rng.integers(1, 3)))
    return outline


def _cells(
    spec: PlanSpec, family: str, outline: Polygon, n_rooms: int, rng: np.random.Generator
) -> tuple[list[Polygon] | None, list[str]]:
    """Partition ``outline`` into ``n_rooms`` cells (wall centre lines) and their kinds."""
    fixed: list[Polygon] = []
    kinds: list[str] = []
    free = [outline]
    if family == "office" and n_rooms >= 4:
        corridor, free = _carve_corridor(outline, rng)
        fixed, kinds = corridor, ["corridor"] * len(corridor)
    elif family == "rings" and n_rooms >= 5:
        ring, core, free = _carve_ring(outline, rng)
        if ring is None:
            return None, []
        fixed, kinds = [ring, *core], ["corridor", "room", "room"]
    slanted = 0.35 if family == "nonmanhattan" else 0.0
    merges = int(rng.integers(1, 3)) if rng.random() < spec.concave else 0
    target = n_rooms - len(fixed)
    if target < len(free):
        return None, []
    cells = _partition(free, target + merges, rng, slanted)
    if cells is None:
        return None, []
    cells = _merge_concave(cells, merges, rng)
    return fixed + cells, kinds + ["room"] * len(cells)


def _carve_corridor(outline: Polygon, rng: np.random.Generator) -> tuple[list[Polygon], list[Polygon]]:
    """A straight corridor along the footprint's long axis; corridors over 70 m2 split in segments."""
    minx, miny, maxx, maxy = outline.bounds
    width = float(rng.uniform(1.3, 2.2))
    horizontal = (maxx - minx) >= (maxy - miny)
    lo, hi = (miny, maxy) if horizontal else (minx, maxx)
    centre = lo + (hi - lo) * float(rng.uniform(0.35, 0.65))
    band = (
        box(minx - 1, centre - width / 2, maxx + 1, centre + width / 2)
        if horizontal
        else box(centre - width / 2, miny - 1, centre + width / 2, maxy + 1)
    )
    corridor = outline.intersection(band)
    rest = outline.difference(band)
    corridors = [clean(p) for p in _parts(corridor)]
    pieces = []
    for piece in corridors:
        pieces += _split_long(piece, 70.0)
    return pieces, [clean(p) for p in _parts(rest) if p.area > 3.0]


def _split_long(cell: Polygon, max_area: float) -> list[Polygon]:
    if cell.area <= max_area:
        return [cell]
    minx, miny, maxx, maxy = cell.bounds
    horizontal = (maxx - minx) >= (maxy - miny)
    angle = math.pi / 2 if horizontal else 0.0
    halves = shapes.split_polygon(cell, ((minx + maxx) / 2, (miny + maxy) / 2), angle)
    return [part for half in halves for part in _split_long(half, max_area)]


def _carve_ring(outline: Polygon, rng: np.random.Generator):
    """A ring corridor around a core of two rooms; the outer band cut in two so no cell is a ring."""
    minx, miny, maxx, maxy = outline.bounds
    w, d = maxx - minx, maxy - miny
    corridor = float(rng.uniform(1.3, 2.0))
    cw, cd = w * rng.uniform(0.3, 0.45), d * rng.uniform(0.3, 0.45)
    if min(cw, cd) < 2.5 or min(w - cw, d - cd) < 2 * (corridor + 2.0):
        return None, [], []
    cx, cy = minx + w / 2, miny + d / 2
    core = box(cx - cw / 2, cy - cd / 2, cx + cw / 2, cy + cd / 2)
    outer = core.buffer(corridor, **MITRE)
    ring = clean(outer.difference(core))
    core_cells = shapes.split_polygon(core, (cx, cy), math.pi / 2 if cw >= cd else 0.0)
    band = outline.difference(outer)
    halves = shapes.split_polygon(band, (cx, cy), 0.0 if w >= d else math.pi / 2) if band.area else []
    free = [part for half in halves for part in _parts(half)]
    if len(core_cells) != 2 or len(free) < 2:
        return None, [], []
    return ring, core_cells, free


def _partition(free: list[Polygon], target: int, rng: np.random.Generator, slanted: float) -> list[Polygon] | None:
    """Recursive partition: split the largest cells until ``target`` cells, none over the area cap."""
    cells = list(free)
    failures = [0] * len(cells)
    cap = MAX_ROOM_M2 * 0.9
    slant_done = slanted == 0.0
    for _step in range(8 * target + 40):
        need = len(cells) < target or any(c.area > cap for c in cells)
        if not need or len(cells) >= target + 3:
            break
        open_ = [i for i, f in enumerate(failures) if f < 8]
        if not open_:
            return None
        areas = np.array([cells[i].area for i in open_]) ** 2
        i = open_[int(rng.choice(len(open_), p=areas / areas.sum()))]
        pieces = _split_once(cells[i], rng, slanted if slant_done else 1.0)
        if pieces is None:
            failures[i] += 1
            continue
        if not slant_done and slanted and pieces[1]:
            slant_done = True
        cells[i : i + 1] = pieces[0]
        failures[i : i + 1] = [0] * len(pieces[0])
    if len(cells) < target or any(c.area > cap for c in cells):
        return None
    return cells


def _split_once(cell: Polygon, rng: np.random.Generator, slanted: float) -> tuple[list[Polygon], bool] | None:
    """Cut ``cell`` across its longer side (slanted at 30-60 degrees with probability ``slanted``)."""
    minx, miny, maxx, maxy = cell.bounds
    across_x = (maxx - minx) >= (maxy - miny)
    if rng.random() < 0.15:
        across_x = not across_x
    frac = float(rng.uniform(0.3, 0.7))
    point = (minx + frac * (maxx - minx), miny + frac * (maxy - miny))
    angle = math.pi / 2 if across_x else 0.0
    slant = rng.random() < slanted
    if slant:
        angle += math.radians(float(rng.uniform(30.0, 60.0))) * (1 if rng.random() < 0.5 else -1)
    pieces = shapes.split_polygon(cell, point, angle)
    if len(pieces) < 2 or any(p.area < 3.2 or shapes.is_thin(p, 1.3) for p in pieces):
        return None
    return pieces, slant


def _merge_concave(cells: list[Polygon], merges: int, rng: np.random.Generator) -> list[Polygon]:
    """Merge ``merges`` pairs of neighbours whose union is a concave room under the area cap."""
    for _ in range(merges):
        pairs = []
        for i in range(len(cells)):
            for j in range(i + 1, len(cells)):
                shared = cells[i].intersection(cells[j]).length
                if shared < 1.0:
                    continue
                merged = clean(cells[i].union(cells[j]))
                if merged.area > MAX_ROOM_M2 * 0.85 or merged.area < 0.99 * (cells[i].area + cells[j].area):
                    continue
                if merged.convex_hull.area > 1.08 * merged.area:
                    pairs.append((i, j, merged))
        if not pairs:
            break
        i, j, merged = pairs[int(rng.integers(len(pairs)))]
        cells = [c for k, c in enumerate(cells) if k not in (i, j)] + [merged]
    return cells


def _interiors(cells: list[Polygon], outline: Polygon, t_int: float, t_ext: float) -> list[Polygon] | None:
    """Room interiors: cells shrunk by half the interior wall, kept ``t_ext`` inside the footprint."""
    inner = outline.buffer(-t_ext, **MITRE)
    rooms = []
    for cell in cells:
        room = cell.buffer(-t_int / 2, **MITRE).intersection(inner)
        if isinstance(room, MultiPolygon) or not isinstance(room, Polygon):
            return None
        room = clean(room)
        if room.is_empty or not MIN_ROOM_M2 <= room.area <= MAX_ROOM_M2:
            return None
        rooms.append(room)
    return rooms


def _courtyard(rooms: list[Polygon], rng: np.random.Generator, t_ext: float) -> list[Polygon]:
    """Put a light well (a hole ringed by exterior walls) in one large room, when one fits."""
    order = np.argsort([-r.area for r in rooms])
    for index in order[:3]:
        room = rooms[index]
        if room.area < 22 or room.interiors:
            continue
        core = room.buffer(-1.8, **MITRE)
        if core.is_empty or isinstance(core, MultiPolygon) or shapes.min_width(core) < 1.0:
            continue
        side = float(rng.uniform(0.9, min(2.5, shapes.min_width(core))))
        centre = core.representative_point()
        well = box(centre.x - side / 2, centre.y - side / 2, centre.x + side / 2, centre.y + side / 2)
        well = well.buffer(t_ext, **MITRE)
        holed = clean(room.difference(well))
        if holed.interiors and MIN_ROOM_M2 <= holed.area <= MAX_ROOM_M2 and not shapes.is_thin(holed, 0.9):
            rooms = list(rooms)
            rooms[index] = holed
            return rooms
    return rooms


def neighbours(rooms: list[Polygon], max_gap: float = MAX_GAP_M) -> list[tuple[int, int]]:
    """Pairs (i < j) of rooms closer than ``max_gap`` metres (separated by one wall)."""
    tree = STRtree(rooms)
    pairs = set()
    for i, room in enumerate(rooms):
        for j in tree.query(room, predicate="dwithin", distance=max_gap):
            if i < int(j):
                pairs.add((i, int(j)))
    return sorted(pairs)


def add_openings(storey: Storey, spec: PlanSpec, rng: np.random.Generator) -> None:
    """Cut doors along a random spanning tree of the room adjacency (plus extras), windows, glass walls."""
    rooms = storey.rooms
    pairs = neighbours(rooms)
    walls = {pair: _shared_wall(rooms[pair[0]], rooms[pair[1]]) for pair in pairs}
    walls = {pair: wall for pair, wall in walls.items() if wall is not None}
    order = list(walls)
    rng.shuffle(order)
    parent = list(range(len(rooms)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    corridor_first = sorted(order, key=lambda p: -int("corridor" in (storey.kinds[p[0]], storey.kinds[p[1]])))
    for pair in corridor_first:
        tree_edge = find(pair[0]) != find(pair[1])
        glass = rng.random() < spec.glass
        if glass:
            storey.glass.append(walls[pair][3])
        if tree_edge or rng.random() < spec.door_extra:
            door = _door(walls[pair], pair, storey.ceiling_m, spec, rng)
            if door is not None:
                storey.doors.append(door)
                parent[find(pair[0])] = find(pair[1])
    storey.windows = _windows(rooms, pairs, spec, rng, storey.ceiling_m)


def _shared_wall(a: Polygon, b: Polygon):
    """The longest edge run of either room facing the other across a wall (any ring, holes too):
    (start, end, outward normal, wall strip, thickness) or None."""
    best = None
    for this, other in ((a, b), (b, a)):
        for ring in (this.exterior, *this.interiors):
            coords = np.asarray(ring.coords)
            for p, q in zip(coords[:-1], coords[1:], strict=True):
                length = float(np.hypot(*(q - p)))
                if length < 1.0:
                    continue
                samples = p + np.linspace(0.02, 0.98, 25)[:, None] * (q - p)
                close = shapely.distance(shapely.points(samples), other) <= MAX_GAP_M
                if close.sum() < 3:
                    continue
                idx = np.flatnonzero(close)
                start, end = samples[idx[0]], samples[idx[-1]]
                run = float(np.hypot(*(end - start)))
                if best is None or run > best[0]:
                    best = (run, start, end, other)
    if best is None or best[0] < 0.9:
        return None
    _, start, end, other = best
    u = (end - start) / np.hypot(*(end - start))
    normal = np.array([u[1], -u[0]])  # outward: rooms lie left of their rings (exterior ccw, holes cw)
    mid = (start + end) / 2
    thickness = float(other.distance(Point(mid)))
    thickness = min(max(thickness, 0.02), MAX_GAP_M)
    strip = Polygon(
        [
            start - 0.01 * normal,
            end - 0.01 * normal,
            end + (thickness + 0.01) * normal,
            start + (thickness + 0.01) * normal,
        ]
    )
    return start, end, normal, strip, thickness


def _door(wall, pair: tuple[int, int], ceiling: float, spec: PlanSpec, rng: np.random.Generator) -> Door | None:
    start, end, normal, _, thickness = wall
    run = float(np.hypot(*(end - start)))
    opening = rng.random() < spec.opening
    width = float(rng.uniform(1.2, 2.4) if opening else rng.uniform(0.75, 1.0))
    width = min(width, run - 0.3)
    if width < 0.7:
        return None
    u = (end - start) / run
    lo = width / 2 + 0.15
    centre = start + u * float(rng.uniform(lo, max(lo, run - lo)))
    a, b = centre - u * width / 2, centre + u * width / 2
    polygon = Polygon(
        [a - 0.01 * normal, b - 0.01 * normal, b + (thickness + 0.01) * normal, a + (thickness + 0.01) * normal]
    )
    faces = (LineString([a, b]), LineString([a + thickness * normal, b + thickness * normal]))
    height = ceiling if opening else min(float(rng.uniform(2.0, 2.2)), ceiling - 0.1)
    return Door(polygon, faces, pair, height)


def _windows(rooms, pairs, spec: PlanSpec, rng: np.random.Generator, ceiling: float) -> list[Window]:
    """Windows on wall faces that no neighbouring room faces (exterior and courtyard walls)."""
    others = STRtree(rooms)
    windows = []
    for i, room in enumerate(rooms):
        coords = np.asarray(room.exterior.coords)
        for p, q in zip(coords[:-1], coords[1:], strict=True):
            length = float(np.hypot(*(q - p)))
            if length < 1.6 or rng.random() >= spec.window:
                continue
            u = (q - p) / length
            normal = np.array([u[1], -u[0]])
            probe = shapely.points((p + q) / 2 + normal * (MAX_GAP_M + 0.05))
            near = [j for j in others.query(probe, predicate="dwithin", distance=MAX_GAP_M) if int(j) != i]
            if near:
                continue
            width = min(float(rng.uniform(0.8, 2.4)), length - 0.6)
            lo = 0.3 + width / 2
            centre = p + u * float(rng.uniform(lo, max(lo, length - lo)))
            head = min(float(rng.uniform(2.0, 2.4)), ceiling - 0.15)
            sill = float(rng.uniform(0.4, 1.0))
            windows.append(Window(LineString([centre - u * width / 2, centre + u * width / 2]), sill, head))
    return windows


def _parts(geometry) -> list[Polygon]:
    if isinstance(geometry, Polygon):
        return [geometry] if not geometry.is_empty else []
    return [g for g in getattr(geometry, "geoms", []) if isinstance(g, Polygon) and not g.is_empty]


def building_from_rooms(
    rooms: list[Polygon], spec: PlanSpec, rng: np.random.Generator, *, family: str, kinds: list[str] | None = None
) -> Building:
    """A one-storey building around given interior room polygons (metres): walls are the gaps
    between neighbouring rooms; doors, windows and glass are cut as for generated plans."""
    cleaned = [clean(room) for room in rooms]
    cleaned = [room for room in cleaned if not room.is_empty and room.area > 0.05]
    storey = Storey(cleaned, kinds or ["room"] * len(cleaned), ceiling_m=float(rng.uniform(*spec.ceiling_m)))
    if len(cleaned) > 1:
        gaps = [cleaned[i].distance(cleaned[j]) for i, j in neighbours(cleaned)]
        gaps = [g for g in gaps if g > 0.01]
        storey.wall_interior_m = float(np.median(gaps)) if gaps else 0.0
    add_openings(storey, spec, rng)
    return Building([storey], family=family)
