"""Benchmark of floor-plan methods side by side: room / corner / angle P, R, F1, mean IoU, time, memory.

Data: a folder of simulated scenes (``scene_XXXXX.ply`` scan + ``scene_XXXXX.geojson`` truth, as
``services.sim.dataset.write_dataset`` and ``montescan sim`` write them), simulated into a
temporary folder when ``--data`` is not given; optionally the real occupancy maps of
``../shared/real_data/occupancy_maps`` (``--real-maps``; room metric, mean IoU and Bormann scores
against ``NAME_gt_segmentation.png``; LGPL, academic and non-commercial use, Fraunhofer IPA),
skipped with a message when absent. Maps are given to the pipeline at their 0.05 m/px.

Methods (``--methods``, comma separated): ``classical`` (watershed + one DP polygon per segment),
``dp`` (the paper's Douglas-Peucker baseline: all proposals, no search), ``mcts`` (MCTS without
refinement), ``full`` (MCTS with refinement), and ``oracle`` (returns the ground truth: a check of
the harness itself, scores ~100). A pipeline method takes ``+seg``, ``+metric`` or ``+learned`` to run
with the learned room segmenter, the metric network or both (``full+learned``), side by side with the
classical stand-ins. Scores use ``services.eval`` in the truth's 256 x 256 frame.

Time: wall-clock seconds per scene (median, p90). Memory: peak growth of the resident set size
during one scene (max over scenes; NumPy, PyTorch and Python allocations alike).

    .venv/bin/python bench/floorplan.py [--preset NAME] [--count 20] [--seed 0] [--data DIR]
        [--methods classical,dp,mcts,full] [--iterations 500] [--seconds S] [--real-maps [DIR]] [--out PATH]

Prints a table and writes bench/results/floorplan_<preset>.json (or ``--out``).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import RESULTS, ROOT, max_rss_bytes, run_main, seconds_summary, timed  # noqa: E402
from services.errors import InputError  # noqa: E402
from services.eval.floorplan import SceneScore, aggregate, evaluate_masks, evaluate_plan  # noqa: E402
from services.eval.masks import labels_from_masks, rasterise, room_labels_from_png  # noqa: E402
from services.eval.segmentation import bormann_scores  # noqa: E402
from services.floorplan.plan import FloorPlan, Room  # noqa: E402
from services.floorplan.transform import PixelTransform  # noqa: E402
from services.io.geojson import read_plan  # noqa: E402

Method = Callable[[Path], FloorPlan]
DEFAULT_METHODS = ("classical", "dp", "mcts", "full")
SCAN_SUFFIXES = (".ply", ".las", ".laz", ".e57", ".pcd", ".xyz", ".txt", ".bin", ".npy")
REAL_MAPS = ROOT.parent / "shared" / "real_data" / "occupancy_maps"
MAP_RESOLUTION_M = 0.05  # the occupancy maps' resolution (their README)
PAPER_NOTE = (
    "Paper numbers for orientation (Structured3D, not these inputs), P/R: "
    "MonteFloor room 0.96/0.94, corner 0.89/0.77, angle 0.86/0.75; "
    "Floor-SP room 0.89/0.88, corner 0.81/0.73, angle 0.80/0.72."
)


# -- methods ------------------------------------------------------------------------------------
LEARNED_VARIANTS = {
    "seg": ("learned", "classical"),
    "metric": ("classical", "network"),
    "learned": ("learned", "network"),
}


def pipeline_method(name: str, iterations: int, seed: int, **extra: Any) -> Method:
    """A method of ``services.floorplan.pipeline`` (imported lazily) as ``scene_path -> FloorPlan``;
    ``name``: a base method, optionally ``+seg``, ``+metric`` or ``+learned`` (the learned room segmenter,
    metric network or both, ``models.parts``); ``extra``: further FloorplanOptions (e.g. ``resolution_m``)."""
    base, _, variant = name.partition("+")
    settings = {
        "classical": {"method": "classical", "search": False, "refine": False},
        "dp": {"method": "dp", "search": False, "refine": False},
        "mcts": {"method": "mcts", "search": True, "refine": False},
        "full": {"method": "full", "search": True, "refine": True},
    }[base]
    segmenter, metric = LEARNED_VARIANTS[variant] if variant else ("classical", "classical")

    def run(scene: Path) -> FloorPlan:
        from models.parts import learned_parts
        from services.floorplan.pipeline import FloorplanOptions, run_floorplan

        parts = learned_parts(segmenter, metric)
        options = FloorplanOptions(iterations=iterations, seed=seed, **settings, **extra, **parts)
        return run_floorplan(scene, options).plan

    return run


def oracle(scene: Path) -> FloorPlan:
    """The ground truth beside the scene (``.geojson``; for a map, its traced segmentation PNG)."""
    truth = scene.with_suffix(".geojson")
    if truth.is_file():
        return read_plan(truth)
    segmentation = scene.with_name(scene.stem.removesuffix("_furnitures") + "_gt_segmentation.png")
    return _plan_from_labels(room_labels_from_png(segmentation), _map_transform(segmentation))


def build_methods(names: list[str], iterations: int, seed: int, **extra: Any) -> dict[str, Method]:
    """The method table for ``names`` (see the module doc); ``extra`` goes to the pipeline's options."""
    table: dict[str, Method] = {}
    for name in names:
        if name == "oracle":
            table[name] = oracle
        elif name.partition("+")[0] in DEFAULT_METHODS and name.partition("+")[2] in ("", *LEARNED_VARIANTS):
            table[name] = pipeline_method(name, iterations, seed, **extra)
        else:
            raise InputError(
                f"unknown method {name!r}; choose from {', '.join((*DEFAULT_METHODS, 'oracle'))}, "
                f"optionally with +{', +'.join(LEARNED_VARIANTS)} (learned parts)"
            )
    return table


