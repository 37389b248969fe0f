"""``montescan eval PRED GT``: score predicted floor plans against ground truth (room / corner / angle)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "eval",
        help="score floor plans with the standard room / corner / angle metric",
        description=(
            "Score PRED against GT: two files or two folders (scenes paired by file stem). Formats: "
            ".geojson (MonteScan plans in metres; GT's montescan.transform gives the pixel frame), "
            "Structured3D .json {'rooms': ...} and .npy rings in pixels."
        ),
    )
    parser.add_argument("pred", type=Path, help="prediction file or folder")
    parser.add_argument("gt", type=Path, help="ground-truth file or folder")
    parser.add_argument(
        "--roomformer-filter",
        action="store_true",
        help="drop predicted rooms with < 4 corners or < 100 px² first, as RoomFormer's wrapper does",
    )
    parser.add_argument(
        "--size", type=int, nargs=2, default=(256, 256), metavar=("H", "W"), help="pixel frame of pixel-only inputs"
    )
    parser.add_argument("--per-scene", action="store_true", help="print one row per scene")
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the numbers as JSON to OUT")
    parser.set_defaults(func=run)


def _row(label: str, cells: list[str]) -> str:
    return f"{label:<12}" + "".join(f"{cell:>9}" for cell in cells)


def run(args: argparse.Namespace) -> int:
    from services.errors import InputError
    from services.eval.floorplan import ROOMFORMER_FILTER, aggregate
    from services.eval.inputs import evaluate_files, evaluate_folders

    options = dict(ROOMFORMER_FILTER) if args.roomformer_filter else {}
    size = tuple(args.size)
    if args.pred.is_dir() != args.gt.is_dir():
        raise InputError("PRED and GT must both be files or both be folders")
    missing: list[str] = []
    if args.gt.is_dir():
        scores, missing = evaluate_folders(args.pred, args.gt, size, **options)
    else:
        scores = [evaluate_files(args.pred, args.gt, size, **options)]
    report = aggregate(scores)

    def pct(value: float | None) -> str:
        return "-" if value is None else f"{100 * value:.1f}"

    if args.per_scene:
        print(_row("scene", ["room P", "room R", "corner P", "corner R", "angle P", "angle R", "IoU"]))
        for s in scores:
            values = [s.room_precision, s.room_recall, s.corner_precision, s.corner_recall]
            values += [s.angle_precision, s.angle_recall, s.mean_iou]
            print(_row(s.name, [pct(v) for v in values]))
        print()
    print(_row("metric", ["P", "R", "F1"]))
    for label, metric in (("room", report.room), ("corner", report.corner), ("angle", report.angle)):
        if metric is not None:
            print(_row(label, [pct(metric.precision), pct(metric.recall), pct(metric.f1)]))
    print(f"mean IoU {pct(report.mean_iou)}  over {report.scenes} scene(s)")
    print("totals: " + ", ".join(f"{key} {value:,}" for key, value in report.totals.items()))
    if missing:
        print(f"{len(missing)} scene(s) without a prediction scored 0: {', '.join(missing[:10])}")
    if args.json:
        per_scene = [
            {
                "scene": s.name,
                "gt_rooms": s.gt_rooms,
                "pred_rooms": s.pred_rooms,
                "correct_rooms": s.correct_rooms,
                "gt_vertices": s.gt_vertices,
                "pred_vertices": s.pred_vertices,
                "corner_hits": s.corner_hits,
                "angle_hits": s.angle_hits,
                "mean_iou": s.mean_iou,
            }
            for s in scores
        ]
        payload = {"report": report.to_dict(), "options": options, "missing": missing, "scenes": per_scene}
        try:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(payload, indent=1))
        except OSError as exc:
            raise InputError(f"cannot write {args.json}: {exc}") from exc
    return 0
