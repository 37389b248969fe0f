"""The ``seconds`` budget covers the whole run: earlier stages count, the search and its read-out fit in."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from services.engine.game import Game, Proposal
from services.engine.mcts import SearchConfig, mcts
from services.floorplan.pipeline import MIN_SEARCH_SHARE, FloorplanOptions, run_floorplan
from services.floorplan.segments import ClassicalSegmenter
from tests.floorplan.synthetic import draw_map, rect

MPP = 0.05


@pytest.fixture(autouse=True, scope="module")
def _warm_torch() -> None:
    """torch's first optimiser imports torch._dynamo (~2 s, once per process): done here, so that the
    small budgets below measure the pipeline."""
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])


def room_grid(rows: int = 3, cols: int = 4, size: int = 60) -> np.ndarray:
    """A grid of rooms with a door to the right and below each one."""
    rooms = [
        rect(8 + c * size, 8 + r * size, 8 + (c + 1) * size, 8 + (r + 1) * size)
        for r in range(rows)
        for c in range(cols)
    ]
    doors = []
    for r in range(rows):
        for c in range(cols):
            u, v = 8 + (c + 1) * size, 8 + r * size + size // 2
            if c + 1 < cols:
                doors.append(((u, v - 5), (u, v + 5)))
            u, v = 8 + c * size + size // 2, 8 + (r + 1) * size
            if r + 1 < rows:
                doors.append(((u - 5, v), (u + 5, v)))
    return draw_map((16 + rows * size, 16 + cols * size), rooms, doors=doors)


class SlowSegmenter:
    """The classical segmenter, then a nap: an earlier stage that spends part (or all) of the budget."""

    def __init__(self, nap_s: float) -> None:
        self.nap_s = nap_s

    def __call__(self, evidence):
        segments = ClassicalSegmenter()(evidence)
        time.sleep(self.nap_s)
        return segments


def valid_plan(result) -> bool:
    return bool(result.plan.rooms) and all(
        room.polygon.is_valid and room.polygon.area > 0 for room in result.plan.rooms
    )


def test_a_tiny_budget_stops_the_search_on_the_deadline_and_still_gives_a_plan() -> None:
    image = room_grid()
    seconds = 1.0
    options = FloorplanOptions(iterations=100_000, seconds=seconds, resolution_m=MPP, grouping="joint")
    start = time.perf_counter()
    result = run_floorplan(image, options)
    elapsed = time.perf_counter() - start
    # One tree of a dozen segments can neither be exhausted nor run 100 000 iterations in 1 s.
    assert result.stats["groups"] == 1 and result.stats["deadline_stops"] == 1
    assert 1 <= result.stats["iterations"] < 100_000
    assert valid_plan(result)
    assert elapsed < seconds + 5.0  # generous: the search and read-out end near the deadline


def test_earlier_stages_count_against_the_budget() -> None:
    image = room_grid(2, 2)
    seconds, nap = 3.0, 1.0
    options = FloorplanOptions(iterations=20, seconds=seconds, resolution_m=MPP, segmenter=SlowSegmenter(nap))
    result = run_floorplan(image, options)
    assert result.timings["segments"] >= nap
    # The search gets what the segments left, not the whole budget.
    assert 0 < result.stats["search_budget_s"] <= seconds - nap
    assert valid_plan(result)


def test_a_deadline_spent_before_the_search_still_gives_a_plan() -> None:
    image = room_grid(2, 2)
    seconds = 0.2
    options = FloorplanOptions(iterations=500, seconds=seconds, resolution_m=MPP, segmenter=SlowSegmenter(2 * seconds))
    result = run_floorplan(image, options)
    # The search still gets its minimal share, every sub-game at least one iteration.
    assert result.stats["search_budget_s"] >= 0.5 * MIN_SEARCH_SHARE * seconds
    assert result.stats["iterations"] >= result.stats["groups"] >= 1
    assert valid_plan(result)


def test_without_a_budget_the_iterations_decide() -> None:
    image = room_grid(2, 2)
    result = run_floorplan(image, FloorplanOptions(iterations=40, resolution_m=MPP))
    assert "search_budget_s" not in result.stats and result.stats["deadline_stops"] == 0
    # Every read-out took all its final steps (10 per sub-game that selected a room).
    assert result.stats["final_steps"] > 0 and result.stats["final_steps"] % 10 == 0


def test_storeys_share_the_budget() -> None:
    from tests.io.helpers import two_storeys

    points = two_storeys(np.random.default_rng(0))
    seconds = 4.0
    result = run_floorplan(points, FloorplanOptions(iterations=500, seconds=seconds))
    assert len(result.levels) == 2
    # The lower storey gets at most half of what was left when it started; the upper one the rest.
    assert 0 < result.levels[0].stats["search_budget_s"] <= seconds / 2
    assert all(level.plan.rooms for level in result.levels)


class SlowTargets:
    """Each proposal's points pulled to a target; every refinement step takes ``nap_s``."""

    def __init__(self, targets: list[torch.Tensor], nap_s: float) -> None:
        self.targets = targets
        self.nap_s = nap_s

    def _loss(self, proposals, params) -> torch.Tensor:
        terms = [((ps[0] - self.targets[p.level]) ** 2).mean() for p, ps in zip(proposals, params, strict=True)]
        return torch.stack(terms).sum() - len(proposals) if terms else torch.zeros(())

    def refinement_loss(self, proposals, params) -> torch.Tensor:
        time.sleep(self.nap_s)
        return self._loss(proposals, params)

    def scoring_loss(self, proposals, params) -> torch.Tensor:
        return self._loss(proposals, params)


def test_the_final_refinement_takes_only_the_steps_that_fit() -> None:
    gen = torch.Generator().manual_seed(0)
    targets = [torch.rand(4, 2, generator=gen) for _ in range(3)]
    props = [
        Proposal(id=2 * lv + k, level=lv, params=[targets[lv] + torch.randn(4, 2, generator=gen)])
        for lv in range(3)
        for k in range(2)
    ]
    seconds, steps = 1.0, 10_000
    config = SearchConfig(
        iterations=10_000, seconds=seconds, refine_steps=1, final_refine_steps=steps, learning_rate=0.1
    )
    result = mcts(Game(props), SlowTargets(targets, 0.01), config)
    # Its reserve (10 000 steps of 10 ms) exceeds the budget: one iteration, then the steps that fit.
    assert result.stats.stop_reason == "seconds" and result.stats.iterations >= 1
    assert 0 < result.stats.final_steps < steps
    assert result.stats.elapsed_s < seconds + 5.0
