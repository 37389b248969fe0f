"""Post-processing variants replayed on the same search results: room / corner / angle F1 per variant.

The pipeline runs once per scene (``--method``, default full); the rooms its search selected, with their
scores (``LevelResult.selected``, ``room_scores``), then go through ``services.floorplan.postprocess``
once per variant, so a post-processing change is measured on identical selections in seconds instead of
a new search per scene (the search's own noise left out). The first row, ``baseline``, is the pipeline's
configuration and reproduces its plans exactly. A variant sets ``PostprocessConfig`` fields,
``name:key=value[,key=value]``, e.g. ``tight:merge_px=3,tidy_px=1``.

    .venv/bin/python bench/postprocess.py --data DIR [--method full] [--iterations 500] [--seed 0]
        [--variant NAME:KEY=VALUE[,KEY=VALUE] ...] [--out PATH]

DIR is a simulator folder (``montescan sim``). Prints a table and writes
bench/results/postprocess_<data>.json (or ``--out``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import RESULTS, run_main  # noqa: E402
from bench.floorplan import find_scenes  # noqa: E402
from services.errors import InputError  # noqa: E402
from services.eval.floorplan import aggregate, evaluate_plan  # noqa: E402
from services.floorplan.pipeline import (  # noqa: E402
    FloorplanOptions,
    LevelResult,
    clean_selection,
    run_floorplan,
    with_method,
)
from services.floorplan.plan import FloorPlan, Room  # noqa: E402
from services.floorplan.postprocess import PostprocessConfig  # noqa: E402
from services.io.geojson import read_plan  # noqa: E402


def parse_variant(text: str) -> tuple[str, dict[str, Any]]:
    """``name:key=value,...`` as (name, PostprocessConfig overrides); InputError for unknown fields."""
    name, _, body = text.partition(":")
    fields = {f.name: f.type for f in dataclasses.fields(PostprocessConfig)}
    overrides: dict[str, Any] = {}
    for item in filter(None, body.split(",")):
        key, _, value = item.partition("=")
        if key not in fields or not value:
            raise InputError(f"variant {text!r}: {key!r} is not a PostprocessConfig field=value ({', '.join(fields)})")
        overrides[key] = value.lower() in ("1", "true", "yes") if fields[key] in (bool, "bool") else float(value)
    if not name:
        raise InputError(f"variant {text!r} has no name (NAME:KEY=VALUE)")
    return name, overrides


def replay(level: LevelResult, config: PostprocessConfig, regularise_deg: float, level_index: int | None) -> list[Room]:
    """The rooms that ``clean_selection`` (the pipeline's post-processing) makes of ``level``'s selection."""
    cleaned = clean_selection(
        level.selected, level.room_scores, level.evidence, level.density.transform, regularise_deg, config
    )
    return [Room(poly, score=level.room_scores[i], level=level_index) for poly, i in cleaned]


def run(
    data: Path, method: str, iterations: int, seed: int, variants: list[tuple[str, dict[str, Any]]]
) -> list[dict[str, Any]]:
    """One row per variant (``baseline`` first): the aggregate report over the scenes of ``data``."""
    options = with_method(FloorplanOptions(iterations=iterations, seed=seed), method)
    base = PostprocessConfig(regularise_deg=options.regularise_deg)
    configs = [("baseline", base), *((name, dataclasses.replace(base, **o)) for name, o in variants)]
    scores: dict[str, list] = {name: [] for name, _ in configs}
    for scan, truth in find_scenes(data):
        result = run_floorplan(scan, options)
        gt = read_plan(truth)
        multi = len(result.levels) > 1
        for name, config in configs:
            rooms = [
                room
                for level in result.levels
                for room in replay(level, config, options.regularise_deg, level.level if multi else None)
            ]
            scores[name].append(evaluate_plan(FloorPlan(rooms), gt, name=scan.stem))
        print(f"done: {scan.stem}", file=sys.stderr)
    rows = []
    for name, config in configs:
        report = aggregate(scores[name])
        rows.append({"variant": name, "config": dataclasses.asdict(config), "report": report.to_dict()})
    return rows


def format_rows(rows: list[dict[str, Any]]) -> str:
    lines = [
        f"{'variant':16s} {'room F1':>8s} {'corner F1':>10s} {'angle F1':>9s} {'pred rooms':>11s} {'pred verts':>11s}"
    ]
    for row in rows:
        r = row["report"]
        totals = r["totals"]
        lines.append(
            f"{row['variant']:16s} {100 * r['room']['f1']:8.1f} {100 * r['corner']['f1']:10.1f} "
            f"{100 * r['angle']['f1']:9.1f} {totals['pred_rooms']:11d} {totals['pred_vertices']:11d}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="simulator folder (montescan sim)")
    parser.add_argument("--method", default="full", choices=["classical", "dp", "mcts", "full"])
    parser.add_argument("--iterations", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variant", action="append", default=[], help="NAME:KEY=VALUE[,KEY=VALUE]")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    variants = [parse_variant(v) for v in args.variant]
    rows = run(args.data, args.method, args.iterations, args.seed, variants)
    print(format_rows(rows))
    out = args.out or RESULTS / f"postprocess_{args.data.name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    run_main(main, "bench/postprocess.py")
