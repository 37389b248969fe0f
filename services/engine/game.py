"""Proposals selection game (paper l.196): pick a subset of proposals that best explains a scene.

A game holds a pool of proposals. Proposals are grouped into *levels* (mutually exclusive choices,
e.g. the polygon variants of one room segment); the tree decides the levels in increasing order,
and each decision is one proposal of the level still in the pool or the *empty* move (skip the
level). Selecting a proposal removes its level and everything incompatible with it from the pool;
the game ends when the pool is empty. A level whose proposals were all removed is skipped, so
every non-terminal state has at least one move (the empty move) and no path dead-ends.

States are immutable and cheap: bitmasks over the proposals (indexed in level order), so that
the search loop stays lean. Applications add rules by overriding :meth:`Game.legal_moves`
(e.g. MonteRoom's corner consistency: a choice can force or forbid choices below).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import torch

from services.errors import InputError


@dataclass(eq=False)
class Proposal:
    """One candidate element of the solution.

    ``params``: initial refinable parameters (e.g. one (n_i, 2) vertex tensor per ring); the
    search never mutates them (refinement works on copies). ``incompatible``: ids that cannot be
    selected together with this one (made symmetric by the game; ids absent from
    the game are ignored). ``payload``: application data.
    """

    id: int
    level: int
    params: list[torch.Tensor] = field(default_factory=list)
    incompatible: frozenset[int] = frozenset()
    payload: Any = None


@dataclass(frozen=True, slots=True)
class GameState:
    """A position of the game: ``pool`` and ``selected`` are bitmasks over ``Game.proposals``.

    ``selected_ids`` keeps the selection in move order (ids).
    """

    pool: int
    selected: int
    selected_ids: tuple[int, ...] = ()

    @property
    def is_over(self) -> bool:
        """The pool is empty."""
        return self.pool == 0


#: The empty move: skip the current level.
EMPTY = None
Move = Proposal | None


@runtime_checkable
class Objective(Protocol):
    """L = L_s + L_reg (paper Eq. obj_term), lower is better; the search score is -scoring_loss.

    ``params[i]`` are the (possibly refined) parameters of ``proposals[i]``. Both may be called
    with an empty selection. ``refinement_loss`` must be differentiable w.r.t. ``params``;
    ``scoring_loss`` is called under ``torch.no_grad()`` and may be cheaper or exact.
    """

    def refinement_loss(self, proposals: Sequence[Proposal], params: Sequence[list[torch.Tensor]]) -> torch.Tensor:
        """Differentiable loss to minimise by refinement (scalar tensor)."""
        ...

    def scoring_loss(self, proposals: Sequence[Proposal], params: Sequence[list[torch.Tensor]]) -> torch.Tensor:
        """Loss whose negation is the search score (scalar tensor or float)."""
        ...


class Game:
    """Pool of proposals grouped into levels; each level also has an empty move.

    Subclass and override :meth:`legal_moves` to add rules. ``proposals`` are stored sorted by
    (level, input order); ``index[id]`` is a proposal's bit position.
    """

    def __init__(self, proposals: Sequence[Proposal]):
        ids = [p.id for p in proposals]
        if len(set(ids)) != len(ids):
            raise InputError("proposal ids must be unique within a game")
        order = sorted(range(len(proposals)), key=lambda i: (proposals[i].level, i))
        self.proposals: list[Proposal] = [proposals[i] for i in order]
        self.index: dict[int, int] = {p.id: k for k, p in enumerate(self.proposals)}
        self.by_id: dict[int, Proposal] = {p.id: p for p in self.proposals}
        self.levels: list[int] = sorted({p.level for p in self.proposals})
        self.full_pool: int = (1 << len(self.proposals)) - 1
        self._level_mask: dict[int, int] = {}
        for k, p in enumerate(self.proposals):
            self._level_mask[p.level] = self._level_mask.get(p.level, 0) | (1 << k)
        # removed[k]: bits leaving the pool when proposal k is selected (its level, incompatible ones).
        blocked = [0] * len(self.proposals)
        for k, p in enumerate(self.proposals):
            for other in p.incompatible:
                j = self.index.get(other)
                if j is None:  # not in this game (e.g. pruned): nothing to exclude
                    continue
                blocked[k] |= 1 << j
                blocked[j] |= 1 << k
        self._removed = [blocked[k] | self._level_mask[p.level] for k, p in enumerate(self.proposals)]

    # -- state machine -------------------------------------------------------------------------
    def initial_state(self) -> GameState:
        """The full pool, nothing selected."""
        return GameState(self.full_pool, 0, ())

    def current_level(self, state: GameState) -> int | None:
        """The level decided next: the lowest level with a proposal still in the pool (None: over)."""
        if state.pool == 0:
            return None
        low = (state.pool & -state.pool).bit_length() - 1
        return self.proposals[low].level

    def pool_of_level(self, state: GameState, level: int) -> Iterator[Proposal]:
        """Proposals of ``level`` still in the pool, in game order."""
        bits = state.pool & self._level_mask.get(level, 0)
        while bits:
            low = bits & -bits
            yield self.proposals[low.bit_length() - 1]
            bits ^= low

    def legal_moves(self, state: GameState) -> list[Move]:
        """Moves at ``state``: the current level's pooled proposals, then the empty move (None).

        Override to add rules. Return a subset to forbid choices, a single proposal without the
        empty move to force one; an empty list ends the game. The search calls this once per
        tree node and trusts that each returned proposal is in ``state.pool``.
        """
        level = self.current_level(state)
        if level is None:
            return []
        moves: list[Move] = list(self.pool_of_level(state, level))
        moves.append(EMPTY)
        return moves

    def step(self, state: GameState, move: Move) -> GameState:
        """The state after ``move`` (a pooled proposal, or None = skip the current level)."""
        if move is None:
            level = self.current_level(state)
            if level is None:
                raise InputError("the game is over: no move left")
            return GameState(state.pool & ~self._level_mask[level], state.selected, state.selected_ids)
        k = self.index[move.id]
        if not state.pool >> k & 1:
            raise InputError(f"proposal {move.id} is not in the pool")
        return GameState(state.pool & ~self._removed[k], state.selected | (1 << k), (*state.selected_ids, move.id))

    def is_terminal(self, state: GameState, moves: Sequence[Move] | None = None) -> bool:
        """True when no move is left (``moves``: the already computed legal moves, if any)."""
        return len(self.legal_moves(state) if moves is None else moves) == 0

    def selection(self, state: GameState) -> list[Proposal]:
        """The selected proposals in move order."""
        return [self.by_id[i] for i in state.selected_ids]

    def compatible(self, ids: Sequence[int]) -> bool:
        """Whether the proposals ``ids`` can be selected together (one per level, no incompatibility)."""
        mask = 0
        for i in ids:
            k = self.index[i]
            if mask >> k & 1:
                return False
            mask |= self._removed[k]
        return True
