"""MonteFloor end to end: scan -> density map -> room segments -> proposals -> MCTS with refinement -> plan.

``run_floorplan(source, options, progress, cancelled)`` accepts a point-cloud file, a density or
occupancy map image (optionally with a ROS ``map.yaml``), an (N, 3) point array or an (H, W)
density array, and returns the floor plan in metres with the density map, timings per stage and
search statistics. Methods:

- ``classical``: one watershed partition, one DP polygon per segment, no search (``classical.py``);
- ``dp``: all segments and DP proposals, greedy selection by the scoring objective, no refinement;
- ``mcts``: MCTS selection over the proposals, no refinement;
- ``full``: MCTS with refinement (the paper's method).

Resolution: ``resolution_m`` metres per pixel; None frames scenes whose longer side is at most
``SMALL_SCENE_M`` (14 m) in the paper's 256 x 256 map, larger ones at ``DEFAULT_RESOLUTION_M``
(0.05 m/px), so large floors give larger maps. Image inputs keep their own pixels (resolution from
``map.yaml``, else ``resolution_m``, else 0.05 m/px).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from services.device import default_device
from services.engine.mcts import SearchConfig, SearchResult, mcts
from services.errors import Cancelled, InputError
from services.floorplan.classical import classical_rooms
from services.floorplan.density import DensityMap, density_map, points_bounds
from services.floorplan.evidence import Evidence, compute_evidence, upper_band, vertical_extent
from services.floorplan.game import SubGame, fit_proposals, objective_for, split_games
from services.floorplan.levels import floor_and_ceiling, storey_mask
from services.floorplan.metric import ClassicalMetric, SceneMetric
from services.floorplan.plan import FloorPlan, Room
from services.floorplan.postprocess import postprocess
from services.floorplan.preview import preview_png
from services.floorplan.proposals import generate_proposals
from services.floorplan.segments import ClassicalSegmenter, Segmenter
from services.floorplan.transform import PixelTransform
from services.io.pointcloud import UNITS_TO_METRES as UNITS
from services.io.pointcloud import UP_AXES, up_axis_rotation

METHODS = ("classical", "dp", "mcts", "full")
SMALL_SCENE_M = 14.0
DEFAULT_RESOLUTION_M = 0.05
PAPER_SIZE = 256


@dataclass
class FloorplanOptions:
    """Settings of one run (see module doc).

    ``iterations``: MCTS budget N over the whole scene, shared by the independent sub-games in
    proportion to their segment counts (each gets at least ``min_group_iterations``); ``seconds``:
    wall-clock budget of the search; ``grouping``: ``"overlap"`` (independent sub-games) or
    ``"joint"`` (one tree, as the paper); ``refine_steps``: Adam steps per leaf visit,
    ``learning_rate`` in pixels, ``final_refine_steps`` on the read-out solution, ``fit_steps`` on
    each proposal alone before the search (warm start); ``up_axis``: the point cloud's up axis
    (default: detected, else z); ``units``: the point cloud's length unit; ``map_yaml``: a ROS
    map.yaml for an image input; ``input_kind``: force "pointcloud" | "density" | "occupancy";
    ``segmenter``/``metric``: learned replacements of the classical ones; ``device``: torch device.
    """

    iterations: int = 500
    seconds: float | None = None
    seed: int = 0
    refine: bool = True
    search: bool = True
    method: str = "full"
    up_axis: str | None = None
    units: str = "m"
    resolution_m: float | None = None
    map_yaml: Path | None = None
    input_kind: str | None = None
    grouping: str = "overlap"
    refine_steps: int = 1
    learning_rate: float = 0.25
    final_refine_steps: int = 10
    fit_steps: int = 5
    min_group_iterations: int = 8
    segmenter: Segmenter | None = None
    metric: SceneMetric | None = None
    device: str | None = None

    def validate(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"unknown method {self.method!r}; choose one of {', '.join(METHODS)}")
        if self.iterations < 1:
            raise InputError(f"iterations must be >= 1, got {self.iterations}")
        if self.seconds is not None and not self.seconds > 0:
            raise InputError(f"seconds must be > 0, got {self.seconds}")
        if self.units not in UNITS:
            raise InputError(f"unknown units {self.units!r}; choose one of {', '.join(UNITS)}")
        if self.up_axis is not None and self.up_axis not in UP_AXES:
            raise InputError(f"unknown up axis {self.up_axis!r}; choose one of {', '.join(UP_AXES)}")
        if self.resolution_m is not None and not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise InputError(f"resolution must be a positive number of metres per pixel, got {self.resolution_m}")
        if self.grouping not in ("overlap", "joint"):
            raise InputError(f"unknown grouping {self.grouping!r} (overlap or joint)")


@dataclass
class Progress:
    stage: str
    fraction: float
    message: str = ""


@dataclass
class FloorplanResult:
    """``plan`` in metres; ``density``: the map it was read from; ``timings``: seconds per stage."""

    plan: FloorPlan
    density: DensityMap
    timings: dict[str, float] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)
    evidence: Evidence | None = None


ProgressFn = Callable[[Progress], None]


# -- inputs -------------------------------------------------------------------------------------
def _points_density(
    points: np.ndarray, options: FloorplanOptions
) -> tuple[DensityMap, np.ndarray | None, np.ndarray | None]:
    """The density map of the main storey (all its points, as the paper) and the vertical extent of
    the points between its floor and ceiling (wall evidence, ``evidence.vertical_extent``)."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3 or len(points) == 0:
        raise InputError(f"a point cloud must be a non-empty (N, 3) array, got shape {points.shape}")
    xyz = np.asarray(points[:, :3], dtype=np.float64) * UNITS[options.units]
    if options.up_axis not in (None, "z"):
        xyz = xyz @ up_axis_rotation(options.up_axis).T
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    if len(xyz) < 10:
        raise InputError(f"the point cloud has only {len(xyz)} finite points")
    xyz, inner, upper = _storey_points(xyz)
    if options.resolution_m is not None:
        dmap = density_map(xyz, resolution_m=options.resolution_m)
    else:
        xmin, ymin, xmax, ymax = points_bounds(xyz)
        if max(xmax - xmin, ymax - ymin) <= SMALL_SCENE_M:
            dmap = density_map(xyz, size=PAPER_SIZE)
        else:
            dmap = density_map(xyz, resolution_m=DEFAULT_RESOLUTION_M)
    walls = vertical_extent(inner, dmap.transform, float(inner[:, 2].min())) if len(inner) else None
    top = vertical_extent(upper, dmap.transform, float(upper[:, 2].min())) if len(upper) else None
    return dmap, walls, top


