"""Refinement phase (paper l.248): Adam steps on the selected proposals' parameters.

Each solution (a set of selected proposals) owns a :class:`Refinement`: private copies of its
proposals' parameters and a fresh Adam optimiser, so neither parameters nor moment estimates leak
between solutions, and a later visit of the same solution continues where the last one stopped.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from services.engine.game import Objective, Proposal
from services.errors import InputError


class Refinement:
    """Parameter copies of ``proposals`` plus their Adam optimiser (lr ``learning_rate``).

    ``start``: parameters to start from (default: the proposals' own ``params``, never mutated).
    """

    def __init__(
        self,
        proposals: Sequence[Proposal],
        learning_rate: float,
        start: Sequence[list[torch.Tensor]] | None = None,
    ):
        if learning_rate <= 0:
            raise InputError(f"learning_rate must be > 0, got {learning_rate}")
        self.proposals = list(proposals)
        source = [p.params for p in self.proposals] if start is None else start
        self.params: list[list[torch.Tensor]] = [
            [t.detach().clone().requires_grad_(t.is_floating_point()) for t in plist] for plist in source
        ]
        leaves = [t for plist in self.params for t in plist if t.requires_grad]
        self.optimizer = torch.optim.Adam(leaves, lr=learning_rate) if leaves else None
        self.steps_done = 0

    def step(self, objective: Objective, steps: int) -> float | None:
        """Run ``steps`` Adam steps on ``objective.refinement_loss``; the last loss before a step.

        Returns None when nothing is refinable (no parameters, or a loss without gradient).
        """
        if self.optimizer is None or steps <= 0:
            return None
        last = None
        for _ in range(steps):
            self.optimizer.zero_grad(set_to_none=True)
            loss = objective.refinement_loss(self.proposals, self.params)
            if not (isinstance(loss, torch.Tensor) and loss.requires_grad):
                return None
            loss.backward()
            self.optimizer.step()
            last = float(loss.detach())
            self.steps_done += 1
        return last

    def detached(self) -> list[list[torch.Tensor]]:
        """Detached copies of the current parameters (per proposal)."""
        return [[t.detach().clone() for t in plist] for plist in self.params]


def refine(
    objective: Objective,
    proposals: Sequence[Proposal],
    steps: int,
    learning_rate: float,
    start: Sequence[list[torch.Tensor]] | None = None,
) -> list[list[torch.Tensor]]:
    """K Adam steps from ``start`` (default the proposals' params) with a fresh optimiser; detached result."""
    refinement = Refinement(proposals, learning_rate, start)
    refinement.step(objective, steps)
    return refinement.detached()
