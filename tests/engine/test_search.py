"""MCTS with refinement on proposals selection games: optimality, refinement, budgets, rules."""

from __future__ import annotations

import itertools
import random
import time

import pytest
import torch

from services.engine.game import Game, GameState, Move, Proposal
from services.engine.mcts import SearchConfig, mcts
from services.engine.toy_games import ToyObjective, all_scores, make_toy_game
from services.errors import Cancelled, InputError

#: Shares of the 100 seeded toy games on which MCTS (N = 500, default config) must reach the
#: brute-force optimum (the issue's target), and one of the TOP_K best legal selections. Measured
#: 0.95 here and 0.98 on games 2000-2099; the paper's plain search (uniform rollouts, no
#: neighbourhood phase) reaches 0.58.
OPTIMUM_RATE = 0.95
TOP_K, TOP_K_RATE = 20, 0.98


class RecordingObjective(ToyObjective):
    """ToyObjective that records every scored selection (as a tuple of proposal ids)."""

    def __init__(self, toy):
        super().__init__(toy.unary, toy.pair)
        self.seen: list[tuple[int, ...]] = []

    def scoring_loss(self, proposals, params):
        self.seen.append(tuple(p.id for p in proposals))
        return super().scoring_loss(proposals, params)


def random_search_best(toy, evaluations: int, seed: int) -> float:
    rng = random.Random(seed)
    objective = ToyObjective(toy.unary, toy.pair)
    best = -float("inf")
    for _ in range(evaluations):
        state = toy.game.initial_state()
        while moves := toy.game.legal_moves(state):
            state = toy.game.step(state, rng.choice(moves))
        best = max(best, -objective.scoring_loss(toy.game.selection(state), None))
    return best


def test_finds_the_brute_force_optimum_on_100_seeded_games() -> None:
    found = top = found_random = 0
    for seed in range(100):
        toy = make_toy_game(seed)
        scores = all_scores(toy)
        result = mcts(toy.game, ToyObjective(toy.unary, toy.pair), SearchConfig(iterations=500, seed=seed))
        assert result.score <= scores.max() + 1e-9
        found += abs(result.score - scores.max()) < 1e-9
        top += int((scores > result.score + 1e-9).sum()) < TOP_K
        found_random += abs(random_search_best(toy, 500, seed) - scores.max()) < 1e-9
    assert found >= OPTIMUM_RATE * 100, f"optimum found in {found}/100 games"
    assert top >= TOP_K_RATE * 100, f"a top-{TOP_K} selection found in {top}/100 games"
    assert found >= 2 * found_random, f"MCTS {found}/100 vs random search {found_random}/100"


def test_incompatibility_and_levels_are_respected() -> None:
    toy = make_toy_game(5, incompatible_fraction=0.3)
    objective = RecordingObjective(toy)
    result = mcts(toy.game, objective, SearchConfig(iterations=300, seed=1))
    assert len(objective.seen) == result.stats.evaluations > 50
    for ids in [*objective.seen, tuple(p.id for p in result.selected)]:
        props = [toy.game.by_id[i] for i in ids]
        assert len({p.level for p in props}) == len(props)
        for p, q in itertools.combinations(props, 2):
            assert q.id not in p.incompatible and p.id not in q.incompatible


def test_exhausted_tree_stops_without_crash_and_scores_each_set_once() -> None:
    toy = make_toy_game(2)
    small = Game([p for p in toy.game.proposals if p.level < 3])
    objective = RecordingObjective(toy)
    result = mcts(small, objective, SearchConfig(iterations=100_000, seed=0))
    assert result.stats.stop_reason == "exhausted"
    assert len(objective.seen) == len({frozenset(s) for s in objective.seen})  # never scored twice
    ids = [p.id for p in small.proposals]
    n_sets = sum(small.compatible(c) for r in range(4) for c in itertools.combinations(ids, r))
    assert result.stats.evaluations == n_sets
    best = max(-objective._value([small.by_id[i] for i in s]) for s in objective.seen)
    assert result.score == pytest.approx(best)


def test_single_proposal_levels_keep_their_empty_move() -> None:
    # Each level holds one proposal; the optimum skips the first level and keeps the second.
    a, b = Proposal(id=1, level=0, payload=0), Proposal(id=2, level=1, payload=1)

    class Obj:
        def scoring_loss(self, proposals, params):
            ids = {p.id for p in proposals}
            return (1.0 if 1 in ids else 0.0) - (2.0 if 2 in ids else 0.0)

        refinement_loss = scoring_loss

    result = mcts(Game([a, b]), Obj(), SearchConfig(iterations=50))
    assert [p.id for p in result.selected] == [2] and result.score == 2.0
    assert result.stats.stop_reason == "exhausted" and result.stats.evaluations == 4


def test_empty_game_returns_the_empty_solution() -> None:
    class Obj:
        def scoring_loss(self, proposals, params):
            return 0.5

        refinement_loss = scoring_loss

    result = mcts(Game([]), Obj(), SearchConfig(iterations=10, refine_steps=3, final_refine_steps=3))
    assert result.selected == [] and result.score == -0.5 and result.stats.stop_reason == "exhausted"


