"""``montescan demo``: simulate one small scan, reconstruct its floor plan, write GeoJSON + preview to out/."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("demo", help="simulate a scan, run MonteFloor on it, write out/ (make run)")
    parser.add_argument("--preset", default="s3d-like", help="simulator preset (default s3d-like)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--index", type=int, default=0, help="scene index within the preset")
    parser.add_argument("--iterations", type=int, default=None, help="MCTS iterations N (default: settings, 500)")
    parser.add_argument("--method", choices=("full", "mcts", "dp", "classical"), default="full")
    parser.add_argument("--out", type=Path, default=Path("out"), help="output folder")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cli.floorplan import summary_lines
    from services.floorplan.pipeline import FloorplanOptions, render_preview, run_floorplan
    from services.io.geojson import write_plan
    from services.settings import get_settings
    from services.sim.scene import generate_scene

    scene = generate_scene(args.preset, args.seed, args.index)
    print(f"simulated {args.preset} scene {args.index}: {len(scene.points)} points, {len(scene.plan.rooms)} rooms")
    iterations = args.iterations if args.iterations is not None else get_settings().mcts_iterations
    result = run_floorplan(scene.points, FloorplanOptions(iterations=iterations, method=args.method, seed=args.seed))
    args.out.mkdir(parents=True, exist_ok=True)
    plan_path, preview_path = args.out / "demo_plan.geojson", args.out / "demo_preview.png"
    write_plan(result.plan, plan_path)
    write_plan(scene.plan, args.out / "demo_truth.geojson")
    preview_path.write_bytes(render_preview(result))
    for line in summary_lines(result):
        print(line)
    from services.eval.floorplan import evaluate_plan

    score = evaluate_plan(result.plan, scene.plan, transform=scene.eval_transform)
    summary = {
        "room_precision": round(score.room_precision, 3),
        "room_recall": round(score.room_recall, 3),
        "corner_precision": round(score.corner_precision or 0.0, 3),
        "corner_recall": round(score.corner_recall or 0.0, 3),
        "angle_precision": round(score.angle_precision or 0.0, 3),
        "angle_recall": round(score.angle_recall or 0.0, 3),
    }
    print("against the simulated truth:", json.dumps(summary))
    print(f"wrote {plan_path}, {preview_path} and {args.out / 'demo_truth.geojson'}")
    return 0
