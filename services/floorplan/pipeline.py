"""MonteFloor end to end: scan -> density map -> room segments -> proposals -> MCTS with refinement -> plan.

``run_floorplan(source, options, progress, cancelled)`` accepts a point-cloud file, a density or
occupancy map image (optionally with a ROS ``map.yaml``), an (N, 3) point array or an (H, W)
density array, and returns the floor plan in metres with the density map, timings per stage and
search statistics. Methods:

- ``classical``: one watershed partition, one DP polygon per segment, no search (``classical.py``);
- ``dp``: all segments and DP proposals, greedy selection by the scoring objective, no refinement;
- ``mcts``: MCTS selection over the proposals, no refinement;
- ``full``: MCTS with refinement (the paper's method).

The search (``mcts``, ``full``) keeps, per sub-game, the better under the scoring objective of its
own result and the classical partition's solution (``_classical_seed``; ``stats["classical_kept"]``
counts the sub-games where the latter won): a search cut short by its budget never returns less
than the baseline it starts from.

Storeys: a point cloud of several storeys (``levels.building_storeys``: peaks of the height
histogram) gives one *level* per storey, lowest first, each processed alone through the pipeline
above: its own density map framed on its own points, its own wall evidence (the points between its
floor and ceiling, and those of its top band) and its own search (``iterations`` per storey; each
storey in turn gets an equal share of what is left of the ``seconds`` budget).
``FloorplanResult.levels`` holds one ``LevelResult`` per storey; ``plan`` merges their rooms, each
carrying ``level`` (0 at the bottom) when there are two or more. A single-storey scan (and every
image input) is one level and a plan without ``level``.

Resolution: ``resolution_m`` metres per pixel; None frames scenes whose longer side is at most
``SMALL_SCENE_M`` (14 m) in the paper's 256 x 256 map, larger ones at ``DEFAULT_RESOLUTION_M``
(0.05 m/px), so large floors give larger maps. A sparse scan gets a coarser map than that: when its
points per occupied pixel (``density.sampling_rate``) are below ``SPARSE_RATE``, the pixel grows until they
would reach ``TARGET_RATE`` (floors gain points with the pixel's area), at most ``MAX_COARSENING`` times;
otherwise its walls break into dots and the floor far from the stations into specks. Image inputs keep
their own pixels (resolution from ``map.yaml``, else ``resolution_m``, else 0.05 m/px).

Time budget: ``seconds`` is the wall-clock budget of the whole ``run_floorplan`` call, reading the
input included: a deadline fixed when the call starts. The stages before the search (input, evidence,
segments, proposals) run to completion; the search gets what they left, less a reserve for
post-processing (``postprocess_reserve``), but at least ``MIN_SEARCH_SHARE`` of its storey's budget;
within it the warm start takes at most ``FIT_SHARE`` and the sub-games share the rest in proportion to
their iteration budgets, each search's own final refinement included (``services.engine.mcts``).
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
from shapely.geometry import Polygon

from services.device import default_device
from services.engine.mcts import SearchConfig, SearchResult, mcts
from services.errors import Cancelled, InputError
from services.floorplan.classical import ClassicalConfig, classical_rooms, partition_name
from services.floorplan.density import DensityMap, density_map, points_bounds, sampling_rate
from services.floorplan.evidence import Evidence, compute_evidence, upper_band, vertical_extent
from services.floorplan.game import SubGame, fit_proposals, objective_for, split_games
from services.floorplan.levels import HeightHistogram, Storey, building_storeys, storey_mask
from services.floorplan.metric import ClassicalMetric, SceneMetric, seen_ratios
from services.floorplan.plan import FloorPlan, Room
from services.floorplan.postprocess import PostprocessConfig, postprocess
from services.floorplan.preview import preview_png
from services.floorplan.proposals import MAX_EPS_M, generate_proposals
from services.floorplan.segments import ClassicalSegmenter, Segmenter
from services.floorplan.transform import PixelTransform
from services.io.pointcloud import UNITS_TO_METRES as UNITS
from services.io.pointcloud import UP_AXES, up_axis_rotation

METHODS = ("classical", "dp", "mcts", "full")
SMALL_SCENE_M = 14.0
DEFAULT_RESOLUTION_M = 0.05
PAPER_SIZE = 256
#: Sparse scans (points per occupied pixel, ``density.sampling_rate``, below SPARSE_RATE) get coarser maps.
SPARSE_RATE = 1.5
TARGET_RATE = 2.2
MAX_COARSENING = 2.0
#: Largest share of the search's time the warm start (``fit_proposals``) may take.
FIT_SHARE = 0.2
#: The search gets at least this share of its storey's budget, even when earlier stages spent it all.
MIN_SEARCH_SHARE = 0.05
#: Reserve for post-processing: a constant plus seconds per map pixel (measured: ~0.03 s at 4.7 Mpx).
POSTPROCESS_RESERVE_S = 0.2
POSTPROCESS_S_PER_PIXEL = 1e-7


@dataclass
class FloorplanOptions:
    """Settings of one run (see module doc).

    ``iterations``: MCTS budget N over the whole scene, shared by the independent sub-games in
    proportion to their segment counts (each gets at least ``min_group_iterations``); ``seconds``:
    wall-clock budget of the whole run, reading the input included (the search stops at whichever of
    the two ends first; it gets what the stages before it left, less a post-processing reserve, but
    at least ``MIN_SEARCH_SHARE``; storeys share it; see the module doc); ``grouping``:
    ``"overlap"`` (independent sub-games) or ``"joint"`` (one tree, as the paper); ``refine_steps``:
    Adam steps per leaf visit, ``learning_rate`` in pixels, ``final_refine_steps`` on the read-out
    solution, ``fit_steps`` on each proposal alone before the search (warm start);
    ``swap_neighbours``: the search's neighbourhood phase also tries merges and splits of rooms
    (``SearchConfig.swap_neighbours``); ``up_axis``: the
    point cloud's up axis (default: detected, else z); ``units``: the point cloud's length unit;
    ``map_yaml``: a ROS map.yaml for an image input; ``input_kind``: force "pointcloud", "density"
    or "occupancy"; ``segmenter``/``metric``: learned replacements of the classical ones;
    ``device``: torch device; ``regularise_deg``: snap room edges within this many degrees of the
    dominant wall directions (post-processing, ``regularise.py``; 0: off; 20 gave full 1.8 angle F1 points
    more than 8 on s3d-plans, 0.3-1.6 on the other presets, rooms unchanged); ``threads``: torch
    intra-op threads during the run (the search works on small tensors: more threads only add
    synchronisation, and on a busy machine they thrash: one s3d-like scene took 5.8 s at 1 thread,
    244 s at 2 beside another job).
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
    swap_neighbours: bool = True
    regularise_deg: float = 20.0
    threads: int = 1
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
        if not (math.isfinite(self.regularise_deg) and 0 <= self.regularise_deg < 45):
            raise InputError(f"regularise_deg must be in [0, 45) degrees, got {self.regularise_deg}")
        if not 1 <= self.threads <= 256:
            raise InputError(f"threads must be between 1 and 256, got {self.threads}")
        if self.grouping not in ("overlap", "joint"):
            raise InputError(f"unknown grouping {self.grouping!r} (overlap or joint)")


