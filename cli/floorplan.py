"""``montescan floorplan SCAN -o plan.geojson``: MonteFloor on a point cloud, density or occupancy map.

A point cloud of several storeys gives one GeoJSON whose rooms carry ``level`` (0 at the bottom) and
one preview per level (``plan_L0.png``, ``plan_L1.png``, ... beside ``--preview plan.png``).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("floorplan", help="reconstruct a floor plan (GeoJSON in metres) from a scan")
    parser.add_argument("scan", type=Path, help="point cloud (ply, las/laz, e57, pcd, npy, bin, xyz) or map image")
    parser.add_argument("-o", "--output", type=Path, required=True, help="GeoJSON file to write")
    parser.add_argument(
        "--preview",
        type=Path,
        help="PNG of the density map with the rooms drawn over it; a scan of several storeys writes one per "
        "level instead, named after it with _L0, _L1, ... (plan.png -> plan_L0.png, plan_L1.png)",
    )
    parser.add_argument("--iterations", type=int, default=None, help="MCTS iterations N (default: settings, 500)")
    parser.add_argument(
        "--seconds",
        type=float,
        default=None,
        help="wall-clock budget of the whole run, reading the input included; the search gets what the stages "
        "before it leave (default: MONTESCAN_MCTS_SECONDS, 90)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", choices=("full", "mcts", "dp", "classical"), default="full")
    parser.add_argument(
        "--segmenter", choices=("classical", "learned"), default="classical", help="room segments (models/cards)"
    )
    parser.add_argument(
        "--metric", choices=("classical", "network"), default="classical", help="the metric f of the objective"
    )
    parser.add_argument("--up-axis", choices=("x", "y", "z", "-x", "-y", "-z"), default=None)
    parser.add_argument("--units", choices=("m", "cm", "mm", "ft", "in"), default="m", help="point cloud units")
    parser.add_argument("--resolution", type=float, default=None, help="metres per pixel of the density map")
    parser.add_argument("--map-yaml", type=Path, default=None, help="ROS map.yaml of an occupancy map image")
    parser.add_argument("--kind", choices=("pointcloud", "density", "occupancy"), default=None, help="input kind")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def _map_line(density) -> str:
    t = density.transform
    return f"map: {t.width}x{t.height} px at {t.metres_per_pixel:.4f} m/px"


def summary_lines(result) -> list[str]:
    """A short human summary: rooms, area (per level on several storeys), time per stage."""
    plan = result.plan
    stats = result.stats
    levels = result.levels if len(result.levels) > 1 else []
    head = f"rooms: {len(plan.rooms)}   area: {plan.area_m2:.2f} m2   "
    lines = [head + (f"levels: {len(levels)}" if levels else _map_line(result.density))]
    lines += [
        f"segments: {stats.get('segments')}   proposals: {stats.get('proposals')}   groups: {stats.get('groups', '-')}"
        f"   iterations: {stats.get('iterations', 0)}   score: {stats.get('score', '-')}",
        "time: " + "  ".join(f"{k} {v:.2f}s" for k, v in result.timings.items()),
    ]
    index = 0
    for level in levels or [None]:
        rooms = plan.rooms if level is None else level.plan.rooms
        if level is not None:
            heights = "" if level.floor_z is None else f"floor {level.floor_z:.2f} m  ceiling {level.ceiling_z:.2f} m  "
            lines.append(
                f"level {level.level}: {heights}rooms: {len(rooms)}   area: {level.plan.area_m2:.2f} m2   "
                + _map_line(level.density)
            )
        for room in rooms:
            lines.append(f"  room {index}: {room.area_m2:7.2f} m2  {room.vertices:3d} vertices  score {room.score}")
            index += 1
    return lines


def preview_paths(path: Path, levels: int) -> list[Path]:
    """Where the previews go: ``path`` for one level, ``stem_L0.suffix``, ``stem_L1.suffix``, ... for several."""
    if levels <= 1:
        return [path]
    return [path.with_name(f"{path.stem}_L{k}{path.suffix or '.png'}") for k in range(levels)]


def run(args: argparse.Namespace) -> int:
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from models.parts import learned_parts
    from services.floorplan.pipeline import FloorplanOptions, render_preview, run_floorplan
    from services.io.geojson import write_plan
    from services.settings import get_settings

    settings = get_settings()
    options = FloorplanOptions(
        iterations=args.iterations if args.iterations is not None else settings.mcts_iterations,
        seconds=args.seconds if args.seconds is not None else settings.mcts_seconds,
        seed=args.seed,
        method=args.method,
        up_axis=args.up_axis,
        units=args.units,
        resolution_m=args.resolution,
        map_yaml=args.map_yaml,
        input_kind=args.kind,
        **learned_parts(args.segmenter, args.metric),
    )
    if args.quiet:
        result = run_floorplan(args.scan, options)
    else:
        columns = (TextColumn("{task.fields[stage]:<11}"), BarColumn(), TextColumn("{task.description}"))
        with Progress(*columns, TimeElapsedColumn(), transient=True) as bar:
            task = bar.add_task("", total=1.0, stage="start")

            def update(p) -> None:
                bar.update(task, completed=p.fraction, description=p.message, stage=p.stage)

            result = run_floorplan(args.scan, options, update)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    write_plan(result.plan, args.output)
    previews = []
    if args.preview:
        args.preview.parent.mkdir(parents=True, exist_ok=True)
        levels = [level.level for level in result.levels] or [None]
        previews = preview_paths(args.preview, len(levels))
        for path, level in zip(previews, levels, strict=True):
            path.write_bytes(render_preview(result, level=level))
    for line in summary_lines(result):
        print(line)
    print(f"wrote {args.output}" + (" and " + ", ".join(str(p) for p in previews) if previews else ""))
    return 0
