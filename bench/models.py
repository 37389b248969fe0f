"""Benchmark of the learned parts: held-out scores, inference time, and the classical stand-ins.

    .venv/bin/python bench/models.py [--scenes 20] [--seed 7000000] [--threads 1]

Metric network: RMSE / Spearman of predicted vs true IoU on fresh simulated scenes, the share of
perturbed plans the ground-truth plan beats, ms per call (forward, and forward + backward w.r.t. F).
Segmenter: proposal recall (IoU >= 0.7) and precision on fresh simulated scenes, on occupancy-like
renderings of them and on the real occupancy maps of ../shared/real_data (LGPL, Fraunhofer IPA,
academic and non-commercial use; skipped when absent), against the classical segmenter.
Prints a table and writes bench/results/models.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from models.metric import load_metric_network  # noqa: E402
from models.scenes import Scene, occupancy_like, occupancy_scene, simulated_scenes  # noqa: E402
from models.segmenter import instances_from_maps, load_segmenter, predict_maps  # noqa: E402
from models.train_metric import evaluate, ranking_set, validation_set  # noqa: E402
from models.train_segmenter import proposal_scores  # noqa: E402

REAL_MAPS = ROOT.parent / "shared" / "real_data" / "occupancy_maps"


def time_ms(fn, repeats: int = 20) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1000


def bench_metric(scenes: list[Scene]) -> dict:
    network = load_metric_network("cpu")
    scores = evaluate(network, validation_set(scenes, 8, 11), ranking_set(scenes, 16, 12))
    density = torch.rand(1, 1, 256, 256)
    index = torch.randint(0, 8, (1, 1, 256, 256)).float()

    def forward() -> None:
        with torch.no_grad():
            network(density, index)

    def backward() -> None:
        f = index.clone().requires_grad_(True)
        network(density, f).sum().backward()

    scores["ms_forward_256"] = time_ms(forward)
    scores["ms_forward_backward_256"] = time_ms(backward)
    return scores


def classical_masks(scene: Scene, known_free: np.ndarray | None) -> list[np.ndarray]:
    from services.floorplan.evidence import compute_evidence
    from services.floorplan.segments import ClassicalSegmenter

    evidence = compute_evidence(scene.density, scene.metres_per_pixel, known_free=known_free)
    return [segment.mask for segment in ClassicalSegmenter()(evidence)]


def learned_masks(scene: Scene) -> list[np.ndarray]:
    network = load_segmenter("cpu")
    interior, boundary = predict_maps(scene.density, network, scene.metres_per_pixel)
    return instances_from_maps(interior, boundary, min_area_px=max(1, int(0.6 / scene.metres_per_pixel**2)))


def score_segmenters(scenes: list[Scene], known_free: list[np.ndarray | None]) -> dict:
    out = {}
    for name, fn in (("learned", lambda s, k: learned_masks(s)), ("classical", classical_masks)):
        found = rooms = matched = segments = 0
        start = time.perf_counter()
        for scene, free in zip(scenes, known_free, strict=True):
            f, m, n = proposal_scores(fn(scene, free), scene.masks)
            found, matched, segments, rooms = found + f, matched + m, segments + n, rooms + len(scene.masks)
        out[name] = {
            "recall": found / max(1, rooms),
            "precision": matched / max(1, segments),
            "rooms": rooms,
            "segments": segments,
            "ms_per_map": (time.perf_counter() - start) / max(1, len(scenes)) * 1000,
        }
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=7_000_000, help="fresh simulator seed (training uses 0 and 1e6)")
    parser.add_argument("--preset", default="s3d-like")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    scenes = simulated_scenes(args.preset, args.scenes, seed=args.seed)
    results: dict = {"preset": args.preset, "scenes": args.scenes, "seed": args.seed}
    results["metric"] = bench_metric(scenes)
    results["segmenter_sim"] = score_segmenters(scenes, [None] * len(scenes))
    rng = np.random.default_rng(args.seed)
    occupancy = [occupancy_like(scene, rng) for scene in scenes]
    results["segmenter_occupancy_like"] = score_segmenters(occupancy, [None] * len(occupancy))
    if REAL_MAPS.is_dir():
        import cv2

        for variant in ("", "_furnitures"):
            real, free = [], []
            for gt in sorted(REAL_MAPS.glob("*_gt_segmentation.png")):
                name = gt.name.removesuffix("_gt_segmentation.png")
                path = REAL_MAPS / f"{name}{variant}.png"
                real.append(occupancy_scene(path, gt))
                free.append(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) >= 250)
            results[f"segmenter_real{variant or '_plain'}"] = score_segmenters(real, free)
    else:
        print(f"real occupancy maps absent ({REAL_MAPS}): skipped")
    try:
        import services.floorplan.pipeline  # noqa: F401

        results["pipeline"] = "pipeline exists; learned-vs-classical end-to-end comparison not wired here yet"
    except ImportError:
        results["pipeline"] = "services.floorplan.pipeline does not exist yet: no end-to-end comparison"
    m = results["metric"]
    print(f"metric network ({args.scenes} fresh {args.preset} scenes)")
    print(f"  RMSE {m['rmse']:.4f}  Spearman {m['spearman']:.4f}  GT beats perturbed {m['gt_beats_perturbed']:.4f}")
    print(f"  ms/call 256x256: forward {m['ms_forward_256']:.2f}, forward+backward {m['ms_forward_backward_256']:.2f}")
    print(
        f"{'segmenter data':32s} {'method':10s} {'recall':>7s} {'prec.':>7s} {'rooms':>6s} {'segs':>6s} {'ms/map':>8s}"
    )
    for key, value in results.items():
        if key.startswith("segmenter_"):
            for method, s in value.items():
                print(
                    f"{key:32s} {method:10s} {s['recall']:7.3f} {s['precision']:7.3f} {s['rooms']:6d} "
                    f"{s['segments']:6d} {s['ms_per_map']:8.0f}"
                )
    print(results["pipeline"])
    out = ROOT / "bench" / "results" / "models.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
