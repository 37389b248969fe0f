"""Generic engine: proposals selection games, MCTS with refinement, differentiable polygon rendering."""

from services.engine.game import EMPTY, Game, GameState, Objective, Proposal
from services.engine.mcts import SearchConfig, SearchResult, SearchStats, mcts
from services.engine.refine import Refinement, refine
from services.engine.render import BoxMasks, coverage, index_image, rasterize, rasterize_boxes

__all__ = [
    "EMPTY",
    "BoxMasks",
    "Game",
    "GameState",
    "Objective",
    "Proposal",
    "Refinement",
    "SearchConfig",
    "SearchResult",
    "SearchStats",
    "coverage",
    "index_image",
    "mcts",
    "rasterize",
    "rasterize_boxes",
    "refine",
]
