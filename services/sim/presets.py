"""Named simulator presets: what plans to draw and how to scan them."""

from __future__ import annotations

from dataclasses import dataclass, field

from services.errors import InputError
from services.sim.plans import PlanSpec
from services.sim.scan import ScanSpec


@dataclass(frozen=True)
class Preset:
    """A plan recipe, a scan recipe and where plans come from ("generated" or "structured3d")."""

    name: str
    description: str
    plan: PlanSpec = field(default_factory=PlanSpec)
    scan: ScanSpec = field(default_factory=ScanSpec)
    source: str = "generated"


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in [
        Preset(
            "s3d-like",
            "apartments (some with a corridor), Manhattan and axis-aligned, 3-15 rooms, light clutter",
            PlanSpec(families=(("apartment", 0.85), ("office", 0.15)), rooms=(3, 15)),
            ScanSpec(vary=0.5),
        ),
        Preset(
            "s3d-sparse",
            "the s3d-like apartments scanned with about a tenth of the points (30-50 k a storey): a sparse scanner",
            PlanSpec(families=(("apartment", 0.85), ("office", 0.15)), rooms=(3, 15)),
            ScanSpec(points=(30_000, 50_000), vary=0.5),
        ),
        Preset(
            "nonmanhattan",
            "walls at 30-60 degrees (at least one slanted wall per plan), half the floors rotated arbitrarily",
            PlanSpec(families=(("nonmanhattan", 1.0),), rooms=(3, 15), rotate=0.5),
            ScanSpec(vary=0.5),
        ),
        Preset(
            "hard",
            "heavy clutter, glass walls, windows, unscanned patches and rooms, low density, strong noise",
            PlanSpec(
                families=(("apartment", 0.4), ("office", 0.3), ("nonmanhattan", 0.3)),
                rooms=(3, 15),
                rotate=0.5,
                glass=0.12,
                window=0.6,
            ),
            ScanSpec(
                points=(80_000, 160_000),
                azimuths=512,
                furniture_per_room=4.0,
                skip_room=0.3,
                range_noise_m=(0.01, 0.004),
                max_range_m=15.0,
                misregistration=(0.5, 0.03),
                outliers=0.01,
                dropout_patches=2.0,
                return_rate=0.75,
                vary=0.3,
            ),
        ),
        Preset(
            "large",
            "large apartments and office floors with corridors, 15-25 rooms",
            PlanSpec(families=(("office", 0.6), ("apartment", 0.4)), rooms=(15, 25), rotate=0.3),
            ScanSpec(points=(450_000, 800_000), vary=0.5),
        ),
        Preset(
            "rings",
            "a ring corridor around two rooms (a room with a hole) and light wells inside large rooms",
            PlanSpec(families=(("rings", 1.0),), rooms=(6, 18), rotate=0.3, courtyard=1.0),
            ScanSpec(vary=0.5),
        ),
        Preset(
            "two-storey",
            "two storeys stacked with a floor slab between; ground-truth rooms carry their level",
            PlanSpec(families=(("apartment", 0.6), ("office", 0.4)), rooms=(3, 10), storeys=2, rotate=0.3),
            ScanSpec(points=(200_000, 320_000), vary=0.5),
        ),
        Preset(
            "s3d-plans",
            "the real Structured3D test plans (../shared/real_data/structured3d_test/gt), scanned",
            PlanSpec(families=(("structured3d", 1.0),), ceiling_m=(2.5, 3.2)),
            ScanSpec(vary=0.5),
            source="structured3d",
        ),
        Preset(
            "s3d-surface",
            "the real Structured3D test plans sampled evenly on every surface (no stations, no occlusion): "
            "a second scan model, as a point cloud sampled from a mesh",
            PlanSpec(families=(("structured3d", 1.0),), ceiling_m=(2.5, 3.2)),
            ScanSpec(points=(150_000, 300_000), vary=0.5, model="surface"),
            source="structured3d",
        ),
        Preset(
            "real-shapes",
            "apartments whose footprints are real Matterport3D room outlines (../shared/real_data/room_shapes)",
            PlanSpec(families=(("apartment", 1.0),), rooms=(3, 12), real_footprint=1.0, rotate=0.3),
            ScanSpec(vary=0.5),
            source="matterport",
        ),
    ]
}


def get_preset(name: str) -> Preset:
    """The preset called ``name``; InputError naming the known ones otherwise."""
    try:
        return PRESETS[name]
    except KeyError:
        raise InputError(f"unknown simulator preset {name!r}; known: {', '.join(PRESETS)}") from None