# -- data ---------------------------------------------------------------------------------------
def find_scenes(folder: Path) -> list[tuple[Path, Path]]:
    """(scan, truth) pairs of a simulator folder: each ``STEM.geojson`` with a scan file of the same stem."""
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder")
    pairs = []
    for truth in sorted(folder.glob("*.geojson")):
        scans = [truth.with_suffix(s) for s in SCAN_SUFFIXES if truth.with_suffix(s).is_file()]
        if scans:
            pairs.append((scans[0], truth))
    if not pairs:
        raise InputError(f"{folder}: no scenes (STEM.geojson with a scan such as STEM.ply)")
    return pairs


def simulate(preset: str, count: int, seed: int, out: Path) -> None:
    """Write ``count`` simulated scenes of ``preset`` into ``out`` (``services.sim``, imported lazily)."""
    try:
        from services.sim.dataset import write_dataset
    except ImportError as exc:
        raise InputError(f"the simulator is not available ({exc}); pass --data DIR with scenes") from exc
    write_dataset(preset, count, seed, out)


# -- runs ---------------------------------------------------------------------------------------
@dataclass
class Run:
    """One method on one data set: per-scene scores, seconds, peak memory and failures."""

    method: str
    data: str
    scores: list[SceneScore] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    peak_bytes: int = 0
    failures: list[str] = field(default_factory=list)
    bormann: list[dict[str, float]] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        report = aggregate(self.scores).to_dict() if self.scores else None
        result: dict[str, Any] = {
            "method": self.method,
            "data": self.data,
            "scenes": len(self.scores),
            "report": report,
            "seconds": seconds_summary(self.seconds),
            "peak_memory_mib": self.peak_bytes / 2**20,
            "failures": self.failures,
        }
        if self.bormann:
            result["bormann"] = {
                "recall": float(np.mean([b["recall"] for b in self.bormann])),
                "precision": float(np.mean([b["precision"] for b in self.bormann])),
            }
        return result


def _call(method: Method, scene: Path, run: Run) -> FloorPlan | None:
    try:
        plan, seconds, peak = timed(method, scene)
    except Exception as exc:  # a method crashing on one scene is a result to report, not the end of the run
        run.failures.append(f"{scene.name}: {type(exc).__name__}: {exc}")
        return None
    run.seconds.append(seconds)
    run.peak_bytes = max(run.peak_bytes, peak)
    return plan


def run_scenes(name: str, method: Method, scenes: list[tuple[Path, Path]], label: str) -> Run:
    """Score ``method`` on simulated scenes; a failed scene scores as an empty prediction."""
    run = Run(name, label)
    for scan, truth in scenes:
        gt = read_plan(truth)
        plan = _call(method, scan, run)
        run.scores.append(evaluate_plan(plan or FloorPlan([]), gt, name=scan.stem))
    return run


