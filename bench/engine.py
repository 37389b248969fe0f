"""Engine benchmark: rasteriser speed (bounding boxes vs full image vs edge band) and search quality.

    .venv/bin/python bench/engine.py [--games 100] [--repeats 20]

Prints tables and writes bench/results/engine.json. Single-threaded (torch.set_num_threads(1)).
"""

from __future__ import annotations

import argparse
import json
import math
import random
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from services.engine.game import Game, Proposal  # noqa: E402
from services.engine.mcts import SearchConfig, mcts  # noqa: E402
from services.engine.render import coverage, rasterize_boxes, rasterize_full  # noqa: E402
from services.engine.toy_games import ToyObjective, brute_force, make_toy_game  # noqa: E402


def plan(rooms: int, size: int, seed: int = 0, vertices: int = 8) -> list[list[torch.Tensor]]:
    """``rooms`` octagon-like rooms on a grid covering a size x size image."""
    gen = torch.Generator().manual_seed(seed)
    cols = math.ceil(math.sqrt(rooms))
    rows = math.ceil(rooms / cols)
    cell_w, cell_h = size / cols, size / rows
    out = []
    for k in range(rooms):
        cx, cy = (k % cols + 0.5) * cell_w, (k // cols + 0.5) * cell_h
        ang = torch.linspace(0, 2 * math.pi, vertices + 1)[:-1] + 0.1 * torch.rand(vertices, generator=gen)
        rad = (0.35 + 0.1 * torch.rand(vertices, generator=gen))[:, None] * torch.tensor([cell_w, cell_h])
        out.append([(torch.tensor([cx, cy]) + rad * torch.stack([ang.cos(), ang.sin()], 1)).requires_grad_()])
    return out


def time_call(fn, repeats: int) -> float:
    """Median wall time of one call in ms (robust to other load on a shared machine)."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1000.0


def time_min(fn, repeats: int) -> float:
    """Fastest of ``repeats`` calls in ms (the unloaded cost)."""
    fn()
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best * 1000.0


def bench_render(repeats: int) -> dict:
    polys = plan(12, 256)
    target = torch.zeros(256, 256)

    def bbox() -> None:
        (coverage(rasterize_boxes(polys, 256, 256)) - target).abs().sum().backward()

    def naive() -> None:
        (rasterize_full(polys, 256, 256).sum(0) - target).abs().sum().backward()

    def bbox_forward() -> None:
        with torch.no_grad():
            coverage(rasterize_boxes(polys, 256, 256))

    res = {
        "plan": "12 rooms x 8 vertices, 256x256, forward + backward",
        "bbox_ms": time_call(bbox, repeats),
        "naive_ms": time_call(naive, max(3, repeats // 5)),
        "bbox_min_ms": time_min(bbox, repeats),
        "naive_min_ms": time_min(naive, max(3, repeats // 5)),
        "bbox_forward_only_ms": time_call(bbox_forward, repeats),
    }
    res["speedup"] = res["naive_ms"] / res["bbox_ms"]
    res["speedup_min"] = res["naive_min_ms"] / res["bbox_min_ms"]
    res["edge_band_ms"] = time_call(lambda: band(polys, 256), repeats)
    res["edge_band_speedup"] = res["bbox_ms"] / res["edge_band_ms"]
    big = plan(40, 1500)
    boxes = rasterize_boxes(big, 1500, 1500)
    held = sum(c.numel() for _, c, _, _ in boxes.blocks)
    res["large"] = {
        "plan": "40 rooms x 8 vertices, 1500x1500, forward + backward",
        "bbox_ms": time_call(lambda: coverage(rasterize_boxes(big, 1500, 1500)).sum().backward(), 2),
        "edge_band_ms": time_call(lambda: band(big, 1500), 2),
        "mask_elements_held": held,
        "dense_elements": 40 * 1500 * 1500,
    }
    res["large"]["edge_band_speedup"] = res["large"]["bbox_ms"] / res["large"]["edge_band_ms"]
    return res


def band(polys: list[list[torch.Tensor]], size: int) -> None:
    """Forward + backward of the coverage with the soft winding only within 4 px of the edges."""
    coverage(rasterize_boxes(polys, size, size, edge_band=4.0)).sum().backward()


def greedy(toy) -> tuple[float, int]:
    """Level by level, take the move that maximises the partial selection's score."""
    objective = ToyObjective(toy.unary, toy.pair)
    game, state = toy.game, toy.game.initial_state()
    evals = 0
    while True:
        moves = game.legal_moves(state)
        if not moves:
            break
        scored = []
        for m in moves:
            nxt = game.step(state, m)
            scored.append((-objective.scoring_loss(game.selection(nxt), None), m))
            evals += 1
        state = game.step(state, max(scored, key=lambda t: t[0])[1])
    return -objective.scoring_loss(game.selection(state), None), evals


def random_search(toy, evaluations: int, seed: int) -> tuple[float, int]:
    """Best of ``evaluations`` uniform random games; evaluations until that best was first seen."""
    rng = random.Random(seed)
    objective = ToyObjective(toy.unary, toy.pair)
    best, at = -math.inf, 0
    for k in range(evaluations):
        state = toy.game.initial_state()
        while moves := toy.game.legal_moves(state):
            state = toy.game.step(state, rng.choice(moves))
        score = -objective.scoring_loss(toy.game.selection(state), None)
        if score > best:
            best, at = score, k + 1
    return best, at


#: Search variants compared in the table: the paper's defaults and an option mix.
VARIANTS = {
    "mcts": {},
    "mcts-paper": {"rollout_policy": "random", "neighbourhood_fraction": 0.0},
    "mcts-no-neighbourhood": {"neighbourhood_fraction": 0.0},
}


def bench_search(games: int) -> dict:
    rows: dict[str, list] = {name: [] for name in (*VARIANTS, "greedy", "random")}
    mcts_time = 0.0
    for seed in range(games):
        toy = make_toy_game(seed)
        opt = brute_force(toy)
        for name, options in VARIANTS.items():
            start = time.perf_counter()
            config = SearchConfig(iterations=500, seed=seed, **options)
            result = mcts(toy.game, ToyObjective(toy.unary, toy.pair), config)
            if name == "mcts":
                mcts_time += time.perf_counter() - start
            trace = result.stats.score_trace
            first = next((i + 1 for i, s in enumerate(trace) if s >= result.score - 1e-12), len(trace))
            rows[name].append((abs(result.score - opt) < 1e-9, first, result.stats.evaluations))
        score, evals = greedy(toy)
        rows["greedy"].append((abs(score - opt) < 1e-9, evals, evals))
        score, at = random_search(toy, 500, seed)
        rows["random"].append((abs(score - opt) < 1e-9, at, 500))
    out: dict = {}
    for name, r in rows.items():
        out[name] = {
            "optimum_rate": sum(x[0] for x in r) / len(r),
            "mean_evaluations_to_best": sum(x[1] for x in r) / len(r),
            "mean_evaluations": sum(x[2] for x in r) / len(r),
        }
    out["mcts"]["ms_per_iteration"] = mcts_time / (500 * games) * 1000.0
    out["games"] = games
    out["variants"] = VARIANTS
    return out


class CoverageObjective:
    """Floor-plan-like objective: L1 between the selected rooms' coverage and a target mask."""

    def __init__(self, target: torch.Tensor):
        self.target = target

    def refinement_loss(self, proposals, params):
        if not proposals:
            return self.target.sum()
        cov = coverage(rasterize_boxes([ps for ps in params], *self.target.shape))
        return (cov - self.target).abs().sum() / 1000.0

    scoring_loss = refinement_loss


def bench_refined_search(refine_steps: int) -> dict:
    """N = 500 with refinement on a 12-room 256x256 game (3 perturbed variants per room)."""
    truth = plan(12, 256, seed=1)
    with torch.no_grad():
        target = coverage(rasterize_boxes([[r[0].detach()] for r in truth], 256, 256))
    gen = torch.Generator().manual_seed(2)
    props = []
    for lv, room in enumerate(truth):
        for k, sigma in enumerate((1.0, 3.0, 6.0)):
            noisy = room[0].detach() + sigma * torch.randn(room[0].shape, generator=gen)
            props.append(Proposal(id=10 * lv + k, level=lv, params=[noisy]))
    game, objective = Game(props), CoverageObjective(target)
    out = {}
    for k, share in ((0, False), (refine_steps, False), (1, True)):
        config = SearchConfig(
            iterations=500, refine_steps=k, learning_rate=0.3, final_refine_steps=20, share_refined=share, seed=0
        )
        start = time.perf_counter()
        result = mcts(game, objective, config)
        out[f"K={k}" + (" shared" if share else "")] = {
            "seconds": time.perf_counter() - start,
            "score": result.score,
            "evaluations": result.stats.evaluations,
            "cache_hits": result.stats.cache_hits,
            "adam_steps": result.stats.refinements,
            "stop_reason": result.stats.stop_reason,
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--games", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--refine-steps", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    render = bench_render(args.repeats)
    print("Rasteriser (single thread)")
    print(f"  {render['plan']}, ms per call, median (fastest):")
    print(f"    bbox  {render['bbox_ms']:8.2f} ({render['bbox_min_ms']:.2f})")
    print(f"    naive {render['naive_ms']:8.2f} ({render['naive_min_ms']:.2f})")
    print(f"    ratio naive / bbox {render['speedup']:.1f}x ({render['speedup_min']:.1f}x)")
    print(f"    bbox forward only (no grad) {render['bbox_forward_only_ms']:.2f}")
    print(
        f"    edge band (4 px) {render['edge_band_ms']:.2f}, ratio bbox / edge band {render['edge_band_speedup']:.1f}x"
    )
    large = render["large"]
    print(
        f"  {large['plan']}: bbox {large['bbox_ms']:.1f} ms, mask elements held {large['mask_elements_held']:,} "
        f"vs dense {large['dense_elements']:,}"
    )
    print(
        f"    edge band (4 px) {large['edge_band_ms']:.1f} ms, ratio bbox / edge band {large['edge_band_speedup']:.1f}x"
    )
    search = bench_search(args.games)
    print(f"\nSearch on {args.games} seeded toy games (6-8 levels, 3-4 proposals + empty), N = 500")
    print(f"  {'method':22s} {'optimum rate':>12s} {'evals to best':>14s} {'evals':>8s}")
    for name in (*VARIANTS, "greedy", "random"):
        r = search[name]
        rate, to_best, evals = r["optimum_rate"], r["mean_evaluations_to_best"], r["mean_evaluations"]
        print(f"  {name:22s} {rate:12.2f} {to_best:14.1f} {evals:8.1f}")
    print(f"  MCTS loop: {search['mcts']['ms_per_iteration']:.3f} ms per iteration (toy objective)")
    refined = bench_refined_search(args.refine_steps)
    print("\nSearch with refinement: 12-room 256x256 coverage game, N = 500")
    for name, r in refined.items():
        print(
            f"  {name}: {r['seconds']:.1f} s, score {r['score']:.3f}, evaluations {r['evaluations']}, "
            f"cache hits {r['cache_hits']}, Adam steps {r['adam_steps']}, stop {r['stop_reason']}"
        )
    out = ROOT / "bench" / "results" / "engine.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"render": render, "search": search, "refined_search": refined}, indent=2))
    print(f"\nwrote {out.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