def test_iteration_budget_progress_and_trace() -> None:
    toy = make_toy_game(3)
    calls: list[tuple[int, float, float]] = []
    objective = ToyObjective(toy.unary, toy.pair)
    result = mcts(toy.game, objective, SearchConfig(iterations=37), progress=lambda *a: calls.append(a))
    assert result.stats.iterations == 37 == len(calls) == len(result.stats.score_trace)
    assert [c[0] for c in calls] == list(range(1, 38))
    best = [c[1] for c in calls]
    assert best == sorted(best) and best[-1] == max(result.stats.score_trace) <= result.score + 1e-12
    assert result.stats.stop_reason == "iterations"


def test_seconds_budget() -> None:
    toy = make_toy_game(4)

    class Slow(ToyObjective):
        def scoring_loss(self, proposals, params):
            time.sleep(0.01)
            return super().scoring_loss(proposals, params)

    start = time.perf_counter()
    result = mcts(toy.game, Slow(toy.unary, toy.pair), SearchConfig(iterations=10_000, seconds=0.3))
    assert result.stats.stop_reason == "seconds"
    assert 5 < result.stats.iterations < 100 and time.perf_counter() - start < 3.0


def test_cancellation_raises_or_returns_best_so_far() -> None:
    toy = make_toy_game(6)
    polls = iter(range(1000))
    with pytest.raises(Cancelled):
        mcts(toy.game, ToyObjective(toy.unary, toy.pair), SearchConfig(), cancelled=lambda: next(polls) >= 10)
    polls = iter(range(1000))
    config = SearchConfig(return_on_cancel=True)
    result = mcts(toy.game, ToyObjective(toy.unary, toy.pair), config, cancelled=lambda: next(polls) >= 10)
    assert result.stats.stop_reason == "cancelled" and result.stats.iterations == 10


def test_search_variants_stay_legal_and_deterministic() -> None:
    toy = make_toy_game(9)
    config = SearchConfig(iterations=300, seed=2, mean_weight=1.0, rollout_incumbent=0.5, exploration=0.5)
    runs = [mcts(toy.game, RecordingObjective(toy), config) for _ in range(2)]
    assert runs[0].stats.score_trace == runs[1].stats.score_trace
    assert toy.game.compatible([p.id for p in runs[0].selected])
    assert runs[0].score >= mcts(toy.game, ToyObjective(toy.unary, toy.pair), SearchConfig(iterations=1)).score


def test_deterministic_under_a_seed() -> None:
    toy = make_toy_game(8)
    runs = [mcts(toy.game, ToyObjective(toy.unary, toy.pair), SearchConfig(iterations=200, seed=s)) for s in (3, 3, 4)]
    assert runs[0].stats.score_trace == runs[1].stats.score_trace
    assert [p.id for p in runs[0].selected] == [p.id for p in runs[1].selected]
    assert runs[0].stats.nodes == runs[1].stats.nodes
    assert runs[0].stats.score_trace != runs[2].stats.score_trace


class AnyOrderGame(Game):
    """Rule change through the hook: any pooled proposal may be picked next (no level order),
    plus a 'stop' move, so one set is reachable along several paths."""

    def legal_moves(self, state: GameState) -> list[Move]:
        if state.pool == 0:
            return []
        return [p for p in self.proposals if state.pool >> self.index[p.id] & 1] + [None]

    def step(self, state: GameState, move: Move) -> GameState:
        if move is None:
            return GameState(0, state.selected, state.selected_ids)
        return super().step(state, move)


def test_cache_is_keyed_by_the_set_not_the_order() -> None:
    props = [Proposal(id=i, level=i, payload=i) for i in range(4)]
    unary = torch.tensor([1.0, -0.5, 0.7, 0.2]).numpy()
    objective = RecordingObjective(type("T", (), {"unary": unary, "pair": torch.zeros(4, 4).numpy()})())
    result = mcts(AnyOrderGame(props), objective, SearchConfig(iterations=400, seed=0))
    assert result.stats.cache_hits > 0
    assert len(objective.seen) == len({frozenset(s) for s in objective.seen}) == 16  # each set once
    assert {p.id for p in result.selected} == {0, 2, 3}


class ForcingGame(Game):
    """MonteRoom-style rule: choosing proposal 10 forces proposal 21 on level 2."""

    def legal_moves(self, state: GameState) -> list[Move]:
        moves = super().legal_moves(state)
        if 10 in state.selected_ids and self.current_level(state) == 2:
            return [m for m in moves if m is not None and m.id == 21] or moves
        return moves


def test_legal_moves_hook_can_force_a_choice() -> None:
    props = [Proposal(id=10 * lv + k, level=lv, payload=3 * lv + k) for lv in range(3) for k in range(3)]
    toy = type("T", (), {"unary": torch.linspace(-1, 1, 9).numpy(), "pair": torch.zeros(9, 9).numpy()})()
    objective = RecordingObjective(toy)
    mcts(ForcingGame(props), objective, SearchConfig(iterations=300))
    with_10 = [s for s in objective.seen if 10 in s]
    assert with_10 and all(21 in s for s in with_10)


