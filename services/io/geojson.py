"""Floor plans as GeoJSON (RFC 7946 structure) in metres in the scan's own frame.

One Feature per room; exterior rings counter-clockwise and holes clockwise; properties
``area_m2``, ``perimeter_m``, ``vertices``, ``score`` (and ``level``, an integer from 0 at the
bottom, on multi-storey plans). The collection's ``montescan`` member says the coordinates are
local metres, not WGS 84, and carries the plan's metadata (transform, method settings); a
multi-storey plan of the pipeline adds ``levels``: per level its ``level``, ``floor_z`` and
``ceiling_z`` (metres, z up) and the ``transform`` of its own density map (``transform`` is then
the first level's).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from shapely.geometry import Polygon, mapping, shape

from services.errors import InputError
from services.floorplan.plan import FloorPlan, Room

CRS_NOTE = "local metres in the scan's own frame (x right, y up); not WGS 84"
RESERVED = {"area_m2", "perimeter_m", "vertices", "score", "level"}


def plan_to_geojson(plan: FloorPlan) -> dict[str, Any]:
    """A GeoJSON FeatureCollection dict for ``plan``."""
    features = []
    for index, room in enumerate(plan.rooms):
        properties: dict[str, Any] = {
            "room": index,
            "area_m2": round(room.area_m2, 4),
            "perimeter_m": round(room.perimeter_m, 4),
            "vertices": room.vertices,
            "score": room.score,
            **room.properties,
        }
        if room.level is not None:
            properties["level"] = room.level
        features.append({"type": "Feature", "geometry": mapping(room.polygon), "properties": properties})
    return {
        "type": "FeatureCollection",
        "montescan": {"coordinates": CRS_NOTE, "units": "m", **plan.metadata},
        "features": features,
    }


def geojson_to_plan(data: dict[str, Any]) -> FloorPlan:
    """Parse a FeatureCollection of Polygon (or MultiPolygon) rooms into a FloorPlan."""
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        raise InputError("GeoJSON floor plan must be a FeatureCollection")
    rooms: list[Room] = []
    for feature in data.get("features", []):
        geometry = shape(feature["geometry"])
        props = dict(feature.get("properties") or {})
        parts = list(geometry.geoms) if geometry.geom_type == "MultiPolygon" else [geometry]
        for part in parts:
            if not isinstance(part, Polygon):
                raise InputError(f"unsupported room geometry {geometry.geom_type}")
            extra = {k: v for k, v in props.items() if k not in RESERVED and k != "room"}
            rooms.append(Room(part, score=props.get("score"), level=_level(props.get("level")), properties=extra))
    return FloorPlan(rooms, metadata=dict(data.get("montescan") or {}))


def _level(value: Any) -> int | None:
    """A room's ``level`` property: None or an integer (an integral float such as 1.0 is accepted)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not float(value).is_integer():
        raise InputError(f"a room's level must be an integer, got {value!r}")
    return int(value)


def write_plan(plan: FloorPlan, path: str | Path) -> None:
    Path(path).write_text(json.dumps(plan_to_geojson(plan), indent=1))


def read_plan(path: str | Path) -> FloorPlan:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read GeoJSON floor plan {path}: {exc}") from exc
    return geojson_to_plan(data)