@dataclass
class Progress:
    stage: str
    fraction: float
    message: str = ""


@dataclass
class LevelResult:
    """One storey's reconstruction: ``level`` (0 at the bottom), ``floor_z``/``ceiling_z`` in metres
    (None for image inputs and clouds without a usable storey), ``plan`` its rooms in metres,
    ``density`` its map, ``evidence``, ``timings`` (seconds per stage; ``density``: building its map),
    ``stats``, and the search's rooms before post-processing: ``selected`` (per room its pixel rings) with their
    ``room_scores`` (what ``postprocess`` received; ``bench/postprocess.py`` replays it)."""

    level: int
    floor_z: float | None
    ceiling_z: float | None
    plan: FloorPlan
    density: DensityMap
    evidence: Evidence
    timings: dict[str, float] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)
    selected: list[list[np.ndarray]] = field(default_factory=list)
    room_scores: list[float] = field(default_factory=list)


@dataclass
class FloorplanResult:
    """``plan`` in metres (all levels; rooms carry ``level`` when there are two or more); ``density``
    and ``evidence``: those of the first level; ``timings``: seconds per stage (summed over levels;
    ``density`` includes reading the input); ``levels``: one LevelResult per storey, lowest first."""

    plan: FloorPlan
    density: DensityMap
    timings: dict[str, float] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)
    evidence: Evidence | None = None
    levels: list[LevelResult] = field(default_factory=list)


