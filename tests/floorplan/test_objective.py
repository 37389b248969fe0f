"""The objective: angle prior p(alpha), gradients to vertices, refinement onto walls."""

from __future__ import annotations

import math

import numpy as np
import torch

from services.engine.game import Proposal
from services.engine.refine import Refinement
from services.floorplan.evidence import compute_evidence
from services.floorplan.game import MonteFloorObjective
from services.floorplan.metric import ClassicalMetric, room_side
from services.floorplan.objective import (
    REFINEMENT,
    SCORING,
    FloorplanObjective,
    angle_loss,
    angle_prior,
)
from services.floorplan.proposals import RoomProposal
from tests.floorplan.synthetic import draw_map, rect


def penalty(degrees: float) -> float:
    return float(-torch.log(angle_prior(torch.tensor(math.radians(degrees), dtype=torch.float64))))


def test_angle_prior_prefers_right_angles_and_discourages_flat_ones():
    right, reflex_right = penalty(90), penalty(270)
    between = [penalty(a) for a in (40, 60, 120, 140, 220, 320)]
    flat, spike = penalty(180), penalty(0)
    assert abs(right - reflex_right) < 1e-9
    assert right < min(between)
    # Uniform part (eta) between pi/6 and 5pi/6 away from the right-angle bump.
    assert abs(penalty(40) - penalty(140)) < 1e-6
    assert max(between) < flat
    assert abs(flat - spike) < 1e-9, "p depends on cos(alpha) only: 0 and 180 degrees are equally flat"
    assert penalty(175) < flat and penalty(5) < spike


def test_angle_prior_is_normalised():
    alpha = torch.linspace(0, 2 * math.pi, 100_001, dtype=torch.float64)
    assert abs(float(torch.trapezoid(angle_prior(alpha), alpha)) - 1.0) < 1e-3


def test_angle_loss_lower_for_rectangle_than_skewed_quad():
    square = [torch.tensor(rect(0, 0, 10, 10))]
    skewed = [torch.tensor([[0.0, 0.0], [10.0, 0.0], [14.0, 10.0], [4.0, 10.0]])]
    assert float(angle_loss([square])) < float(angle_loss([skewed]))


def _scene():
    image = draw_map((64, 72), [rect(10, 10, 60, 50)])
    evidence = compute_evidence(image, 0.05)
    mask = evidence.interior.copy()
    objective = FloorplanObjective(torch.tensor(evidence.density), ClassicalMetric(evidence), {0: mask}, (0, 0, 72, 64))
    return evidence, objective


def test_gradients_reach_every_vertex_of_every_ring():
    _, objective = _scene()
    outer = torch.tensor(rect(14, 13, 57, 47), dtype=torch.float32, requires_grad=True)
    hole = torch.tensor(rect(30, 25, 40, 35)[::-1].copy(), dtype=torch.float32, requires_grad=True)
    loss = objective.loss([[outer, hole]], [0], REFINEMENT)
    loss.backward()
    assert outer.grad is not None and hole.grad is not None
    assert (outer.grad.abs().sum(1) > 0).all()
    assert (hole.grad.abs().sum(1) > 0).all()


def test_scoring_prefers_the_true_room_over_shrunk_and_grown_ones():
    _, objective = _scene()

    def score(d: float) -> float:
        ring = torch.tensor(rect(11 + d, 11 + d, 59 - d, 49 - d), dtype=torch.float32)
        return -float(objective.loss([[ring]], [0], SCORING))

    assert score(0) > score(3) and score(0) > score(-3)
    assert score(0) > -float(objective.loss([], [], SCORING)), "the empty plan explains nothing"


def test_refinement_moves_perturbed_corners_back_onto_walls():
    _, objective = _scene()
    engine_objective = MonteFloorObjective(objective)
    perturbed = np.array([[15.0, 14.0], [56.0, 8.5], [55.0, 46.0], [13.0, 52.0]])  # walls: u=10,60; v=10,50
    prop = Proposal(0, 0, [torch.tensor(perturbed, dtype=torch.float32)], payload=RoomProposal(0, 0.01, [perturbed]))
    refinement = Refinement([prop], learning_rate=0.25)
    before = np.abs(perturbed - rect(11, 11, 59, 49)).max()
    refinement.step(engine_objective, 80)
    after = refinement.detached()[0][0].numpy()
    target = rect(11, 11, 59, 49)  # the inner faces of the 3-px walls
    assert before >= 3.0
    assert np.abs(after - target).max() < 1.5, after


def test_refinement_puts_outlines_through_the_scanned_wall_faces():
    """Thick walls as a scan draws them (wall points on the faces): refined from a box 1.5 px inside the room or
    from one across the faces, each side ends within 0.2 px of the faces' pixel centres (where the faces lie on
    average) and every vertex within 0.4 px. (Reading the whole blurred wall pulled the outlines about two thirds
    of a pixel into the walls.)"""
    evidence = compute_evidence(draw_map((64, 72), [rect(10, 10, 60, 50)], wall_px=5), 0.05)
    assert evidence.faces
    faces = evidence.wall & room_side(evidence.interior, evidence.wall, 1)
    row, column = np.nonzero(faces[30])[0], np.nonzero(faces[:, 36])[0]  # also the walls' outer faces
    left, right = row[row < 36].max(), row[row > 36].min()
    top, bottom = column[column < 30].max(), column[column > 30].min()
    assert (left, top, right, bottom) == (13, 13, 57, 47)
    target = rect(left, top, right, bottom)
    objective = FloorplanObjective(
        torch.tensor(evidence.density), ClassicalMetric(evidence), {0: evidence.interior.copy()}, (0, 0, 72, 64)
    )
    for start in (target + [[1.5, 1.5], [-1.5, 1.5], [-1.5, -1.5], [1.5, -1.5]], target + 0.5 * np.sign(target - 36)):
        prop = Proposal(0, 0, [torch.tensor(start, dtype=torch.float32)], payload=RoomProposal(0, 0.01, [start]))
        refinement = Refinement([prop], learning_rate=0.25)
        refinement.step(MonteFloorObjective(objective), 80)
        after = refinement.detached()[0][0].numpy()
        sides = [after[[0, 3], 0].mean() - left, after[[1, 2], 0].mean() - right]
        sides += [after[[0, 1], 1].mean() - top, after[[2, 3], 1].mean() - bottom]
        assert np.abs(sides).max() < 0.2 and np.abs(after - target).max() < 0.4, (after, target)