class TargetObjective:
    """Proposals are perturbed copies of a per-level target polygon: L = sum_levels (mean squared
    vertex error of the chosen copy, or MISS if the level is skipped)."""

    MISS = 4.0

    def __init__(self, targets: list[torch.Tensor]):
        self.targets = targets

    def refinement_loss(self, proposals, params):
        chosen = {p.level: ps[0] for p, ps in zip(proposals, params, strict=True)}
        losses = [
            ((chosen[lv] - t) ** 2).sum(1).mean() if lv in chosen else torch.tensor(self.MISS)
            for lv, t in enumerate(self.targets)
        ]
        return torch.stack(losses).sum()

    scoring_loss = refinement_loss


def perturbed_game(seed: int) -> tuple[Game, TargetObjective]:
    gen = torch.Generator().manual_seed(seed)
    targets, props = [], []
    for lv in range(5):
        target = torch.rand(6, 2, generator=gen) * 20
        targets.append(target)
        for k, sigma in enumerate((1.0, 1.5, 2.0)):
            props.append(Proposal(id=10 * lv + k, level=lv, params=[target + sigma * torch.randn(6, 2, generator=gen)]))
    return Game(props), TargetObjective(targets)


@pytest.mark.parametrize("share", [False, True])
def test_refinement_lowers_the_objective_and_beats_plain_search(share: bool) -> None:
    game, objective = perturbed_game(0)
    originals = [p.params[0].clone() for p in game.proposals]
    plain = mcts(game, objective, SearchConfig(iterations=150, seed=0))
    config = SearchConfig(
        iterations=150, seed=0, refine_steps=5, learning_rate=0.3, final_refine_steps=20, share_refined=share
    )
    refined = mcts(game, objective, config)
    assert refined.score > plain.score + 1.0
    assert refined.stats.refinements >= 150 * 5
    # The returned parameters are the refined ones: re-scoring them gives the reported score.
    params = [refined.params[p.id] for p in refined.selected]
    assert -float(objective.scoring_loss(refined.selected, params)) == pytest.approx(refined.score, rel=1e-5)
    for p in refined.selected:
        before = float(((p.params[0] - objective.targets[p.level]) ** 2).sum(1).mean())
        after = float(((refined.params[p.id][0] - objective.targets[p.level]) ** 2).sum(1).mean())
        assert after < before
    assert all(torch.equal(p.params[0], o) for p, o in zip(game.proposals, originals, strict=True))


def test_final_refinement_without_search_refinement() -> None:
    game, objective = perturbed_game(1)
    plain = mcts(game, objective, SearchConfig(iterations=100))
    final = mcts(game, objective, SearchConfig(iterations=100, final_refine_steps=30, learning_rate=0.3))
    assert final.score > plain.score


@pytest.mark.parametrize(
    "config",
    [
        SearchConfig(iterations=0),
        SearchConfig(seconds=0.0),
        SearchConfig(refine_steps=-1),
        SearchConfig(refine_steps=2, learning_rate=0.0),
        SearchConfig(exploration_decay=2.0),
        SearchConfig(mean_weight=1.5),
        SearchConfig(rollout_incumbent=-0.1),
    ],
)
def test_invalid_config_is_rejected(config: SearchConfig) -> None:
    toy = make_toy_game(0)
    with pytest.raises(InputError):
        mcts(toy.game, ToyObjective(toy.unary, toy.pair), config)


def test_game_rejects_bad_proposals() -> None:
    with pytest.raises(InputError):
        Game([Proposal(id=1, level=0), Proposal(id=1, level=1)])
    game = Game([Proposal(id=1, level=0, incompatible=frozenset({7, 2})), Proposal(id=2, level=1)])
    assert not game.compatible([2, 1]) and game.compatible([1])


def test_neighbourhood_swaps_one_room_for_two_and_two_for_one() -> None:
    """A merged room (level 0) conflicts with its two parts (levels 1 and 2): from the merged room the
    neighbourhood reaches both parts in one step, and from the parts the merged room."""
    from services.engine.mcts import _Search

    merged = Proposal(id=1, level=0, incompatible=frozenset({2, 3}))
    left, right = Proposal(id=2, level=1), Proposal(id=3, level=2)
    other = Proposal(id=4, level=3)
    game = Game([merged, left, right, other])
    objective = ToyObjective(torch.zeros(4).numpy(), torch.zeros(4, 4).numpy())
    search = _Search(game, objective, SearchConfig(swap_neighbours=True))
    assert frozenset({2, 3, 4}) in set(search._enumerate_neighbours(frozenset({1, 4})))
    assert frozenset({1, 4}) in set(search._enumerate_neighbours(frozenset({2, 3, 4})))
    plain = _Search(game, objective, SearchConfig())
    assert frozenset({2, 3, 4}) not in set(plain._enumerate_neighbours(frozenset({1, 4})))