ProgressFn = Callable[[Progress], None]


# -- inputs -------------------------------------------------------------------------------------
MIN_STOREYS_SHARE = 0.2  # storeys holding less of the cloud than this are not trusted: all points, one level


def _points_levels(points: np.ndarray, options: FloorplanOptions) -> list[LoadedInput]:
    """One input per storey (``_storey_points``): its density map (all its points, as the paper) and the
    vertical extent of its points between floor and ceiling and in its top band (wall evidence,
    ``evidence.vertical_extent``)."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3 or len(points) == 0:
        raise InputError(f"a point cloud must be a non-empty (N, 3) array, got shape {points.shape}")
    xyz = np.asarray(points[:, :3], dtype=np.float64) * UNITS[options.units]
    if options.up_axis not in (None, "z"):
        xyz = xyz @ up_axis_rotation(options.up_axis).T
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    if len(xyz) < 10:
        raise InputError(f"the point cloud has only {len(xyz)} finite points")
    levels = []
    for storey, pts, inner, upper in _storey_points(xyz):
        t = time.perf_counter()
        dmap = _points_map(pts, options)
        walls = vertical_extent(inner, dmap.transform, float(inner[:, 2].min())) if len(inner) else None
        top = vertical_extent(upper, dmap.transform, float(upper[:, 2].min())) if len(upper) else None
        slabs = dmap.counts > density_map(inner, transform=dmap.transform).counts if len(inner) else None
        levels.append(LoadedInput(dmap, None, walls, top, storey, time.perf_counter() - t, slabs))
    return levels


def _points_map(xyz: np.ndarray, options: FloorplanOptions) -> DensityMap:
    """The density map of (N, 3) points framed on them (resolution rules in the module doc)."""
    if options.resolution_m is not None:
        return density_map(xyz, resolution_m=options.resolution_m)
    bounds = points_bounds(xyz)
    xmin, ymin, xmax, ymax = bounds
    if max(xmax - xmin, ymax - ymin) <= SMALL_SCENE_M:
        dmap = density_map(xyz, size=PAPER_SIZE, bounds=bounds)
    else:
        dmap = density_map(xyz, resolution_m=DEFAULT_RESOLUTION_M, bounds=bounds)
    coarsening = coarsening_for(sampling_rate(dmap.counts))
    if coarsening == 1.0:
        return dmap
    return density_map(xyz, resolution_m=dmap.transform.metres_per_pixel * coarsening, bounds=bounds)


def coarsening_for(rate: float) -> float:
    """How many times larger the pixel of a map with ``rate`` points per occupied pixel should be: 1 unless
    the map is sparse (``rate`` < ``SPARSE_RATE``), else enough for the rate to reach ``TARGET_RATE`` (it
    grows with the pixel's area), at most ``MAX_COARSENING``.

    Measured per scene on ray-cast and surface-sampled scans, some thinned to 10-50% (classical pipeline, room
    F1): at rates below 1.2 coarsening gained 0.10 on average (14 scenes up, 1 down), at 1.2-1.5 little (5 up,
    3 down), at 1.5-2.2 nothing (3 up, 5 down)."""
    if not rate > 0 or rate >= SPARSE_RATE:
        return 1.0
    return min(math.sqrt(TARGET_RATE / rate), MAX_COARSENING)


StoreyPoints = tuple[Storey | None, np.ndarray, np.ndarray, np.ndarray]


def _storey_points(xyz: np.ndarray) -> list[StoreyPoints]:
    """Per storey (``levels.building_storeys``, lowest first): the storey, its points, those strictly
    between its floor and ceiling, and those of its top band (``upper_band``: walls and door lintels,
    above the furniture). One storey holding less than ``MIN_STOREYS_SHARE`` of the points (or
    several holding less together) is not trusted: one level of all points without wall evidence."""
    try:
        storeys = building_storeys(HeightHistogram.from_heights(xyz[:, 2]))
    except InputError:
        return [(None, xyz, xyz[:0], xyz[:0])]
    masks = [storey_mask(xyz[:, 2], storey) for storey in storeys]
    if sum(int(m.sum()) for m in masks) < MIN_STOREYS_SHARE * len(xyz):
        return [(None, xyz, xyz[:0], xyz[:0])]
    return [_one_storey(xyz[keep], storey) for storey, keep in zip(storeys, masks, strict=True)]


def _one_storey(points: np.ndarray, storey: Storey) -> StoreyPoints:
    inner = points[storey_mask(points[:, 2], storey, exclude_slabs=True)]
    if len(inner) < 0.05 * len(points):
        return storey, points, inner[:0], inner[:0]
    lo, hi = upper_band(storey.floor_z, storey.ceiling_z)
    return storey, points, inner, inner[(inner[:, 2] >= lo) & (inner[:, 2] < hi)]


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
    """One level of the input. ``density``: the map; ``known_free``: free mask of occupancy maps;
    ``wall_extent``: vertical extent of the storey's points between floor and ceiling,
    ``upper_extent``: of those in its top band (point clouds); ``storey``: its floor and ceiling
    (None without one); ``seconds``: time spent building the map; ``slab_seen``: pixels holding points of
    the floor or the ceiling (point clouds)."""

    density: DensityMap
    known_free: np.ndarray | None = None
    wall_extent: np.ndarray | None = None
    upper_extent: np.ndarray | None = None
    storey: Storey | None = None
    seconds: float = 0.0
    slab_seen: np.ndarray | None = None


def load_levels(source: Path | str | np.ndarray, options: FloorplanOptions) -> list[LoadedInput]:
    """Read ``source`` (see module doc) into one density map with its side evidence per level: one per
    storey of a point cloud, lowest first; one for a map image."""
    if isinstance(source, np.ndarray):
        if source.ndim == 2 and source.shape[1] in (3, 4, 6, 7) and source.shape[0] > 8 * source.shape[1]:
            return _points_levels(source, options)
        if source.ndim == 2:
            return [LoadedInput(_image_density(source, options))]
        raise InputError(f"unsupported array input of shape {source.shape}")
    path = Path(source)
    if not path.is_file():
        raise InputError(f"no such file: {path}")
    from services.io.sniff import detect_input_kind  # noqa: PLC0415 - io is only needed for files

    kind = detect_input_kind(path, options.input_kind)  # type: ignore[arg-type]
    if kind == "pointcloud":
        from services.io.pointcloud import read_points  # noqa: PLC0415

        cloud = read_points(path, up_axis=options.up_axis, units=options.units)
        return _points_levels(np.asarray(cloud), replace(options, up_axis=None, units="m"))
    from services.io.raster import read_top_view  # noqa: PLC0415

    top = read_top_view(
        path, kind=kind, map_yaml=options.map_yaml, resolution_m=options.resolution_m or DEFAULT_RESOLUTION_M
    )
    return [LoadedInput(top.density_map(), top.free_mask())]


def load_input(source: Path | str | np.ndarray, options: FloorplanOptions) -> LoadedInput:
    """The first (lowest) level of ``load_levels``: the only one of a single-storey scan or a map."""
    return load_levels(source, options)[0]


# -- the search ---------------------------------------------------------------------------------
def _budgets(games: list[SubGame], total: int, minimum: int) -> list[int]:
    levels = [len(g.segments) for g in games]
    n = sum(levels)
    return [max(min(minimum, total), int(round(total * k / n))) for k in levels]


def _greedy(sub: SubGame, objective, deadline: float | None = None) -> tuple[list, dict]:
    """Greedy selection (method "dp"): level by level, the move with the best score given the choices so far.
    Past ``deadline`` (``time.perf_counter()``) nothing more is scored: the best move so far, else the
    level's first one (a proposal, if any)."""
    game = sub.game
    state = game.initial_state()
    while True:
        moves = game.legal_moves(state)
        if not moves:
            break
        best, best_score = None, -math.inf
        for move in moves:
            if deadline is not None and time.perf_counter() >= deadline:
                best = moves[0] if best_score == -math.inf else best
                break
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
    """The floor plan of ``source`` (see module doc), storey by storey. Raises InputError,
    LimitExceeded, Cancelled."""
    start = time.perf_counter()
    options = options or FloorplanOptions()
    options.validate()
    deadline = None if options.seconds is None else start + options.seconds
    previous = torch.get_num_threads()
    torch.set_num_threads(options.threads)
    try:
        return _run_floorplan(source, options, progress, cancelled, deadline)
    finally:
        torch.set_num_threads(previous)


def _run_floorplan(
    source: Path | str | np.ndarray,
    options: FloorplanOptions,
    progress: ProgressFn | None,
    cancelled: Callable[[], bool] | None,
    deadline: float | None,
) -> FloorplanResult:
    report = progress or (lambda p: None)

    def check() -> None:
        if cancelled is not None and cancelled():
            raise Cancelled("floor-plan reconstruction cancelled")

    t = time.perf_counter()
    report(Progress("density", 0.0, "reading input"))
    inputs = load_levels(source, options)
    read_s = round(time.perf_counter() - t, 4)
    check()
    n = len(inputs)
    if n == 1:
        level = _run_level(inputs[0], 0, False, options, report, check, cancelled, deadline)
        timings = {"density": read_s, **{k: v for k, v in level.timings.items() if k not in ("density", "total")}}
        timings["total"] = round(sum(timings.values()), 4)
        report(Progress("done", 1.0, f"{len(level.plan.rooms)} rooms"))
        return FloorplanResult(level.plan, level.density, timings, dict(level.stats), level.evidence, [level])
    levels = []
    for k, loaded in enumerate(inputs):

        def level_report(p: Progress, k: int = k) -> None:
            report(Progress(p.stage, (k + p.fraction) / n, f"level {k}: {p.message}"))

        # Each storey in turn: an equal share of what is left (time a storey did not use goes to the next).
        now = time.perf_counter()
        level_deadline = None if deadline is None else now + max(0.0, deadline - now) / (n - k)
        levels.append(_run_level(loaded, k, True, options, level_report, check, cancelled, level_deadline))
    result = _merge_levels(levels, options, read_s)
    counts = ", ".join(f"level {lv.level} {len(lv.plan.rooms)}" for lv in levels)
    report(Progress("done", 1.0, f"{len(result.plan.rooms)} rooms on {n} levels ({counts})"))
    return result


def _run_level(
    loaded: LoadedInput,
    index: int,
    multi: bool,
    options: FloorplanOptions,
    report: ProgressFn,
    check: Callable[[], None],
    cancelled: Callable[[], bool] | None,
    deadline: float | None = None,
) -> LevelResult:
    """One level through evidence, segments, proposals, search and post-processing; its rooms carry
    ``level=index`` when ``multi``; ``deadline`` (``time.perf_counter()``): when it should be done."""
    begun = time.perf_counter()
    timings: dict[str, float] = {"density": round(loaded.seconds, 4)}
    stats: dict[str, Any] = {"method": options.method}
    dmap = loaded.density
    transform = dmap.transform

    def stage(name: str, start: float) -> None:
        timings[name] = round(time.perf_counter() - start, 4)

    t = time.perf_counter()
    report(Progress("segments", 0.1, "evidence and room segments"))
    evidence = compute_evidence(
        dmap.image,
        transform.metres_per_pixel,
        loaded.known_free,
        wall_extent=loaded.wall_extent,
        upper_extent=loaded.upper_extent,
        slab_seen=loaded.slab_seen,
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
        proposals = generate_proposals(segments, max_eps_px=MAX_EPS_M / transform.metres_per_pixel)
        stage("proposals", t)
        stats.update(segments=len(segments), proposals=sum(len(p) for p in proposals))
        check()
        t = time.perf_counter()
        search_deadline = _search_deadline(deadline, begun, dmap.image.size)
        if search_deadline is not None:
            stats["search_budget_s"] = round(search_deadline - t, 4)
        selected, score = _select(evidence, segments, proposals, options, stats, report, cancelled, search_deadline)
        stage("search", t)
    check()

    t = time.perf_counter()
    report(Progress("postprocess", 0.95, "cleaning polygons"))
    metric = ClassicalMetric(evidence)
    selected_rings = [rings for rings, _ in selected]
    room_scores = metric.room_scores(selected_rings)
    cleaned = clean_selection(selected_rings, room_scores, evidence, transform, options.regularise_deg)
    level = index if multi else None
    plan_rooms = [
        Room(poly, score=round(room_scores[i], 4), level=level, properties={"segment": int(selected[i][1])})
        for poly, i in cleaned
    ]
    plan = FloorPlan(plan_rooms, metadata=_metadata(options, transform, score, stats))
    stage("postprocess", t)
    timings["total"] = round(sum(timings.values()), 4)
    stats["rooms"] = len(plan_rooms)
    storey = loaded.storey
    floor_z = None if storey is None else round(storey.floor_z, 4)
    ceiling_z = None if storey is None else round(storey.ceiling_z, 4)
    return LevelResult(index, floor_z, ceiling_z, plan, dmap, evidence, timings, stats, selected_rings, room_scores)


def clean_selection(
    rings: list[list[np.ndarray]],
    scores: list[float],
    evidence: Evidence,
    transform: PixelTransform,
    regularise_deg: float,
    config: PostprocessConfig | None = None,
) -> list[tuple[Polygon, int]]:
    """The search's rooms (pixel rings, room scores) post-processed as the pipeline does: (polygon in metres,
    room index) per kept room; ``config`` defaults to the pipeline's (``regularise_deg`` snapping). How densely
    the scan saw each room's floor comes from ``evidence.seen`` (``seen_ratios``)."""
    config = config or PostprocessConfig(regularise_deg=regularise_deg)
    theta = evidence.direction if regularise_deg > 0 else None
    seen = seen_ratios(rings, evidence.seen)
    return postprocess(rings, scores, transform, config, theta, evidence.wall, evidence.slanted, seen)


def _merge_levels(levels: list[LevelResult], options: FloorplanOptions, read_s: float) -> FloorplanResult:
    """One plan of all levels' rooms; timings and counts summed over levels (``density``: reading and
    every level's map); metadata lists the levels with their storey heights and pixel frames."""
    rooms = [room for level in levels for room in level.plan.rooms]
    timings: dict[str, float] = {"density": read_s}
    stats: dict[str, Any] = {"method": options.method, "levels": len(levels)}
    for level in levels:
        for key, value in level.timings.items():
            if key not in ("density", "total"):
                timings[key] = round(timings.get(key, 0.0) + value, 4)
        for key, value in level.stats.items():
            if isinstance(value, int | float) and not isinstance(value, bool):
                stats[key] = stats.get(key, 0) + value
    stats = {key: round(value, 6) if isinstance(value, float) else value for key, value in stats.items()}
    timings["total"] = round(sum(timings.values()), 4)
    scores = [level.plan.metadata.get("objective_score") for level in levels]
    total_score = None if any(v is None for v in scores) else float(sum(scores))
    metadata = _metadata(options, levels[0].density.transform, total_score, stats)
    metadata["levels"] = [
        {
            "level": level.level,
            "floor_z": level.floor_z,
            "ceiling_z": level.ceiling_z,
            "transform": level.density.transform.to_dict(),
            "rooms": len(level.plan.rooms),
            "objective_score": level.plan.metadata.get("objective_score"),
            "segments": level.stats.get("segments"),
            "proposals": level.stats.get("proposals"),
        }
        for level in levels
    ]
    plan = FloorPlan(rooms, metadata=metadata)
    return FloorplanResult(plan, levels[0].density, timings, stats, levels[0].evidence, levels)


def postprocess_reserve(pixels: int) -> float:
    """Seconds kept after the search for post-processing a map of ``pixels`` pixels."""
    return POSTPROCESS_RESERVE_S + POSTPROCESS_S_PER_PIXEL * pixels


def _search_deadline(deadline: float | None, begun: float, pixels: int) -> float | None:
    """When the search of a level begun at ``begun`` must end: its ``deadline`` less the post-processing
    reserve, but at least ``MIN_SEARCH_SHARE`` of the level's budget from now (None: no deadline)."""
    if deadline is None:
        return None
    now = time.perf_counter()
    return max(deadline - postprocess_reserve(pixels), now + MIN_SEARCH_SHARE * max(0.0, deadline - begun))


def _classical_seed(sub: SubGame, segments: list, baseline: str | None) -> list:
    """The classical baseline's solution within a sub-game: per segment of the ``baseline`` partition
    (``classical.partition_name``), its proposal at the baseline's DP level (the nearest one kept)."""
    if baseline is None:
        return []
    level = ClassicalConfig().d
    by_segment: dict[int, list] = {}
    for proposal in sub.proposals:
        by_segment.setdefault(proposal.payload.segment, []).append(proposal)
    return [
        min(options, key=lambda p: abs(p.payload.d - level))
        for index, options in by_segment.items()
        if baseline in segments[index].sources
    ]


def _select(evidence, segments, proposals, options, stats, report, cancelled, deadline=None):
    """Choose and refine proposals, sub-game by sub-game, until ``deadline`` (``time.perf_counter()``,
    None: none) at the latest; returns ([(rings, segment)], total score)."""
    device = torch.device(options.device) if options.device else default_device()
    density = torch.as_tensor(evidence.density, dtype=torch.float32, device=device)
    metric = options.metric or ClassicalMetric(evidence, device=device)
    if hasattr(metric, "bind"):
        metric = metric.bind(evidence)
    search = options.search and options.method in ("mcts", "full")
    refine = options.refine and options.method == "full"
    if refine and options.fit_steps:
        t = time.perf_counter()
        # At most FIT_SHARE of the search's time goes to the warm start; the sub-games get the rest.
        fit_deadline = None if deadline is None else t + FIT_SHARE * max(0.0, deadline - t)
        proposals = fit_proposals(
            proposals, segments, density, metric, options.fit_steps, options.learning_rate, deadline=fit_deadline
        )
        stats["fit_s"] = round(time.perf_counter() - t, 4)
    games = split_games(segments, proposals, evidence.shape, options.grouping, device=device)
    stats["groups"] = len(games)
    budgets = _budgets(games, options.iterations, options.min_group_iterations) if games else []
    totals = {"iterations": 0, "evaluations": 0, "cache_hits": 0, "refinements": 0, "final_steps": 0}
    deadline_stops = 0
    seeded = 0
    baseline = partition_name(evidence) if options.segmenter is None else None
    done = 0
    total_budget = max(1, sum(budgets))
    selected: list[tuple[list[np.ndarray], int]] = []
    score_sum = 0.0
    best_so_far = [0.0]
    for g, (sub, budget) in enumerate(zip(games, budgets, strict=True)):
        _, objective = objective_for(sub, density, metric, segments)
        # This sub-game's share of the time left, in proportion to its iteration budget.
        remaining = None if deadline is None else max(1e-3, deadline - time.perf_counter())
        share = None if remaining is None else remaining * budget / max(1, total_budget - done)
        if not search:
            chosen, params = _greedy(sub, objective, None if share is None else time.perf_counter() + share)
            with torch.no_grad():
                group_score = -float(objective.scoring_loss(chosen, [params[p.id] for p in chosen]))
        else:
            config = SearchConfig(
                iterations=budget,
                seconds=share,
                refine_steps=options.refine_steps if refine else 0,
                learning_rate=options.learning_rate,
                final_refine_steps=options.final_refine_steps if refine else 0,
                swap_neighbours=options.swap_neighbours,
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
            deadline_stops += result.stats.stop_reason == "seconds"
            seed = _classical_seed(sub, segments, baseline)
            if seed:
                with torch.no_grad():
                    seed_score = -float(objective.scoring_loss(seed, [p.params for p in seed]))
                if seed_score > group_score:
                    chosen, params, group_score = seed, {p.id: p.params for p in seed}, seed_score
                    seeded += 1
        done += budget
        score_sum += group_score
        for p in chosen:
            rings = [t.detach().cpu().numpy().astype(np.float64) for t in params[p.id]]
            selected.append((rings, p.payload.segment))
    stats.update(totals)
    if search:
        stats["deadline_stops"] = deadline_stops
        stats["classical_kept"] = seeded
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
        "swap_neighbours": options.swap_neighbours,
        "regularise_deg": options.regularise_deg,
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


def render_preview(result: FloorplanResult, level: int | None = None) -> bytes:
    """PNG bytes: one level's density map with its rooms drawn over it; ``level`` None: the first one
    (the only one of a single-storey scan). Multi-storey previews name their level in a corner."""
    if not result.levels:
        if level not in (None, 0):
            raise InputError(f"the result has no level {level}")
        return preview_png(result.density.image, result.plan, result.density.transform)
    if level is None:
        chosen = result.levels[0]
    else:
        chosen = next((lv for lv in result.levels if lv.level == level), None)
        if chosen is None:
            known = ", ".join(str(lv.level) for lv in result.levels)
            raise InputError(f"the result has no level {level}; its levels are {known}")
    label = None
    if len(result.levels) > 1:
        label = f"level {chosen.level}"
        if chosen.floor_z is not None and chosen.ceiling_z is not None:
            label += f"  floor {chosen.floor_z:.2f} m  ceiling {chosen.ceiling_z:.2f} m"
    return preview_png(chosen.density.image, chosen.plan, chosen.density.transform, label=label)


def with_method(options: FloorplanOptions, method: str) -> FloorplanOptions:
    """A copy of ``options`` with another method."""
    return replace(options, method=method)