def _map_transform(png: Path) -> PixelTransform:
    """The map pixel frame at 0.05 m/px with y up, origin at the bottom-left pixel (the pipeline's image frame)."""
    from PIL import Image

    with Image.open(png) as image:
        width, height = image.size
    return PixelTransform(0.0, (height - 1) * MAP_RESOLUTION_M, MAP_RESOLUTION_M, width, height)


def _plan_from_labels(labels: np.ndarray, transform: PixelTransform) -> FloorPlan:
    """Rooms traced from a label map (contours through boundary pixel centres, with holes) as a plan in metres."""
    import cv2
    from shapely.geometry import Polygon

    rooms = []
    for value in range(1, int(labels.max()) + 1):
        mask = (labels == value).astype(np.uint8)
        contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
        for k, contour in enumerate(contours):
            if hierarchy[0][k][3] >= 0 or len(contour) < 3:
                continue  # a hole, or a sliver
            holes, child = [], hierarchy[0][k][2]
            while child >= 0:
                if len(contours[child]) >= 3:
                    holes.append(transform.to_metres(contours[child][:, 0].astype(np.float64)))
                child = hierarchy[0][child][0]
            exterior = transform.to_metres(contour[:, 0].astype(np.float64))
            rooms.append(Room(Polygon(exterior, holes)))
    return FloorPlan(rooms, {"transform": transform.to_dict()})


def _frame_of(plan: FloorPlan, fallback: PixelTransform) -> PixelTransform:
    stored = plan.metadata.get("transform")
    if stored:
        transform = PixelTransform.from_dict(stored)
        if (transform.width, transform.height) == (fallback.width, fallback.height):
            return transform
    return fallback


def run_maps(name: str, method: Method, maps: list[Path]) -> Run:
    """Room metric, mean IoU and Bormann scores of ``method`` on occupancy maps (truth: segmentation PNGs)."""
    run = Run(name, "real occupancy maps")
    for png in maps:
        gt_png = png.with_name(png.stem.removesuffix("_furnitures") + "_gt_segmentation.png")
        gt_labels = room_labels_from_png(gt_png)
        frame = _map_transform(gt_png)
        plan = _call(method, png, run) or FloorPlan([])
        transform = _frame_of(plan, frame)
        size = (frame.height, frame.width)
        pred = []
        for room in plan.rooms:
            rings = [room.polygon.exterior, *room.polygon.interiors]
            pixels = [np.rint(transform.to_pixels(np.asarray(r.coords)[:, :2])).astype(np.int64)[:-1] for r in rings]
            pred.append(rasterise(pixels, size))
        run.scores.append(evaluate_masks(pred, gt_labels, name=png.stem))
        pred_labels = labels_from_masks(pred, size)
        run.bormann.append(bormann_scores(pred_labels, gt_labels).to_dict())
    return run


def find_maps(folder: Path, furnitures: bool) -> list[Path]:
    """The occupancy maps of ``folder`` that have a ``_gt_segmentation.png``."""
    maps = []
    for gt in sorted(folder.glob("*_gt_segmentation.png")):
        stem = gt.name.removesuffix("_gt_segmentation.png")
        png = folder / f"{stem}{'_furnitures' if furnitures else ''}.png"
        if png.is_file():
            maps.append(png)
    return maps


# -- output -------------------------------------------------------------------------------------
def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


