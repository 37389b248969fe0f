"""Floor plans: rooms as shapely polygons in metres (exterior counter-clockwise, holes clockwise)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from shapely.geometry import Polygon
from shapely.geometry.polygon import orient


@dataclass
class Room:
    """One room: a polygon in metres, possibly with holes, and optional properties."""

    polygon: Polygon
    score: float | None = None
    level: int | None = None
    properties: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.polygon = orient(self.polygon, sign=1.0)

    @property
    def area_m2(self) -> float:
        """Net area (holes subtracted)."""
        return float(self.polygon.area)

    @property
    def perimeter_m(self) -> float:
        return float(self.polygon.exterior.length)

    @property
    def vertices(self) -> int:
        """Vertex count over all rings, without repeated closing vertices."""
        rings = [self.polygon.exterior, *self.polygon.interiors]
        return sum(len(ring.coords) - 1 for ring in rings)


@dataclass
class FloorPlan:
    """A set of rooms in the scan's own metric frame, with free-form metadata."""

    rooms: list[Room]
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def area_m2(self) -> float:
        return sum(room.area_m2 for room in self.rooms)
