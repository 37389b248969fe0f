"""Indoor scene and scan simulators (deterministic under a seed).

Library API (metres everywhere; z up; ground-truth rooms are interior free space, as Structured3D):

- ``simulate_plan(preset, rng, *, index=0) -> FloorPlan``: ground truth only, ~20 ms a plan.
- ``simulate_building(preset, rng, *, index=0) -> Building``: storeys with room polygons, doors,
  windows, glass walls, ceiling heights; ``Building.floorplan()`` gives the FloorPlan.
- ``scan_plan(building_or_floorplan, rng, preset="s3d-like") -> (xyz (N, 3) float32, rgb (N, 3) uint8)``:
  ray-cast scan from stations with occlusion, noise, clutter, misregistration and outliers (or, for a
  preset whose ``ScanSpec.model`` is "surface", every surface sampled evenly without occlusion); a bare
  FloorPlan is scanned with walls = the gaps between its rooms.
- ``generate_scene(preset, seed, index, *, scan=None) -> SimScene(points, colors, plan, eval_transform,
  building, ...)``: scene ``index`` depends on (preset, seed, index) only; ``eval_transform`` is the
  paper's 256 x 256 frame of ``density_map(points, size=256)``, also in ``plan.metadata["transform"]``;
  ``scan`` (a ``ScanSpec``) overrides the preset's scanner, e.g. ``replace(get_preset(p).scan,
  points=(40_000, 60_000))`` for fast training data.
- ``write_dataset(preset, count, seed, out_dir, *, density=False, workers=1) -> dict``: files
  ``scene_XXXXX.ply`` / ``.geojson`` (/ ``_density.npy``) and ``index.json``.
- ``PRESETS`` / ``get_preset(name)``: s3d-like, s3d-sparse (a tenth of the points), nonmanhattan, hard, large,
  rings, two-storey,
  s3d-plans (real Structured3D test plans), s3d-surface (the same plans, surface-sampled: a second scan
  model), real-shapes (real Matterport3D outlines); the last three raise InputError when
  ``../shared/real_data`` is absent.

Modules: ``shapes`` (footprints, polygon helpers), ``plans`` (partition, walls, doors), ``clutter``
(furniture, stations), ``scan`` (ray casting), ``surface`` (surface sampling), ``sources`` (real plans),
``presets``, ``scene``, ``dataset``.
"""

from services.sim.dataset import write_dataset
from services.sim.plans import Building, Storey
from services.sim.presets import PRESETS, Preset, get_preset
from services.sim.scan import ScanSpec
from services.sim.scene import SimScene, generate_scene, scan_plan, scene_rng, simulate_building, simulate_plan

__all__ = [
    "PRESETS",
    "Building",
    "Preset",
    "ScanSpec",
    "SimScene",
    "Storey",
    "generate_scene",
    "get_preset",
    "scan_plan",
    "scene_rng",
    "simulate_building",
    "simulate_plan",
    "write_dataset",
]
