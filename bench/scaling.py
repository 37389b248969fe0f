"""How the floor-plan pipeline's time grows with the number of rooms and the floor area.

Scenes: simulated scans of the presets ``s3d-like`` (3-15 rooms) and ``large`` (15-25 rooms), office
floors of 30-60 rooms (the simulator's ``office`` family with ``PlanSpec(rooms=(30, 60))``, made here
without a preset), and the real occupancy maps of ``../shared/real_data/occupancy_maps`` (LGPL,
academic and non-commercial use, Fraunhofer IPA; given at their 0.05 m/px; skipped with a message
when absent). Per scene and method: ground-truth rooms, floor area (m2, sum of the truth's rooms),
map size (pixels), segments, proposals, sub-games (groups), the per-stage seconds of
``FloorplanResult.timings`` with the warm start (``fit``, part of ``search``), milliseconds per MCTS
iteration (search without the warm start), the wall-clock total and the process CPU seconds (steadier
on a shared machine). Scenes are generated before timing.

Growth: per method, the least-squares slope ``b`` of log(total seconds) against log(rooms), log(area)
and log(map pixels), i.e. time ~ x^b, with R^2 and the number of scenes: over all scenes, the
simulated ones and the real maps.

Threads: ``--threads`` goes to ``FloorplanOptions.threads`` (torch intra-op threads during a run,
default 1 as in the pipeline). On 2 cores shared with other jobs, two threads made the same "full"
run on Freiburg52_scan at N = 100 take 113 s instead of 11 s (CPU time as high as the wall time: the
threads spin while they wait for each other), so timings with several threads measure the neighbours.

Memory: the process's address space is capped (``--max-memory-gb``, default 12) so that a run that
needs more fails with an error row instead of waking the kernel's OOM killer on a shared machine
("full" on office_g asked for 5.4 GB in one tensor of the soft rasteriser and was OOM-killed at 24 GB;
with the edge band, ``FloorplanObjective.render_band``, it needs under 3 GB).

    .venv/bin/python bench/scaling.py [--methods classical,full] [--iterations 500] [--count 4]
        [--large-count 2] [--office-count 2] [--maps Freiburg52_scan | NAME,NAME | all | none]
        [--furnitures] [--seconds S] [--threads 1] [--max-memory-gb 12] [--seed 0] [--out PATH]

The default run took 100 s on 2 shared cores. Prints a table and writes
bench/results/scaling.json (or ``--out``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import RESULTS, ROOT, run_main  # noqa: E402
from services.errors import InputError  # noqa: E402

REAL_MAPS = ROOT.parent / "shared" / "real_data" / "occupancy_maps"
MAP_RESOLUTION_M = 0.05  # the occupancy maps' resolution (their README)
DEFAULT_MAPS = ("Freiburg52_scan",)  # lab_c_scan alone took 392 s with "full" at N = 500 (2 shared cores)
GROWTH_AXES = ("rooms_gt", "area_m2", "pixels")
SUBSETS = {
    "all": lambda row: True,
    "simulated": lambda row: row["kind"] != "real map",
    "real maps": lambda row: row["kind"] == "real map",
}
OFFICE_ROOMS = (30, 60)
OFFICE_POINTS = (1_000_000, 1_600_000)  # about the point density of the "large" preset


@dataclass
class Scene:
    """One input: ``source`` (N, 3) points in metres or a map path; truth ``rooms`` and ``area_m2``."""

    name: str
    kind: str
    source: np.ndarray | Path
    rooms: int
    area_m2: float
    options: dict[str, Any] = field(default_factory=dict)


# -- scenes -------------------------------------------------------------------------------------
def preset_scenes(preset: str, count: int, seed: int) -> list[Scene]:
    """Scenes 0..count-1 of a simulator preset."""
    from services.sim.scene import generate_scene

    scenes = []
    for index in range(count):
        scene = generate_scene(preset, seed, index)
        scenes.append(Scene(f"{preset}/{index}", preset, scene.points, len(scene.plan.rooms), scene.plan.area_m2))
    return scenes


def office_scenes(count: int, seed: int) -> list[Scene]:
    """Office floors of ``OFFICE_ROOMS`` rooms (corridors, L or rectangular footprints), scanned."""
    from services.sim.plans import PlanSpec
    from services.sim.presets import Preset
    from services.sim.scan import ScanSpec, scan_building
    from services.sim.scene import scene_rng, simulate_building

    preset = Preset(
        "office-floor",
        f"office floors of {OFFICE_ROOMS[0]}-{OFFICE_ROOMS[1]} rooms",
        PlanSpec(families=(("office", 1.0),), rooms=OFFICE_ROOMS),
        ScanSpec(points=OFFICE_POINTS, vary=0.5),
    )
    scenes = []
    for index in range(count):
        building = simulate_building(preset, scene_rng(preset.name, seed, index, 0))
        points, _ = scan_building(building, preset.scan, scene_rng(preset.name, seed, index, 1))
        plan = building.floorplan()
        scenes.append(Scene(f"office-floor/{index}", "office-floor", points, len(plan.rooms), plan.area_m2))
    return scenes


def map_scenes(folder: Path, names: list[str] | None, furnitures: bool) -> tuple[list[Scene], list[str]]:
    """The occupancy maps ``names`` (None: all) with a ``_gt_segmentation.png`` in ``folder``; notes on skips."""
    from services.eval.masks import room_labels_from_png

    if not folder.is_dir():
        return [], [f"real maps skipped: {folder} is absent"]
    available = sorted(p.name.removesuffix("_gt_segmentation.png") for p in folder.glob("*_gt_segmentation.png"))
    wanted = available if names is None else names
    scenes, notes = [], []
    for name in wanted:
        png = folder / f"{name}{'_furnitures' if furnitures else ''}.png"
        truth = folder / f"{name}_gt_segmentation.png"
        if name not in available or not png.is_file():
            notes.append(f"real map {name} skipped: no {png.name} with a ground truth in {folder}")
            continue
        labels = room_labels_from_png(truth)
        rooms = len(np.unique(labels[labels > 0]))
        area = float((labels > 0).sum()) * MAP_RESOLUTION_M**2
        scenes.append(Scene(png.stem, "real map", png, rooms, area, {"resolution_m": MAP_RESOLUTION_M}))
    return scenes, notes


# -- runs ---------------------------------------------------------------------------------------
def run_scene(scene: Scene, method: str, args: argparse.Namespace) -> dict[str, Any]:
    """One pipeline run: sizes, counts, per-stage seconds, wall and CPU seconds (or the error)."""
    from services.floorplan.pipeline import FloorplanOptions, run_floorplan

    options = FloorplanOptions(
        method=method,
        iterations=args.iterations,
        seconds=args.seconds,
        seed=args.seed,
        threads=args.threads,
        **scene.options,
    )
    row: dict[str, Any] = {
        "scene": scene.name,
        "kind": scene.kind,
        "method": method,
        "rooms_gt": scene.rooms,
        "area_m2": round(scene.area_m2, 2),
    }
    start, cpu = time.perf_counter(), time.process_time()
    try:
        result = run_floorplan(scene.source, options)
    except Exception as exc:  # a run failing on one scene (input, memory) is a result to report, not the end
        row["error"] = f"{type(exc).__name__}: {str(exc)[:200]}"
        return row
    height, width = result.density.image.shape
    row.update(
        wall_s=round(time.perf_counter() - start, 3),
        cpu_s=round(time.process_time() - cpu, 3),
        map_px=[int(height), int(width)],
        pixels=int(height * width),
        metres_per_pixel=round(result.density.transform.metres_per_pixel, 5),
        segments=result.stats.get("segments"),
        proposals=result.stats.get("proposals"),
        groups=result.stats.get("groups"),
        iterations_run=result.stats.get("iterations"),
        evaluations=result.stats.get("evaluations"),
        refinements=result.stats.get("refinements"),
        rooms_found=len(result.plan.rooms),
        vertices_found=sum(room.vertices for room in result.plan.rooms),
        timings={**result.timings, "fit": result.stats.get("fit_s", 0.0)},
    )
    return row


def fit_growth(rows: list[dict[str, Any]], x_key: str) -> dict[str, Any] | None:
    """Slope b (time ~ x^b) of log total seconds on log ``x_key`` by least squares, with R^2; None below 3 scenes."""
    ok = [r for r in rows if "error" not in r and r[x_key] and r["timings"]["total"]]
    points = [(r[x_key], r["timings"]["total"]) for r in ok]
    x = np.log(np.array([p[0] for p in points], dtype=np.float64))
    y = np.log(np.array([p[1] for p in points], dtype=np.float64))
    if len(points) < 3 or np.ptp(x) == 0:
        return None
    slope, intercept = np.polyfit(x, y, 1)
    residual = y - (slope * x + intercept)
    r2 = 1.0 - float(residual @ residual) / max(float(((y - y.mean()) ** 2).sum()), 1e-12)
    return {"slope": round(float(slope), 3), "r2": round(r2, 3), "n": len(points)}


# -- output -------------------------------------------------------------------------------------
def format_table(rows: list[dict[str, Any]]) -> str:
    """One line per (scene, method): sizes, counts and seconds per stage."""
    header = (
        f"{'scene':<24} {'method':<9} {'rooms':>5} {'m2':>7} {'map px':>11} {'seg':>4} {'prop':>5} {'grp':>4} "
        f"{'dens':>6} {'segs':>6} {'props':>6} {'fit':>6} {'search':>7} {'ms/it':>6} {'post':>6} {'total':>7} "
        f"{'cpu':>7} {'found':>5}"
    )
    lines = [header, "-" * len(header)]
    for r in rows:
        head = f"{r['scene'][:24]:<24} {r['method']:<9} {r['rooms_gt']:>5} {r['area_m2']:>7.1f}"
        if "error" in r:
            lines.append(f"{head}  error: {r['error']}")
            continue
        t = r["timings"]
        cells = [f"{t[k]:.2f}" if k in t else "-" for k in ("density", "segments", "proposals", "fit", "search")]
        size = f"{r['map_px'][0]}x{r['map_px'][1]}"
        counts = [("-" if r[k] is None else str(r[k])) for k in ("segments", "proposals", "groups")]
        per_it = "-"
        if r["iterations_run"] and "search" in t:
            per_it = f"{1000 * (t['search'] - t['fit']) / r['iterations_run']:.0f}"
        lines.append(
            f"{head} {size:>11} {counts[0]:>4} {counts[1]:>5} {counts[2]:>4} {cells[0]:>6} {cells[1]:>6} "
            f"{cells[2]:>6} {cells[3]:>6} {cells[4]:>7} {per_it:>6} {t['postprocess']:>6.2f} {t['total']:>7.2f} "
            f"{r['cpu_s']:>7.2f} {r['rooms_found']:>5}"
        )
    return "\n".join(lines)


def format_fits(fits: dict[str, dict[str, dict[str, Any]]]) -> str:
    """Per method and subset of scenes: the slope b against each axis (or '-' below 3 scenes)."""
    lines = ["growth of the total time, t ~ x^b (least squares on log-log; R^2; scenes):"]
    for method, by_subset in fits.items():
        for subset, by_x in by_subset.items():
            cells = []
            for x_key, fit in by_x.items():
                text = f"b={fit['slope']:.2f} (R2 {fit['r2']:.2f}, n={fit['n']})" if fit else "-"
                cells.append(f"{x_key} {text:<22}")
            lines.append(f"  {method:<9} {subset:<10} " + " ".join(cells).rstrip())
    return "\n".join(lines)


def write_json(path: Path, payload: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=1))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", default="classical,full", help="comma-separated pipeline methods")
    parser.add_argument("--iterations", type=int, default=500, help="MCTS iterations N per scene")
    parser.add_argument("--seconds", type=float, help="the pipeline's search budget per scene (default: none)")
    parser.add_argument("--count", type=int, default=4, help="s3d-like scenes (3-15 rooms)")
    parser.add_argument("--large-count", type=int, default=2, help="large scenes (15-25 rooms)")
    parser.add_argument("--office-count", type=int, default=2, help="simulated office floors (30-60 rooms)")
    parser.add_argument(
        "--maps",
        default=",".join(DEFAULT_MAPS),
        help="real occupancy maps by name (comma separated), 'all' or 'none'",
    )
    parser.add_argument("--maps-dir", type=Path, default=REAL_MAPS, help="folder of the real occupancy maps")
    parser.add_argument("--furnitures", action="store_true", help="use the maps with furniture clutter")
    parser.add_argument("--seed", type=int, default=0, help="simulator and search seed")
    parser.add_argument("--threads", type=int, default=1, help="torch threads during each run (module doc)")
    parser.add_argument(
        "--max-memory-gb",
        type=float,
        default=12.0,
        help="address-space limit of this process: a run that needs more fails with an error row (0: none)",
    )
    parser.add_argument("--out", type=Path, help="JSON output (default bench/results/scaling.json)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.iterations < 1 or args.threads < 1 or min(args.count, args.large_count, args.office_count) < 0:
        raise InputError("--iterations and --threads must be >= 1 and the scene counts >= 0")
    from services.floorplan.pipeline import METHODS

    if args.max_memory_gb > 0:
        limit = int(args.max_memory_gb * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (limit, resource.getrlimit(resource.RLIMIT_AS)[1]))
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise InputError(f"unknown methods {unknown}; choose from {', '.join(METHODS)}")
    started = time.perf_counter()
    load_before = os.getloadavg()
    scenes = preset_scenes("s3d-like", args.count, args.seed) + preset_scenes("large", args.large_count, args.seed)
    scenes += office_scenes(args.office_count, args.seed)
    notes: list[str] = []
    if args.maps != "none":
        names = None if args.maps == "all" else [n.strip() for n in args.maps.split(",") if n.strip()]
        found, notes = map_scenes(args.maps_dir, names, args.furnitures)
        scenes += found
    if not scenes:
        raise InputError("no scenes: every count is 0 and no real map was found")
    print(f"{len(scenes)} scene(s) ready in {time.perf_counter() - started:.1f} s", file=sys.stderr)
    out = args.out or RESULTS / "scaling.json"
    payload: dict[str, Any] = {
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "torch_threads": args.threads,
        "load_average": {"before": load_before},
        "rows": [],
        "notes": notes,
    }
    rows = payload["rows"]
    for method in methods:
        for scene in scenes:
            row = run_scene(scene, method, args)
            rows.append(row)
            write_json(out, payload)  # partial results survive an interrupted run
            print(format_table([row]).splitlines()[-1], file=sys.stderr)
    fits = {
        method: {
            subset: {x: fit_growth([r for r in rows if r["method"] == method and keep(r)], x) for x in GROWTH_AXES}
            for subset, keep in SUBSETS.items()
            if any(r["method"] == method and keep(r) for r in rows)
        }
        for method in methods
    }
    print(format_table(rows))
    print(format_fits(fits))
    for note in notes:
        print(note)
    load_after = os.getloadavg()
    print(
        f"load average {load_before[0]:.1f} before, {load_after[0]:.1f} after, on {os.cpu_count()} cores; "
        f"torch threads {args.threads}"
    )
    payload["load_average"]["after"] = load_after
    payload.update(seconds=round(time.perf_counter() - started, 1), fits=fits)
    write_json(out, payload)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    run_main(main, "bench/scaling.py")
