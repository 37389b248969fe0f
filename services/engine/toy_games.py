"""Seeded toy games for tests and benchmarks: additive + pairwise scores, with a brute-force optimum."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from services.engine.game import Game, Proposal


@dataclass
class ToyGame:
    """A random game: ``unary[k]`` per proposal, ``pair[k, j]`` interactions; score = sum of both."""

    game: Game
    unary: np.ndarray
    pair: np.ndarray
    level_sizes: list[int]


class ToyObjective:
    """L = -(sum_i unary[i] + sum_{i<j} pair[i, j]) over the selected proposals; pure Python, cheap."""

    def __init__(self, unary: np.ndarray, pair: np.ndarray):
        self.unary = unary.tolist()
        self.pair = pair.tolist()
        self.calls = 0

    def _value(self, proposals: Sequence[Proposal]) -> float:
        self.calls += 1
        ks = [p.payload for p in proposals]
        total = sum(self.unary[k] for k in ks)
        for a, i in enumerate(ks):
            row = self.pair[i]
            for j in ks[a + 1 :]:
                total += row[j]
        return -total

    def refinement_loss(self, proposals, params):
        return torch.tensor(self._value(proposals))

    def scoring_loss(self, proposals, params):
        return self._value(proposals)


def make_toy_game(seed: int, incompatible_fraction: float = 0.1, pair_scale: float = 0.7) -> ToyGame:
    """6-8 levels of 3-4 proposals (plus the empty move), N(0, 1) unary and sparse N(0, pair_scale)
    pairwise scores (30 % of pairs); ``incompatible_fraction`` of cross-level pairs are incompatible."""
    rng = np.random.default_rng(seed)
    n_levels = int(rng.integers(6, 9))
    sizes = [int(rng.integers(3, 5)) for _ in range(n_levels)]
    n = sum(sizes)
    unary = rng.normal(0.0, 1.0, n)
    pair = np.triu(rng.normal(0.0, pair_scale, (n, n)) * (rng.random((n, n)) < 0.3), 1)
    pair = pair + pair.T
    level_of = np.repeat(np.arange(n_levels), sizes)
    incompatible: list[set[int]] = [set() for _ in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            if level_of[i] != level_of[j] and rng.random() < incompatible_fraction:
                incompatible[i].add(j)
                incompatible[j].add(i)
    proposals = [
        Proposal(
            id=100 + k, level=int(level_of[k]), incompatible=frozenset(100 + j for j in incompatible[k]), payload=k
        )
        for k in range(n)
    ]
    return ToyGame(Game(proposals), unary, pair, sizes)


def brute_force(toy: ToyGame) -> float:
    """Best score over every legal selection (one proposal or none per level, no incompatible pair)."""
    return float(all_scores(toy).max())


def all_scores(toy: ToyGame) -> np.ndarray:
    """Scores of every legal selection, enumerated level by level (incompatible pairs dropped early)."""
    n = len(toy.unary)
    incompat = np.zeros((n + 1, n + 1), dtype=bool)  # index n = the empty move
    for p in toy.game.proposals:
        for q in p.incompatible:
            incompat[p.payload, toy.game.by_id[q].payload] = True
    unary = np.append(toy.unary, 0.0)
    pair = np.zeros((n + 1, n + 1))
    pair[:n, :n] = toy.pair
    chosen = np.zeros((1, 0), dtype=np.int64)  # (C, levels so far)
    total = np.zeros(1)
    start = 0
    for m in toy.level_sizes:
        options = np.append(np.arange(start, start + m), n)  # (m + 1,)
        start += m
        add = np.broadcast_to(unary[options], (len(total), m + 1)).copy()
        ok = np.ones((len(total), m + 1), dtype=bool)
        for a in range(chosen.shape[1]):
            add += pair[chosen[:, a, None], options[None, :]]
            ok &= ~incompat[chosen[:, a, None], options[None, :]]
        rows, cols = np.nonzero(ok)
        total = (total[:, None] + add)[rows, cols]
        chosen = np.concatenate([chosen[rows], options[cols, None]], axis=1)
    return total