def _storey_points(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points of the main storey (levels.py), those strictly between its floor and ceiling, and
    those of its top band (``upper_band``: walls and door lintels, above the furniture)."""
    try:
        storey = floor_and_ceiling(xyz[:, 2])
    except InputError:
        return xyz, xyz[:0], xyz[:0]
    keep = storey_mask(xyz[:, 2], storey)
    if keep.sum() < 0.2 * len(xyz):
        return xyz, xyz[:0], xyz[:0]
    points = xyz[keep]
    inner = points[storey_mask(points[:, 2], storey, exclude_slabs=True)]
    if len(inner) < 0.05 * len(points):
        return points, inner[:0], inner[:0]
    lo, hi = upper_band(storey.floor_z, storey.ceiling_z)
    return points, inner, inner[(inner[:, 2] >= lo) & (inner[:, 2] < hi)]


def _image_density(image: np.ndarray, options: FloorplanOptions) -> DensityMap:
    image = np.asarray(image, dtype=np.float64)
    if image.ndim != 2 or min(image.shape) < 8:
        raise InputError(f"a density map must be a 2-D array of at least 8x8 pixels, got shape {image.shape}")
    if not np.isfinite(image).all():
        raise InputError("the density map has non-finite values")
    top = float(image.max())
    if top <= 0:
        raise InputError("the density map is empty (all zero): nothing to reconstruct")
    norm = (image / top).astype(np.float32)
    mpp = options.resolution_m or DEFAULT_RESOLUTION_M
    h, w = image.shape
    transform = PixelTransform(0.0, (h - 1) * mpp, mpp, w, h)
    return DensityMap(norm, transform, np.zeros((h, w), np.int64), 0, 0)


@dataclass
class LoadedInput:
    """``density``: the map; ``known_free``: free mask of occupancy maps; ``wall_extent``: vertical
    extent of the points between floor and ceiling, ``upper_extent``: of those in the storey's top
    band (point clouds)."""

    density: DensityMap
    known_free: np.ndarray | None = None
    wall_extent: np.ndarray | None = None
    upper_extent: np.ndarray | None = None


def load_input(source: Path | str | np.ndarray, options: FloorplanOptions) -> LoadedInput:
    """Read ``source`` (see module doc) into a density map and its side evidence."""
    if isinstance(source, np.ndarray):
        if source.ndim == 2 and source.shape[1] in (3, 4, 6, 7) and source.shape[0] > 8 * source.shape[1]:
            return LoadedInput(*_points_from(source, options))
        if source.ndim == 2:
            return LoadedInput(_image_density(source, options))
        raise InputError(f"unsupported array input of shape {source.shape}")
    path = Path(source)
    if not path.is_file():
        raise InputError(f"no such file: {path}")
    from services.io.sniff import detect_input_kind  # noqa: PLC0415 - io is only needed for files

    kind = detect_input_kind(path, options.input_kind)  # type: ignore[arg-type]
    if kind == "pointcloud":
        from services.io.pointcloud import read_points  # noqa: PLC0415

        cloud = read_points(path, up_axis=options.up_axis, units=options.units)
        return LoadedInput(*_points_from(np.asarray(cloud), replace(options, up_axis=None, units="m")))
    from services.io.raster import read_top_view  # noqa: PLC0415

    top = read_top_view(
        path, kind=kind, map_yaml=options.map_yaml, resolution_m=options.resolution_m or DEFAULT_RESOLUTION_M
    )
    return LoadedInput(top.density_map(), top.free_mask())


def _points_from(
    points: np.ndarray, options: FloorplanOptions
) -> tuple[DensityMap, None, np.ndarray | None, np.ndarray | None]:
    dmap, walls, top = _points_density(points, options)
    return dmap, None, walls, top


# -- the search ---------------------------------------------------------------------------------
def _budgets(games: list[SubGame], total: int, minimum: int) -> list[int]:
    levels = [len(g.segments) for g in games]
    n = sum(levels)
    return [max(min(minimum, total), int(round(total * k / n))) for k in levels]


def _greedy(sub: SubGame, objective) -> tuple[list, dict]:
    """Greedy selection (method "dp"): level by level, the move with the best score given the choices so far."""
    game = sub.game
    state = game.initial_state()
    while True:
        moves = game.legal_moves(state)
        if not moves:
            break
        best, best_score = None, -math.inf
        for move in moves:
            trial = game.step(state, move)
            chosen = game.selection(trial)
            with torch.no_grad():
                score = -float(objective.scoring_loss(chosen, [p.params for p in chosen]))
            if score > best_score:
                best, best_score = move, score
        state = game.step(state, best)
    chosen = game.selection(state)
    return chosen, {p.id: p.params for p in chosen}


def run_floorplan(
    source: Path | str | np.ndarray,
    options: FloorplanOptions | None = None,
    progress: ProgressFn | None = None,
    cancelled: Callable[[], bool] | None = None,
) -> FloorplanResult:
    """The floor plan of ``source`` (see module doc). Raises InputError, LimitExceeded, Cancelled."""
    options = options or FloorplanOptions()
    options.validate()
    report = progress or (lambda p: None)
    timings: dict[str, float] = {}
    stats: dict[str, Any] = {"method": options.method}

    def check() -> None:
        if cancelled is not None and cancelled():
            raise Cancelled("floor-plan reconstruction cancelled")

    def stage(name: str, start: float) -> None:
        timings[name] = round(time.perf_counter() - start, 4)

    t = time.perf_counter()
    report(Progress("density", 0.0, "reading input"))
    loaded = load_input(source, options)
    dmap = loaded.density
    transform = dmap.transform
    stage("density", t)
    check()

    t = time.perf_counter()
    report(Progress("segments", 0.1, "evidence and room segments"))
    evidence = compute_evidence(
        dmap.image,
        transform.metres_per_pixel,
        loaded.known_free,
        wall_extent=loaded.wall_extent,
        upper_extent=loaded.upper_extent,
    )
    if options.method == "classical":
        segments, rooms = classical_rooms(evidence)
        stage("segments", t)
        stats.update(segments=len(segments), proposals=len(rooms))
        selected = [(r, i) for i, r in enumerate(rooms)]
        score = None
    else:
        segmenter = options.segmenter or ClassicalSegmenter()
        segments = segmenter(evidence)
        stage("segments", t)
        check()
        t = time.perf_counter()
        report(Progress("proposals", 0.2, f"{len(segments)} segments"))
        proposals = generate_proposals(segments)
        stage("proposals", t)
        stats.update(segments=len(segments), proposals=sum(len(p) for p in proposals))
        check()
        t = time.perf_counter()
        selected, score = _select(evidence, segments, proposals, options, stats, report, cancelled)
        stage("search", t)
    check()

    t = time.perf_counter()
    report(Progress("postprocess", 0.95, "cleaning polygons"))
    metric = ClassicalMetric(evidence)
    room_scores = metric.room_scores([rings for rings, _ in selected])
    cleaned = postprocess([r for r, _ in selected], room_scores, transform)
    plan_rooms = [
        Room(poly, score=round(room_scores[i], 4), properties={"segment": int(selected[i][1])}) for poly, i in cleaned
    ]
    plan = FloorPlan(plan_rooms, metadata=_metadata(options, transform, score, stats))
    stage("postprocess", t)
    timings["total"] = round(sum(timings.values()), 4)
    stats["rooms"] = len(plan_rooms)
    report(Progress("done", 1.0, f"{len(plan_rooms)} rooms"))
    return FloorplanResult(plan, dmap, timings, stats, evidence)


def _select(evidence, segments, proposals, options, stats, report, cancelled):
    """Choose and refine proposals, sub-game by sub-game; returns ([(rings, segment)], total score)."""
    device = torch.device(options.device) if options.device else default_device()
    density = torch.as_tensor(evidence.density, dtype=torch.float32, device=device)
    metric = options.metric or ClassicalMetric(evidence, device=device)
    search = options.search and options.method in ("mcts", "full")
    refine = options.refine and options.method == "full"
    seconds = options.seconds
    deadline = None if seconds is None else time.perf_counter() + seconds
    if refine and options.fit_steps:
        t = time.perf_counter()
        # At most a fifth of the time budget goes to the warm start; the search gets the rest.
        fit_deadline = None if seconds is None else t + 0.2 * seconds
        proposals = fit_proposals(
            proposals, segments, density, metric, options.fit_steps, options.learning_rate, deadline=fit_deadline
        )
        stats["fit_s"] = round(time.perf_counter() - t, 4)
    games = split_games(segments, proposals, evidence.shape, options.grouping, device=device)
    stats["groups"] = len(games)
    budgets = _budgets(games, options.iterations, options.min_group_iterations) if games else []
    totals = {"iterations": 0, "evaluations": 0, "cache_hits": 0, "refinements": 0}
    done = 0
    total_budget = max(1, sum(budgets))
    selected: list[tuple[list[np.ndarray], int]] = []
    score_sum = 0.0
    best_so_far = [0.0]
    for g, (sub, budget) in enumerate(zip(games, budgets, strict=True)):
        _, objective = objective_for(sub, density, metric, segments)
        if not search:
            chosen, params = _greedy(sub, objective)
            with torch.no_grad():
                group_score = -float(objective.scoring_loss(chosen, [params[p.id] for p in chosen]))
        else:
            remaining = None if deadline is None else max(1e-3, deadline - time.perf_counter())
            share = None if remaining is None else remaining * budget / max(1, total_budget - done)
            config = SearchConfig(
                iterations=budget,
                seconds=share,
                refine_steps=options.refine_steps if refine else 0,
                learning_rate=options.learning_rate,
                final_refine_steps=options.final_refine_steps if refine else 0,
                seed=options.seed + g,
            )
            base = done

            def on_iteration(it: int, best: float, elapsed: float, base: int = base, g: int = g) -> None:
                best_so_far[0] = best
                report(
                    Progress(
                        "search",
                        0.2 + 0.75 * (base + it) / total_budget,
                        f"group {g + 1}/{len(games)} iteration {it}/{budgets[g]} best {best:.4f}",
                    )
                )

            result: SearchResult = mcts(sub.game, objective, config, on_iteration, cancelled)
            chosen, params, group_score = result.selected, result.params, result.score
            for key in totals:
                totals[key] += getattr(result.stats, key)
        done += budget
        score_sum += group_score
        for p in chosen:
            rings = [t.detach().cpu().numpy().astype(np.float64) for t in params[p.id]]
            selected.append((rings, p.payload.segment))
    stats.update(totals)
    stats["score"] = round(score_sum, 6)
    return selected, score_sum


def _metadata(options: FloorplanOptions, transform: PixelTransform, score: float | None, stats: dict) -> dict:
    settings = {
        "method": options.method,
        "iterations": options.iterations,
        "seconds": options.seconds,
        "seed": options.seed,
        "refine": options.refine and options.method == "full",
        "search": options.search and options.method in ("mcts", "full"),
        "grouping": options.grouping,
        "refine_steps": options.refine_steps,
        "learning_rate": options.learning_rate,
        "final_refine_steps": options.final_refine_steps,
        "fit_steps": options.fit_steps,
        "metric": type(options.metric).__name__ if options.metric else "ClassicalMetric",
        "segmenter": type(options.segmenter).__name__ if options.segmenter else "ClassicalSegmenter",
    }
    return {
        "transform": transform.to_dict(),
        "settings": settings,
        "objective_score": None if score is None else round(score, 6),
        "segments": stats.get("segments"),
        "proposals": stats.get("proposals"),
    }


def render_preview(result: FloorplanResult) -> bytes:
    """PNG bytes: the density map with the plan's rooms drawn over it."""
    return preview_png(result.density.image, result.plan, result.density.transform)


def with_method(options: FloorplanOptions, method: str) -> FloorplanOptions:
    """A copy of ``options`` with another method."""
    return replace(options, method=method)