def format_table(rows: list[dict[str, Any]]) -> str:
    """One line per (method, data): P/R/F1 in percent, mean IoU, seconds per scene, peak MiB, failures."""
    header = (
        f"{'method':<10} {'data':<20} {'n':>3}  {'room P/R/F1':<17} {'corner P/R/F1':<17} {'angle P/R/F1':<17} "
        f"{'mIoU':>5}  {'s med':>7} {'s p90':>7} {'s max':>7} {'MiB':>7} {'fail':>4}"
    )
    lines = [header, "-" * len(header)]
    for row in rows:
        report = row["report"] or {}
        cells = []
        for key in ("room", "corner", "angle"):
            metric = report.get(key)
            cells.append("/".join(_pct(metric[k]) for k in ("precision", "recall", "f1")) if metric else "-")
        if "bormann" in row:
            cells[1] = f"Bormann R {_pct(row['bormann']['recall'])}"
            cells[2] = f"Bormann P {_pct(row['bormann']['precision'])}"
        seconds = row["seconds"]
        timing = [f"{seconds[k]:.2f}" if seconds[k] is not None else "-" for k in ("median", "p90", "max")]
        lines.append(
            f"{row['method']:<10} {row['data'][:20]:<20} {row['scenes']:>3}  {cells[0]:<17} {cells[1]:<17} "
            f"{cells[2]:<17} {_pct(report.get('mean_iou')):>5}  {timing[0]:>7} {timing[1]:>7} {timing[2]:>7} "
            f"{row['peak_memory_mib']:>7.1f} {len(row['failures']):>4}"
        )
    return "\n".join(lines)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="s3d-like", help="simulator preset (services/sim/presets.py)")
    parser.add_argument("--count", type=int, default=20, help="simulated scenes when --data is not given")
    parser.add_argument("--seed", type=int, default=0, help="simulator and search seed")
    parser.add_argument("--data", type=Path, help="folder of simulated scenes (STEM.ply + STEM.geojson)")
    parser.add_argument("--methods", default=",".join(DEFAULT_METHODS), help="comma-separated method names")
    parser.add_argument("--iterations", type=int, default=500, help="MCTS iterations per scene")
    parser.add_argument("--seconds", type=float, help="wall-clock budget of each run (FloorplanOptions.seconds)")
    parser.add_argument(
        "--real-maps",
        nargs="?",
        type=Path,
        const=REAL_MAPS,
        help="also score real occupancy maps (default ../shared/real_data/occupancy_maps)",
    )
    parser.add_argument("--furnitures", action="store_true", help="use the maps with furniture clutter")
    parser.add_argument("--no-sim", action="store_true", help="skip simulated scenes (e.g. only --real-maps)")
    parser.add_argument("--out", type=Path, help="JSON output (default bench/results/floorplan_<preset>.json)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.count < 1 or args.iterations < 1:
        raise InputError("--count and --iterations must be >= 1")
    names = [m.strip() for m in args.methods.split(",") if m.strip()]
    budget = {} if args.seconds is None else {"seconds": args.seconds}
    methods = build_methods(names, args.iterations, args.seed, **budget)
    map_methods = build_methods(names, args.iterations, args.seed, resolution_m=MAP_RESOLUTION_M, **budget)
    rows: list[dict[str, Any]] = []
    notes: list[str] = []
    with tempfile.TemporaryDirectory(prefix="montescan-bench-") as tmp:
        scenes: list[tuple[Path, Path]] = []
        label = ""
        if not args.no_sim:
            folder = args.data
            if folder is None:
                folder = Path(tmp)
                simulate(args.preset, args.count, args.seed, folder)
            scenes = find_scenes(folder)
            label = args.data.name if args.data else f"sim {args.preset}"
        maps: list[Path] = []
        if args.real_maps is not None:
            if args.real_maps.is_dir():
                maps = find_maps(args.real_maps, args.furnitures)
            if not maps:
                notes.append(f"real maps skipped: no maps with a _gt_segmentation.png in {args.real_maps}")
        for name, method in methods.items():
            if scenes:
                rows.append(run_scenes(name, method, scenes, label).summary())
                print(f"done: {name} on {len(scenes)} scene(s)", file=sys.stderr)
            if maps:
                rows.append(run_maps(name, map_methods[name], maps).summary())
                print(f"done: {name} on {len(maps)} real map(s)", file=sys.stderr)
    print(format_table(rows))
    for row in rows:
        for failure in row["failures"][:3]:
            print(f"failure ({row['method']}, {row['data']}): {failure}")
    for note in notes:
        print(note)
    if maps:
        print("real maps: no corner truth; the corner/angle columns show Bormann recall/precision.")
    print(PAPER_NOTE)
    out = args.out or RESULTS / f"floorplan_{args.preset}.json"
    payload = {
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "platform": platform.platform(),
        "python": platform.python_version(),
        "max_rss_mib": max_rss_bytes() / 2**20,
        "rows": rows,
        "notes": notes,
        "paper": PAPER_NOTE,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(payload, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    run_main(main, "bench/floorplan.py")
