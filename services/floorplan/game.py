"""The room proposal selection game (paper l.306) on the engine, and its decomposition for scale.

One level per room segment, one move per proposal of that segment plus the empty move (the
segment is a false positive). Proposals of *overlapping* segments are incompatible, so
alternative segmentations of the same rooms exclude each other.

Scale: segments that overlap no other segment's alternatives do not interact through the game's
rules, and the objective's terms are local, so the game splits into independent sub-games, the
connected components of the segment overlap graph, each searched in its own window of the map
with its own iteration budget (``split_games``). ``grouping="joint"`` keeps the paper's single tree.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from services.engine.game import Game, Objective, Proposal
from services.floorplan.metric import Window
from services.floorplan.objective import FloorplanObjective
from services.floorplan.proposals import RoomProposal
from services.floorplan.segments import Segment, incompatible_pairs


@dataclass
class SubGame:
    """Segments ``segments`` (indices), their proposals as engine ``Proposal``s, and the map ``window``."""

    segments: list[int]
    proposals: list[Proposal]
    window: Window

    @property
    def game(self) -> Game:
        return Game(self.proposals)


class MonteFloorObjective:
    """The engine's Objective protocol over a ``FloorplanObjective`` (params = ring tensors per proposal)."""

    def __init__(self, objective: FloorplanObjective) -> None:
        self.objective = objective

    def _segments(self, proposals: Sequence[Proposal]) -> list[int]:
        return [p.payload.segment for p in proposals]

    def refinement_loss(self, proposals: Sequence[Proposal], params: Sequence[list[torch.Tensor]]) -> torch.Tensor:
        return self.objective.loss(params, self._segments(proposals), self.objective.refinement)

    def scoring_loss(self, proposals: Sequence[Proposal], params: Sequence[list[torch.Tensor]]) -> torch.Tensor:
        return self.objective.loss(params, self._segments(proposals), self.objective.scoring)


def segment_groups(segments: Sequence[Segment], pairs: set[tuple[int, int]], grouping: str) -> list[list[int]]:
    """Connected components of the overlap graph (``grouping="overlap"``), or one group (``"joint"``)."""
    n = len(segments)
    if n == 0:
        return []
    if grouping == "joint":
        return [list(range(n))]
    rows = [i for i, _ in pairs]
    cols = [j for _, j in pairs]
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    return [list(np.flatnonzero(labels == g)) for g in range(count)]


def group_window(segments: Sequence[Segment], members: Sequence[int], shape: tuple[int, int], margin: int) -> Window:
    h, w = shape
    u0 = min(segments[k].bbox[0] for k in members) - margin
    v0 = min(segments[k].bbox[1] for k in members) - margin
    u1 = max(segments[k].bbox[2] for k in members) + margin
    v1 = max(segments[k].bbox[3] for k in members) + margin
    return max(0, u0), max(0, v0), min(w, u1), min(h, v1)


def split_games(
    segments: Sequence[Segment],
    proposals: Sequence[Sequence[RoomProposal]],
    shape: tuple[int, int],
    grouping: str = "overlap",
    margin: int = 8,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str = "cpu",
) -> list[SubGame]:
    """The sub-games of the scene (see module doc); segments without proposals are left out."""
    pairs = incompatible_pairs(segments)
    overlapping: dict[int, set[int]] = {i: set() for i in range(len(segments))}
    for i, j in pairs:
        overlapping[i].add(j)
        overlapping[j].add(i)
    ids: dict[int, list[int]] = {}
    next_id = 0
    for k, props in enumerate(proposals):
        ids[k] = list(range(next_id, next_id + len(props)))
        next_id += len(props)
    games = []
    for members in segment_groups(segments, pairs, grouping):
        members = [k for k in members if proposals[k]]
        if not members:
            continue
        engine_props = []
        for level, k in enumerate(members):
            blocked = frozenset(i for other in overlapping[k] for i in ids.get(other, []))
            for pid, prop in zip(ids[k], proposals[k], strict=True):
                params = [torch.as_tensor(r, dtype=dtype, device=device) for r in prop.rings]
                engine_props.append(Proposal(pid, level, params, blocked, prop))
        known = {p.id for p in engine_props}
        engine_props = [
            Proposal(p.id, p.level, p.params, frozenset(i for i in p.incompatible if i in known), p.payload)
            for p in engine_props
        ]
        games.append(SubGame(members, engine_props, group_window(segments, members, shape, margin)))
    return games


def objective_for(
    sub: SubGame, density: torch.Tensor, metric, segments: Sequence[Segment], **weights
) -> tuple[FloorplanObjective, Objective]:
    """The FloorplanObjective of a sub-game's window and its engine adapter."""
    masks = {k: segments[k].mask for k in sub.segments}
    core = FloorplanObjective(density, metric, masks, sub.window, **weights)
    return core, MonteFloorObjective(core)


def fit_proposals(
    proposals: Sequence[Sequence[RoomProposal]],
    segments: Sequence[Segment],
    density: torch.Tensor,
    metric,
    steps: int,
    learning_rate: float,
    margin: int = 8,
    deadline: float | None = None,
) -> list[list[RoomProposal]]:
    """Warm start of refinement: each proposal alone takes ``steps`` Adam steps on L (refinement weights)
    in its segment's window, so the search's per-leaf refinement starts from polygons already on the
    walls and only has to settle how the selected rooms fit together. With a ``deadline``
    (``time.perf_counter()``) a step is taken only while its estimated time still fits before it (the
    proposal's last step, else the seconds per vertex and window pixel measured so far); proposals
    with no step taken are kept as they are."""
    if steps <= 0 or (deadline is not None and time.perf_counter() >= deadline):
        return [list(p) for p in proposals]
    shape = tuple(density.shape)
    out: list[list[RoomProposal]] = []
    spent, work_done = 0.0, 0.0  # seconds and work (vertices x window pixels) of the steps taken
    for k, props in enumerate(proposals):
        if not props:
            out.append([])
            continue
        window = group_window(segments, [k], shape, margin)  # type: ignore[arg-type]
        core = FloorplanObjective(density, metric, {k: segments[k].mask}, window)
        fitted = []
        pixels = (window[2] - window[0]) * (window[3] - window[1])
        for prop in props:
            work = (sum(len(r) for r in prop.rings) + 1) * pixels
            rings = [
                torch.tensor(r, dtype=density.dtype, device=density.device, requires_grad=True) for r in prop.rings
            ]
            optimizer = torch.optim.Adam(rings, lr=learning_rate)
            last, taken = spent / work_done * work if work_done else 0.0, 0
            for _ in range(steps):
                t = time.perf_counter()
                if deadline is not None and t + last > deadline:
                    break
                optimizer.zero_grad(set_to_none=True)
                core.loss([rings], [k], core.refinement).backward()
                optimizer.step()
                last, taken = time.perf_counter() - t, taken + 1
                spent, work_done = spent + last, work_done + work
            if not taken:
                fitted.append(prop)
                continue
            fitted.append(
                RoomProposal(prop.segment, prop.d, [r.detach().cpu().numpy().astype(np.float64) for r in rings])
            )
        out.append(fitted)
    return out
