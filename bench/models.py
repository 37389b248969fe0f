"""Benchmark of the learned parts: held-out scores, inference time, and the classical stand-ins.

    .venv/bin/python bench/models.py [--scenes 12] [--seed 7000000] [--threads 1] [--segmenter-only | --metric-only]
        [--metric-weights PATH]

Metric network: RMSE / Spearman of predicted vs true IoU on fresh simulated scenes, the share of
perturbed plans the ground-truth plan beats, ms per call (forward, and forward + backward w.r.t. F).
Segmenter: proposal recall (IoU >= 0.7) and precision, learned (``LearnedSegmenter``, as the pipeline
calls it) against the classical segmenter, on the same evidence: fresh simulated scans loaded by the
pipeline (``load_input``: density framing, wall and top-band extents from the points; evidence as
``run_floorplan`` computes it), occupancy-like renderings of the same plans at the pipeline's
resolution, and the real occupancy maps of ../shared/real_data read by the pipeline's reader (LGPL,
Fraunhofer IPA, academic and non-commercial use; skipped when absent).
Prints a table and writes bench/results/models.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from models.metric import load_metric_network  # noqa: E402
from models.scenes import (  # noqa: E402
    Scene,
    occupancy_like,
    occupancy_scene,
    pipeline_view,
    plan_to_pixels,
    simulated_scenes,
)
from models.segmenter import LearnedSegmenter  # noqa: E402
from models.train_metric import evaluate, ranking_set, scenes_for, validation_set  # noqa: E402
from models.train_segmenter import proposal_scores  # noqa: E402

REAL_MAPS = ROOT.parent / "shared" / "real_data" / "occupancy_maps"


def time_ms(fn, repeats: int = 20) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1000


def bench_metric(scenes: list[Scene], weights: Path | None = None) -> dict:
    """Held-out scores of the metric network (the shipped one unless ``weights`` names another file) on ``scenes``
    as it sees them (``scenes_for``: an evidence network gets the scans as the pipeline loads them, at its
    working resolution)."""
    network = load_metric_network("cpu", path=weights)
    scenes = scenes_for(network, scenes)
    scores = evaluate(network, validation_set(scenes, 8, 11), ranking_set(scenes, 16, 12))
    scores["inputs"] = "evidence" if network.evidence_channels > 1 else "density"
    density = torch.rand(1, network.evidence_channels, 256, 256)
    index = torch.randint(0, 8, (1, 1, 256, 256)).float()

    def forward() -> None:
        with torch.no_grad():
            network(density, index)

    def backward() -> None:
        f = index.clone().requires_grad_(True)
        network(density, f).sum().backward()

    scores["ms_forward_256"] = time_ms(forward)
    scores["ms_forward_backward_256"] = time_ms(backward)
    if hasattr(network, "encode"):  # the pipeline's call (EvidenceMetric): evidence features cached per window
        with torch.no_grad():
            features = network.encode(density)

        def cached_backward() -> None:
            f = index.clone().requires_grad_(True)
            network.parts(features, f, maps=density)[0].sum().backward()

        scores["ms_cached_forward_backward_256"] = time_ms(cached_backward)
    return scores


@dataclass
class MapCase:
    """A map as the pipeline loads it (``load_input``), its evidence and the ground-truth rooms."""

    scene: Scene
    evidence: object


def sim_cases(preset: str, count: int, seed: int) -> list[MapCase]:
    """Fresh simulator scans read by the pipeline (density map framing, wall extent from the points)."""
    from services.floorplan.evidence import compute_evidence
    from services.floorplan.pipeline import FloorplanOptions, load_input
    from services.sim import generate_scene

    cases = []
    for index in range(count):
        sim_scene = generate_scene(preset, seed, index)
        loaded = load_input(sim_scene.points, FloorplanOptions())
        dmap = loaded.density
        mpp = dmap.transform.metres_per_pixel
        plan = sim_scene.plan
        plan.rooms = [room for room in plan.rooms if room.level in (None, 0)]
        scene = Scene(dmap.image, plan_to_pixels(plan, dmap.transform), mpp, name=f"{preset}-{seed}-{index}")
        evidence = compute_evidence(
            dmap.image, mpp, loaded.known_free, wall_extent=loaded.wall_extent, upper_extent=loaded.upper_extent
        )
        cases.append(MapCase(scene, evidence))
    return cases


def map_cases(scenes: list[Scene]) -> list[MapCase]:
    from services.floorplan.evidence import compute_evidence

    return [MapCase(s, compute_evidence(s.density, s.metres_per_pixel, s.free)) for s in scenes]


def score_segmenters(cases: list[MapCase]) -> dict:
    """Proposal recall / precision of the learned segmenter (as the pipeline calls it) and the classical one."""
    from services.floorplan.segments import ClassicalSegmenter

    out = {}
    for name, segmenter in (("learned", LearnedSegmenter(device="cpu")), ("classical", ClassicalSegmenter())):
        found = rooms = matched = segments = 0
        start = time.perf_counter()
        for case in cases:
            masks = [segment.mask for segment in segmenter(case.evidence)]
            f, m, n = proposal_scores(masks, case.scene.masks)
            found, matched, segments, rooms = found + f, matched + m, segments + n, rooms + len(case.scene.masks)
        out[name] = {
            "recall": found / max(1, rooms),
            "precision": matched / max(1, segments),
            "rooms": rooms,
            "segments": segments,
            "ms_per_map": (time.perf_counter() - start) / max(1, len(cases)) * 1000,
        }
    return out


def bench_pipeline(preset: str, count: int, seed: int, iterations: int, seconds: float) -> dict:
    """Room / corner F1 of the pipeline with learned parts against the classical stand-ins, same scans."""
    from services.eval.floorplan import evaluate_scene
    from services.floorplan.metric import NetworkMetric
    from services.floorplan.pipeline import FloorplanOptions, run_floorplan
    from services.sim import generate_scene

    network = load_metric_network("cpu")
    variants = {
        "classical": {},
        "learned segmenter": {"segmenter": LearnedSegmenter(device="cpu")},
        "learned metric": {"metric": NetworkMetric(network)},
        "learned both": {"segmenter": LearnedSegmenter(device="cpu"), "metric": NetworkMetric(network)},
    }
    out: dict = {}
    if network.evidence_channels > 1 and not hasattr(NetworkMetric, "bind"):
        # An evidence network needs the map's Evidence (models.metric.EvidenceMetric); NetworkMetric
        # does not hand it over yet, so the learned-metric variants cannot run end to end.
        print("pipeline: NetworkMetric cannot feed an evidence metric network yet: learned-metric variants skipped")
        del variants["learned metric"], variants["learned both"]
    for name, parts in variants.items():
        scores, start = [], time.perf_counter()
        for index in range(count):
            sim_scene = generate_scene(preset, seed, index)
            options = FloorplanOptions(iterations=iterations, seconds=seconds, device="cpu", **parts)
            result = run_floorplan(sim_scene.points, options)
            transform = result.density.transform
            pred = [transform.to_pixels(np.asarray(r.polygon.exterior.coords)[:-1]) for r in result.plan.rooms]
            gt = [transform.to_pixels(np.asarray(r.polygon.exterior.coords)[:-1]) for r in sim_scene.plan.rooms]
            scores.append(evaluate_scene(pred, gt, size=(transform.height, transform.width)))
        p = float(np.mean([sc.room_precision for sc in scores]))
        r = float(np.mean([sc.room_recall for sc in scores]))
        cp = float(np.mean([sc.corner_precision for sc in scores]))
        cr = float(np.mean([sc.corner_recall for sc in scores]))
        out[name] = {
            "room_precision": p,
            "room_recall": r,
            "room_f1": 2 * p * r / (p + r) if p + r else 0.0,
            "corner_f1": 2 * cp * cr / (cp + cr) if cp + cr else 0.0,
            "seconds_per_scene": (time.perf_counter() - start) / max(1, count),
        }
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=12)
    parser.add_argument("--seed", type=int, default=7_000_000, help="fresh simulator seed (training uses 0 and 1e6)")
    parser.add_argument("--preset", default="s3d-like")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--pipeline-scenes", type=int, default=2, help="scenes of the end-to-end comparison (0: skip)")
    parser.add_argument("--iterations", type=int, default=30, help="MCTS iterations of the end-to-end comparison")
    parser.add_argument("--seconds", type=float, default=15.0, help="search time limit per scene")
    parser.add_argument("--furnitures", action="store_true", help="also the real maps with furniture drawn in")
    parser.add_argument("--segmenter-only", action="store_true", help="only the segmenter's proposal scores")
    parser.add_argument("--metric-only", action="store_true", help="only the metric network's scores")
    parser.add_argument("--metric-weights", type=Path, default=None, help="metric weights file (default: shipped)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "models.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    scenes = simulated_scenes(args.preset, args.scenes, seed=args.seed)
    results: dict = {"preset": args.preset, "scenes": args.scenes, "seed": args.seed}
    if not args.segmenter_only:
        results["metric"] = bench_metric(scenes, args.metric_weights)
        print("metric", json.dumps(results["metric"]), flush=True)
    if not args.metric_only:
        bench_segmenters(args, scenes, results)
    if args.pipeline_scenes > 0 and not (args.segmenter_only or args.metric_only):
        results["pipeline"] = bench_pipeline(
            args.preset, args.pipeline_scenes, args.seed, args.iterations, args.seconds
        )
    print_results(args, results)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    return 0


def bench_segmenters(args: argparse.Namespace, scenes: list[Scene], results: dict) -> None:
    results["segmenter_sim"] = score_segmenters(sim_cases(args.preset, args.scenes, args.seed))
    print("segmenter_sim", json.dumps(results["segmenter_sim"]), flush=True)
    rng = np.random.default_rng(args.seed)
    results["segmenter_occupancy_like"] = score_segmenters(
        map_cases([occupancy_like(pipeline_view(s), rng) for s in scenes])
    )
    if REAL_MAPS.is_dir():
        for variant in ("", "_furnitures") if args.furnitures else ("",):
            real = []
            for gt in sorted(REAL_MAPS.glob("*_gt_segmentation.png")):
                name = gt.name.removesuffix("_gt_segmentation.png")
                real.append(occupancy_scene(REAL_MAPS / f"{name}{variant}.png", gt))
            key = f"segmenter_real{variant or '_plain'}"
            results[key] = score_segmenters(map_cases(real))
            print(key, json.dumps(results[key]), flush=True)
    else:
        print(f"real occupancy maps absent ({REAL_MAPS}): skipped")


def print_results(args: argparse.Namespace, results: dict) -> None:
    if "metric" in results:
        m = results["metric"]
        print(f"metric network ({args.scenes} fresh {args.preset} scenes)")
        print(f"  RMSE {m['rmse']:.4f}  Spearman {m['spearman']:.4f}  GT beats perturbed {m['gt_beats_perturbed']:.4f}")
        print(
            f"  ms/call 256x256: forward {m['ms_forward_256']:.2f}, forward+backward {m['ms_forward_backward_256']:.2f}"
        )
        if "ms_cached_forward_backward_256" in m:
            print(f"  forward+backward on cached evidence features: {m['ms_cached_forward_backward_256']:.2f} ms")
    if any(key.startswith("segmenter_") for key in results):
        print(
            f"{'segmenter data':32s} {'method':10s} {'recall':>7s} {'prec.':>7s} {'rooms':>6s} {'segs':>6s} "
            f"{'ms/map':>8s}"
        )
    for key, value in results.items():
        if key.startswith("segmenter_"):
            for method, s in value.items():
                print(
                    f"{key:32s} {method:10s} {s['recall']:7.3f} {s['precision']:7.3f} {s['rooms']:6d} "
                    f"{s['segments']:6d} {s['ms_per_map']:8.0f}"
                )
    if "pipeline" in results:
        print(f"pipeline ({args.pipeline_scenes} scenes, {args.iterations} iterations): room P / R / F1, corner F1, s")
        for name, v in results["pipeline"].items():
            print(
                f"  {name:18s} {v['room_precision']:.3f} / {v['room_recall']:.3f} / {v['room_f1']:.3f}  "
                f"{v['corner_f1']:.3f}  {v['seconds_per_scene']:.1f}"
            )


if __name__ == "__main__":
    sys.exit(main())
