"""``montescan floorplan SCAN -o plan.geojson``: MonteFloor on a point cloud, density or occupancy map."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("floorplan", help="reconstruct a floor plan (GeoJSON in metres) from a scan")
    parser.add_argument("scan", type=Path, help="point cloud (ply, las/laz, e57, pcd, npy, bin, xyz) or map image")
    parser.add_argument("-o", "--output", type=Path, required=True, help="GeoJSON file to write")
    parser.add_argument("--preview", type=Path, help="PNG of the density map with the rooms drawn over it")
    parser.add_argument("--iterations", type=int, default=None, help="MCTS iterations N (default: settings, 500)")
    parser.add_argument("--seconds", type=float, default=None, help="wall-clock budget of the search")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", choices=("full", "mcts", "dp", "classical"), default="full")
    parser.add_argument("--up-axis", choices=("x", "y", "z", "-x", "-y", "-z"), default=None)
    parser.add_argument("--units", choices=("m", "cm", "mm", "ft", "in"), default="m", help="point cloud units")
    parser.add_argument("--resolution", type=float, default=None, help="metres per pixel of the density map")
    parser.add_argument("--map-yaml", type=Path, default=None, help="ROS map.yaml of an occupancy map image")
    parser.add_argument("--kind", choices=("pointcloud", "density", "occupancy"), default=None, help="input kind")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def summary_lines(result) -> list[str]:
    """A short human summary: rooms, area, time per stage."""
    plan = result.plan
    stats = result.stats
    lines = [
        f"rooms: {len(plan.rooms)}   area: {plan.area_m2:.2f} m2   "
        f"map: {result.density.transform.width}x{result.density.transform.height} px at "
        f"{result.density.transform.metres_per_pixel:.4f} m/px",
        f"segments: {stats.get('segments')}   proposals: {stats.get('proposals')}   groups: {stats.get('groups', '-')}"
        f"   iterations: {stats.get('iterations', 0)}   score: {stats.get('score', '-')}",
        "time: " + "  ".join(f"{k} {v:.2f}s" for k, v in result.timings.items()),
    ]
    for i, room in enumerate(plan.rooms):
        lines.append(f"  room {i}: {room.area_m2:7.2f} m2  {room.vertices:3d} vertices  score {room.score}")
    return lines


def run(args: argparse.Namespace) -> int:
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from services.floorplan.pipeline import FloorplanOptions, render_preview, run_floorplan
    from services.io.geojson import write_plan
    from services.settings import get_settings

    settings = get_settings()
    options = FloorplanOptions(
        iterations=args.iterations if args.iterations is not None else settings.mcts_iterations,
        seconds=args.seconds,
        seed=args.seed,
        method=args.method,
        up_axis=args.up_axis,
        units=args.units,
        resolution_m=args.resolution,
        map_yaml=args.map_yaml,
        input_kind=args.kind,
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
    if args.preview:
        args.preview.parent.mkdir(parents=True, exist_ok=True)
        args.preview.write_bytes(render_preview(result))
    for line in summary_lines(result):
        print(line)
    print(f"wrote {args.output}" + (f" and {args.preview}" if args.preview else ""))
    return 0
