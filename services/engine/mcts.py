"""MCTS with refinement for proposals selection games (paper l.235).

One iteration:

1. *Selection*: from the root, descend through fully expanded nodes by UCB
   ``Q(child) + c(t) * sqrt(2 ln N(parent) / n(child))``. ``Q`` is the child's best backed-up
   score (max backup; ``mean_weight`` blends in the mean). Scores have an arbitrary scale, so
   ``Q`` is normalised to [0, 1] by the running min and max of all scores seen so far in this
   search: ``(Q - min) / (max - min)`` (0 while all scores are equal). The exploration weight
   therefore means the same for every objective; ``c(t)`` decays linearly from ``exploration``
   to ``exploration * (1 - exploration_decay)`` over the budget (iterations or seconds).
2. *Expansion*: at the first node with an untried move, take a random untried move.
3. *Simulation*: legal moves until the game ends; the path is kept in the tree (as in
   MonteScene), so every node remembers the best complete solution seen through it. The paper
   simulates uniformly (``rollout_policy="random"``); the default ``"mast"`` (Move-Average
   Sampling Technique) takes, with probability 1 - ``mast_epsilon``, the move whose solutions
   scored best on average so far, which matters because a proposal's worth depends little on the
   levels above it, while uniform rollouts leave every level below the third nearly random.
4. *Evaluation*: score = -L(P) of the selected set. With refinement (``refine_steps`` = K > 0)
   the solution first takes K Adam steps on its own parameter copies (fresh Adam per solution);
   a later visit continues from them. Scores are cached by the *set* of selected proposals
   (order-free): a set is scored again only while its refinement is still improving.
5. *Back-up*: every node on the path takes the max of its score and the new one.

A leaf is *exhausted* once its score cannot change (no refinement, or refinement converged); a
node is exhausted when all its moves are tried and exhausted. Selection skips exhausted children
and the search stops early when the root is exhausted (no crash, no dead end).

Neighbourhood phase (not in the paper): in the last ``neighbourhood_fraction`` of the budget an
iteration follows a prescribed path instead of UCB: the incumbent with one level changed (another
proposal or the empty move; a proposal that conflicts with other choices replaces them, and the
levels they blocked take their first proposal that fits: one room for two, or two for one), then
the same around the next-best solutions found (up to ``neighbourhood_centres``); once all are
scored it falls back to plain iterations. These paths go
through the same tree, cache, refinement and back-up. On the seeded toy games this lifts the
optimum-found rate at N = 500 from 0.58 to 0.95 (``bench/engine.py``).

Final read-out: descend by best score to a leaf, then ``final_refine_steps`` more Adam steps
from that solution's best parameters (kept only if they score at least as well).

Time budget (``seconds``): it covers the whole call, read-out included. At least one iteration
runs (so there is always a complete solution to read out); after that an iteration starts only
while the time left covers it (the mean iteration so far) plus the read-out's final refinement
(``final_refine_steps`` times the incumbent's measured seconds per Adam step, plus one scoring),
and the final refinement takes its steps one by one only while each still fits before the deadline.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import torch

from services.engine.game import Game, GameState, Move, Objective, Proposal
from services.engine.refine import Refinement
from services.errors import Cancelled, InputError

#: Estimated cost of one Adam step (forward and backward) in scorings, where none was measured.
BACKWARD_FACTOR = 3.0


@dataclass
class SearchConfig:
    """Search budget and constants.

    ``iterations``: N (paper: 500); ``seconds``: wall-clock budget of the whole call, final
    read-out included (None: none; see the module doc); the search stops at whichever comes first.
    ``refine_steps``: K Adam steps per leaf visit (0: no refinement), ``learning_rate``: Adam's;
    ``final_refine_steps``: Adam steps on the read-out solution.
    ``exploration``: UCB weight on normalised scores; ``exploration_decay`` in [0, 1]: the fraction
    of it lost linearly over the budget. ``mean_weight`` in [0, 1] blends the mean backed-up score
    into the exploitation term (0: the paper's max backup, 1: MonteScene's "AVG" mode).
    ``rollout_incumbent`` in [0, 1]: probability that a simulation step repeats the best solution's
    choice (0: the paper's uniform random simulation). ``share_refined``: a new solution starts
    each proposal from its parameters in the best-scoring refined solution containing it (as
    MonteScene's shared parameters; Adam state stays per solution), else from the proposal's own.
    ``refine_tolerance``: a refined leaf is converged when one
    visit improves its loss by less than this (relative), and is then scored from the cache.
    ``return_on_cancel``: return the best so far instead of raising Cancelled.
    ``rollout_policy``: "random" (the paper) or "mast" (see the module docstring), with
    ``mast_epsilon`` the share of uniform moves; ``neighbourhood_fraction`` of the budget (by
    iterations or seconds) at the end runs the neighbourhood phase around up to
    ``neighbourhood_centres`` best solutions (0 disables it); ``swap_neighbours``: a level's proposal
    that conflicts with the centre's other choices is tried too, the conflicting ones dropped and the
    levels they blocked refilled (a merge or a split in one step).
    """

    iterations: int = 500
    seconds: float | None = None
    refine_steps: int = 0
    learning_rate: float = 0.05
    exploration: float = 1.0
    exploration_decay: float = 0.5
    final_refine_steps: int = 0
    refine_tolerance: float = 1e-4
    rollout_incumbent: float = 0.0
    share_refined: bool = False
    mean_weight: float = 0.0
    rollout_policy: str = "mast"
    mast_epsilon: float = 0.3
    neighbourhood_fraction: float = 0.6
    neighbourhood_centres: int = 50
    swap_neighbours: bool = False
    seed: int = 0
    return_on_cancel: bool = False

    def validate(self) -> None:
        """Raise InputError naming the first invalid field."""
        if self.iterations < 1:
            raise InputError(f"iterations must be >= 1, got {self.iterations}")
        if self.seconds is not None and not self.seconds > 0:
            raise InputError(f"seconds must be > 0, got {self.seconds}")
        if self.refine_steps < 0 or self.final_refine_steps < 0:
            raise InputError("refine_steps and final_refine_steps must be >= 0")
        if (self.refine_steps or self.final_refine_steps) and not self.learning_rate > 0:
            raise InputError(f"learning_rate must be > 0, got {self.learning_rate}")
        if not 0 <= self.rollout_incumbent <= 1:
            raise InputError(f"rollout_incumbent must be in [0, 1], got {self.rollout_incumbent}")
        if self.rollout_policy not in ("random", "mast"):
            raise InputError(f"rollout_policy must be 'random' or 'mast', got {self.rollout_policy!r}")
        if not 0 <= self.mast_epsilon <= 1 or not 0 <= self.neighbourhood_fraction <= 1:
            raise InputError("mast_epsilon and neighbourhood_fraction must be in [0, 1]")
        if not 0 <= self.mean_weight <= 1:
            raise InputError(f"mean_weight must be in [0, 1], got {self.mean_weight}")
        if self.exploration < 0 or not 0 <= self.exploration_decay <= 1:
            raise InputError("exploration must be >= 0 and exploration_decay in [0, 1]")


@dataclass
class SearchStats:
    """``nodes``: tree nodes created; ``evaluations``: objective scorings; ``cache_hits``: leaf
    visits answered from the score cache; ``refinements``: Adam steps taken (final ones included);
    ``final_steps``: Adam steps of the read-out's final refinement (fewer than ``final_refine_steps``
    when the deadline came first); ``score_trace``: best score after each iteration;
    ``stop_reason``: "iterations", "seconds", "exhausted" or "cancelled"."""

    nodes: int = 0
    evaluations: int = 0
    cache_hits: int = 0
    refinements: int = 0
    iterations: int = 0
    final_steps: int = 0
    elapsed_s: float = 0.0
    score_trace: list[float] = field(default_factory=list)
    stop_reason: str = ""


@dataclass
class SearchResult:
    """The read-out solution: ``selected`` proposals, their refined detached ``params`` by id."""

    selected: list[Proposal]
    params: dict[int, list[torch.Tensor]]
    score: float
    stats: SearchStats


class _Node:
    __slots__ = ("state", "moves", "children", "untried", "visits", "best", "total", "exhausted")

    def __init__(self, state: GameState):
        self.state = state
        self.moves: list[Move] | None = None
        self.children: list[_Node | None] = []
        self.untried: list[int] = []
        self.visits = 0
        self.best = -math.inf
        self.total = 0.0
        self.exhausted = False


class _Solution:
    """Cache entry of one selected set: score, refinement state, best parameters seen."""

    __slots__ = ("score", "refinement", "best_score", "best_params", "converged", "loss", "step_s", "score_s")

    def __init__(self) -> None:
        self.score = -math.inf
        self.refinement: Refinement | None = None
        self.best_score = -math.inf
        self.best_params: list[list[torch.Tensor]] | None = None
        self.converged = False
        self.loss: float | None = None
        self.step_s: float | None = None  # measured seconds per Adam step on this solution
        self.score_s = 0.0  # measured seconds of one scoring

    def estimated_step_s(self) -> float:
        """Seconds of one Adam step: measured, else ``BACKWARD_FACTOR`` scorings."""
        return self.step_s if self.step_s is not None else BACKWARD_FACTOR * self.score_s


class _Search:
    def __init__(self, game: Game, objective: Objective, config: SearchConfig):
        self.game = game
        self.objective = objective
        self.config = config
        self.rng = random.Random(config.seed)
        self.stats = SearchStats()
        self.cache: dict[int, _Solution] = {}
        self.lo = math.inf
        self.hi = -math.inf
        self.best = -math.inf
        self.incumbent: frozenset[int] = frozenset()
        self.incumbent_solution: _Solution | None = None
        self.shared: dict[int, tuple[float, list[torch.Tensor]]] = {}
        self.move_stats: dict[tuple[int, int], list[float]] = {}
        self._centre: frozenset[int] | None = None
        self._centres_done: set[frozenset[int]] = set()
        self._neighbours: Iterator[frozenset[int]] = iter(())
        self.root = self._new_node(game.initial_state())

    def _new_node(self, state: GameState) -> _Node:
        self.stats.nodes += 1
        return _Node(state)

    def _expand(self, node: _Node) -> list[Move]:
        moves = self.game.legal_moves(node.state)
        node.moves = moves
        node.children = [None] * len(moves)
        node.untried = list(range(len(moves)))
        return moves

    def _child(self, node: _Node, i: int) -> _Node:
        child = node.children[i]
        if child is None:
            child = self._new_node(self.game.step(node.state, node.moves[i]))  # type: ignore[index]
            node.children[i] = child
            node.untried.remove(i)
        return child

    # -- evaluation --------------------------------------------------------------------------
    def _score(self, proposals: list[Proposal], params: Sequence[list[torch.Tensor]]) -> float:
        with torch.no_grad():
            loss = self.objective.scoring_loss(proposals, params)
        self.stats.evaluations += 1
        value = -float(loss)
        if math.isnan(value):
            ids = [p.id for p in proposals]
            raise InputError(f"the objective returned NaN for proposals {ids} (learning rate too high?)")
        return value

    def evaluate(self, state: GameState) -> tuple[float, bool]:
        """Score of the leaf ``state`` and whether it can still change (refinement not converged)."""
        cfg = self.config
        sol = self.cache.get(state.selected)
        if sol is not None and (sol.converged or cfg.refine_steps == 0):
            self.stats.cache_hits += 1
            return sol.score, False
        proposals = self.game.selection(state)
        if sol is None:
            sol = _Solution()
            self.cache[state.selected] = sol
        if cfg.refine_steps == 0:
            t = time.perf_counter()
            sol.score = self._score(proposals, [p.params for p in proposals])
            sol.score_s = time.perf_counter() - t
            sol.converged = True
            return sol.score, False
        if sol.refinement is None:
            start = None
            if cfg.share_refined:
                start = [self.shared[p.id][1] if p.id in self.shared else p.params for p in proposals]
            sol.refinement = Refinement(proposals, cfg.learning_rate, start)
        t = time.perf_counter()
        loss = sol.refinement.step(self.objective, cfg.refine_steps)
        t1 = time.perf_counter()
        self.stats.refinements += cfg.refine_steps if loss is not None else 0
        sol.score = self._score(proposals, sol.refinement.params)
        sol.score_s = time.perf_counter() - t1
        if loss is not None:
            sol.step_s = (t1 - t) / cfg.refine_steps
        if sol.score > sol.best_score:
            sol.best_score = sol.score
            sol.best_params = sol.refinement.detached()
            if cfg.share_refined:
                for p, ps in zip(proposals, sol.best_params, strict=True):
                    if p.id not in self.shared or self.shared[p.id][0] < sol.score:
                        self.shared[p.id] = (sol.score, ps)
        if loss is None:
            sol.converged = True
        elif sol.loss is not None:
            sol.converged = sol.loss - loss <= cfg.refine_tolerance * max(1.0, abs(sol.loss))
        sol.loss = loss
        return sol.score, not sol.converged

    # -- one iteration -------------------------------------------------------------------------
    def iterate(self, c_t: float, target: frozenset[int] | None = None) -> None:
        rng = self.rng
        node = self.root
        path = [node]
        simulating = False
        while True:
            moves = node.moves if node.moves is not None else self._expand(node)
            if not moves:
                break
            if target is not None:
                i = self._target_move(moves, target)
            elif simulating:
                i = self._simulate_move(node, moves)
            elif node.untried:
                i = node.untried[rng.randrange(len(node.untried))]
                simulating = True
            else:
                i = self._ucb(node, c_t)
            node = self._child(node, i)
            path.append(node)
        score, live = self.evaluate(node.state)
        if score < self.lo:
            self.lo = score
        if score > self.hi:
            self.hi = score
        if score > self.best:
            self.best = score
            self.incumbent = frozenset(node.state.selected_ids)
            self.incumbent_solution = self.cache.get(node.state.selected)
        if self.config.rollout_policy == "mast":
            for parent, child in zip(path[:-1], path[1:], strict=True):
                key = self._move_key(parent, child)
                entry = self.move_stats.get(key)
                if entry is None:
                    self.move_stats[key] = [score, 1.0]
                else:
                    entry[0] += score
                    entry[1] += 1.0
        for n in path:
            n.visits += 1
            n.total += score
            if score > n.best:
                n.best = score
        # Exhaustion moves upward while every child is tried and exhausted.
        node.exhausted = not live
        for n in reversed(path[:-1]):
            if not node.exhausted or n.untried or not all(ch.exhausted for ch in n.children):  # type: ignore[union-attr]
                break
            n.exhausted = True
            node = n

    @staticmethod
    def _target_move(moves: list[Move], target: frozenset[int]) -> int:
        """The move towards the selected set ``target``: its proposal on this level, else empty."""
        empty = len(moves) - 1
        for i, m in enumerate(moves):
            if m is None:
                empty = i
            elif m.id in target:
                return i
        return empty

    def next_neighbour(self) -> frozenset[int] | None:
        """The next unscored set one level away from a local centre: the incumbent first, then the
        next-best solutions found (None: every centre tried is a local optimum)."""
        if self.incumbent not in self._centres_done and self._centre != self.incumbent:
            self._start_centre(self.incumbent)
        while True:
            for ids in self._neighbours:
                mask = 0
                for i in ids:
                    mask |= 1 << self.game.index[i]
                sol = self.cache.get(mask)
                if sol is None or not (sol.converged or self.config.refine_steps == 0):
                    return ids
            if self._centre is not None:
                self._centres_done.add(self._centre)
            centre = self._next_centre()
            if centre is None:
                return None
            self._start_centre(centre)

    def _start_centre(self, centre: frozenset[int]) -> None:
        self._centre = centre
        self._neighbours = self._enumerate_neighbours(centre)

    def _next_centre(self) -> frozenset[int] | None:
        ranked = sorted(self.cache.items(), key=lambda kv: -kv[1].score)
        for mask, _ in ranked[: self.config.neighbourhood_centres]:
            ids = frozenset(self.game.proposals[k].id for k in range(mask.bit_length()) if mask >> k & 1)
            if ids not in self._centres_done:
                return ids
        return None

    def _enumerate_neighbours(self, selected: frozenset[int]) -> Iterator[frozenset[int]]:
        game = self.game
        chosen = {game.by_id[i].level: i for i in selected}
        swaps: list[tuple[frozenset[int], int]] = []
        for level in game.levels:
            current = chosen.get(level)
            rest = selected - {current} if current is not None else selected
            options: list[int | None] = [p.id for p in game.proposals if p.level == level and p.id != current]
            if current is not None:
                options.append(None)
            for option in options:
                ids = rest if option is None else rest | {option}
                if game.compatible(sorted(ids)):
                    yield ids
                elif option is not None and self.config.swap_neighbours:
                    swaps.append((rest, option))
        for rest, option in swaps:  # after the plain neighbours
            yield self._swap(rest, option)

    def _swap(self, rest: frozenset[int], option: int) -> frozenset[int]:
        """``rest`` with ``option`` in, the proposals it conflicts with out, and each level those blocked
        (now empty) refilled with its first proposal that fits: a merge of rooms, or a split of one."""
        game = self.game
        dropped = {i for i in rest if not game.compatible([i, option])}
        ids = set(rest - dropped) | {option}
        taken = {game.by_id[i].level for i in ids}
        for q in game.proposals:
            if q.level in taken or not any(not game.compatible([q.id, d]) for d in dropped):
                continue
            if game.compatible(sorted(ids | {q.id})):
                ids.add(q.id)
                taken.add(q.level)
        return frozenset(ids)

    def _move_key(self, parent: _Node, child: _Node) -> tuple[int, int]:
        """MAST key of the move parent -> child: (level, bit of the chosen proposal or 0 = empty)."""
        level = self.game.current_level(parent.state)
        new = child.state.selected & ~parent.state.selected
        return (level, new)

    def _mast_move(self, node: _Node, moves: list[Move], open_moves: list[int]) -> int:
        """The open move with the best mean score of solutions containing it (untried first)."""
        level = self.game.current_level(node.state)
        best_i, best_v = -1, -math.inf
        for i in open_moves:
            m = moves[i]
            bit = 0 if m is None else 1 << self.game.index[m.id]
            entry = self.move_stats.get((level, bit))
            v = math.inf if entry is None else entry[0] / entry[1]
            if v > best_v:
                best_i, best_v = i, v
        return best_i

    def _simulate_move(self, node: _Node, moves: list[Move]) -> int:
        """Random simulation: uniform over moves whose subtree is not exhausted; with probability
        ``rollout_incumbent`` the move the best solution so far made here (or the empty move)."""
        rng = self.rng
        if self.best > -math.inf and rng.random() < self.config.rollout_incumbent:
            empty = -1
            for i, m in enumerate(moves):
                if m is None:
                    empty = i
                elif m.id in self.incumbent:
                    return i
            if empty >= 0:
                return empty
        open_moves = [i for i, ch in enumerate(node.children) if ch is None or not ch.exhausted]
        if not open_moves:
            return rng.randrange(len(moves))
        if self.config.rollout_policy == "mast" and rng.random() >= self.config.mast_epsilon:
            return self._mast_move(node, moves, open_moves)
        return rng.choice(open_moves)

    def _ucb(self, node: _Node, c_t: float) -> int:
        children = node.children
        lo, hi = self.lo, self.hi
        inv = 1.0 / (hi - lo) if hi > lo else 0.0
        log_n = 2.0 * math.log(max(node.visits, 1))
        mix = self.config.mean_weight
        best_i, best_u = -1, -math.inf
        for i, ch in enumerate(children):
            if ch.exhausted:  # type: ignore[union-attr]
                continue
            q = ch.best if mix == 0.0 else (1.0 - mix) * ch.best + mix * ch.total / ch.visits  # type: ignore[union-attr]
            u = (q - lo) * inv + c_t * math.sqrt(log_n / ch.visits)  # type: ignore[union-attr]
            if u > best_u:
                best_i, best_u = i, u
        if best_i < 0:  # all exhausted but the node is not (cannot happen; keep going safely)
            best_i = max(range(len(children)), key=lambda i: children[i].best)  # type: ignore[union-attr]
        return best_i

    # -- read-out ------------------------------------------------------------------------------
    def read_out_seconds(self) -> float:
        """Estimated seconds of the read-out: the final refinement of the incumbent and its scoring."""
        sol = self.incumbent_solution
        steps = self.config.final_refine_steps
        if sol is None or steps == 0:
            return 0.0
        return steps * sol.estimated_step_s() + sol.score_s

    def read_out(self, deadline: float | None = None) -> SearchResult:
        """The best solution, after up to ``final_refine_steps`` Adam steps (those that fit before
        ``deadline``, a ``time.perf_counter()`` instant, when given)."""
        node = self.root
        while node.moves:
            created = [ch for ch in node.children if ch is not None]
            if not created:
                break
            node = max(created, key=lambda ch: ch.best)
        state = node.state
        if node.moves is None or node.moves:  # not a leaf (no iteration ran): skip the remaining levels
            while True:
                moves = self.game.legal_moves(state)
                if not moves:
                    break
                state = self.game.step(state, moves[-1])
        proposals = self.game.selection(state)
        sol = self.cache.get(state.selected)
        cfg = self.config
        if sol is None:
            score = self._score(proposals, [p.params for p in proposals])
            params = [[t.detach().clone() for t in p.params] for p in proposals]
        elif sol.best_params is None:
            score, params = sol.score, [[t.detach().clone() for t in p.params] for p in proposals]
        else:
            score, params = sol.best_score, sol.best_params
        if cfg.final_refine_steps > 0 and proposals:
            final = Refinement(proposals, cfg.learning_rate, start=params)
            step_s = None if sol is None else sol.estimated_step_s()
            score_s = 0.0 if sol is None else sol.score_s
            taken = 0
            for _ in range(cfg.final_refine_steps):
                t = time.perf_counter()
                if deadline is not None and (step_s is None or t + step_s + score_s > deadline):
                    break
                if final.step(self.objective, 1) is None:
                    break
                taken += 1
                step_s = time.perf_counter() - t
            self.stats.final_steps = taken
            if taken:
                self.stats.refinements += taken
                final_score = self._score(proposals, final.params)
                if final_score >= score:
                    score, params = final_score, final.detached()
        self.best = max(self.best, score)
        return SearchResult(proposals, {p.id: ps for p, ps in zip(proposals, params, strict=True)}, score, self.stats)


def mcts(
    game: Game,
    objective: Objective,
    config: SearchConfig | None = None,
    progress: Callable[[int, float, float], None] | None = None,
    cancelled: Callable[[], bool] | None = None,
) -> SearchResult:
    """Run MCTS with refinement on ``game`` and return the read-out solution.

    ``progress(iteration, best_score, elapsed_s)`` is called after every iteration;
    ``cancelled()`` is checked before every iteration (raises Cancelled unless
    ``config.return_on_cancel``). Deterministic for a given seed and iteration budget.
    """
    config = config or SearchConfig()
    config.validate()
    search = _Search(game, objective, config)
    stats = search.stats
    start = time.perf_counter()
    deadline = None if config.seconds is None else start + config.seconds
    c0, decay, n_iter = config.exploration, config.exploration_decay, config.iterations
    stats.stop_reason = "iterations"
    for it in range(n_iter):
        now = time.perf_counter()
        if cancelled is not None and cancelled():
            if not config.return_on_cancel:
                raise Cancelled(f"search cancelled after {it} iterations")
            stats.stop_reason = "cancelled"
            break
        if search.root.exhausted:
            stats.stop_reason = "exhausted"
            break
        frac = it / n_iter
        if deadline is not None:
            # The loop ends where the read-out's reserve begins; the first iteration always runs.
            end = deadline - search.read_out_seconds()
            if it > 0 and now + (now - start) / it >= end:
                stats.stop_reason = "seconds"
                break
            frac = max(frac, (now - start) / (end - start)) if end > start else 1.0
        target = search.next_neighbour() if frac >= 1.0 - config.neighbourhood_fraction else None
        search.iterate(c0 * (1.0 - decay * frac), target)
        stats.iterations = it + 1
        stats.score_trace.append(search.best)
        if progress is not None:
            progress(it + 1, search.best, time.perf_counter() - start)
    result = search.read_out(deadline)
    stats.elapsed_s = time.perf_counter() - start
    return result
