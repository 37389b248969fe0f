"""Walls whose own points are missing, found as the straight unscanned lines they leave in the scanned floor."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.eval.floorplan import evaluate_masks, plan_to_pixel_polygons
from services.eval.masks import rasterise
from services.floorplan.classical import classical_rooms
from services.floorplan.evidence import (
    GAP_DIRECTIONS,
    EvidenceConfig,
    compute_evidence,
    floor_gaps,
    line_kernel,
    line_mean,
)
from services.floorplan.pipeline import FloorplanOptions, load_levels
from services.floorplan.plan import FloorPlan
from services.sim import generate_scene
from services.sim.scan import ScanSpec

MPP = 0.05


def _floor(shape: tuple[int, int], share: float, seed: int = 0) -> np.ndarray:
    """Floor pixels seen at random with probability ``share``, as a scanner samples a floor."""
    return np.random.default_rng(seed).random(shape) < share


@pytest.mark.parametrize("angle", [0.0, 0.3, 1.2, 2.0])
def test_line_mean_is_the_normalised_line_filter(angle: float) -> None:
    image = np.random.default_rng(3).random((40, 50)).astype(np.float32)
    kernel = line_kernel(15, angle)
    expected = cv2.filter2D(image, -1, kernel.astype(np.float32) / kernel.sum(), borderType=cv2.BORDER_CONSTANT)
    assert np.allclose(line_mean(image, kernel), expected, atol=1e-6)


@pytest.mark.parametrize("share", [0.6, 0.9])
def test_an_unscanned_line_across_a_scanned_floor_is_a_gap(share: float) -> None:
    seen = _floor((120, 160), share)
    seen[10:110, 79:81] = False  # the shadow of a wall 0.1 m thick, 5 m long, whose points are missing
    gaps = floor_gaps(seen, 1.0 / MPP, 0.2 / MPP, GAP_DIRECTIONS)
    assert gaps[20:100, 79:81].mean() > 0.9
    away = np.ones_like(gaps)
    away[:, 75:85] = False
    assert gaps[away].mean() < 0.002


def test_sparse_floors_and_furniture_shadows_are_no_gaps() -> None:
    seen = _floor((160, 160), 0.5, seed=1)  # a sparsely sampled floor: random gaps, none straight
    seen[40:60, 30:130] = False  # the shadow of a 1 m deep sideboard: wider than a wall
    assert floor_gaps(seen, 1.0 / MPP, 0.2 / MPP, GAP_DIRECTIONS).mean() < 0.002


def _two_rooms(slab_seen: bool) -> list:
    """A 6 x 4 m box of walls cut in two by a wall whose points are missing but for a 0.5 m stub at the top;
    the two halves' floors are scanned, the floor under that wall is not."""
    shape = (100, 140)
    extent = np.zeros(shape)
    extent[10:12, 10:130] = extent[88:90, 10:130] = extent[10:90, 10:12] = extent[10:90, 128:130] = 20
    extent[10:22, 69:71] = 20  # the stub
    seen = _floor(shape, 0.8, seed=2)
    seen[extent > 0] = False
    seen[:10] = seen[90:] = seen[:, :10] = seen[:, 130:] = False
    seen[10:90, 69:71] = False
    density = np.where(extent > 0, 1.0, np.where(seen, 0.2, 0.0))
    evidence = compute_evidence(density, MPP, wall_extent=extent, slab_seen=seen if slab_seen else None)
    segments, _ = classical_rooms(evidence)
    return [segment.mask for segment in segments]


def test_the_shadow_of_a_wall_without_points_separates_two_rooms() -> None:
    truth = np.zeros((2, 100, 140), bool)
    truth[0, 12:88, 12:69] = truth[1, 12:88, 71:128] = True
    assert evaluate_masks(_two_rooms(slab_seen=True), truth).correct_rooms == 2
    assert evaluate_masks(_two_rooms(slab_seen=False), truth).correct_rooms == 0


def test_walls_with_missing_patches_on_simulated_scans() -> None:
    """s3d-like apartments scanned with unscanned patches on most walls (up to 3 m wide, as the hard preset): the
    floor's shadows of the missing walls find rooms the wall points alone merge."""
    spec = ScanSpec(dropout_patches=3.0, vary=0.0)
    correct = {True: 0, False: 0}
    for index in (3, 5, 8):
        scene = generate_scene("s3d-like", 0, index, scan=spec)
        level = load_levels(scene.points, FloorplanOptions())[0]
        transform = level.density.transform
        truth = FloorPlan([room for room in scene.plan.rooms if room.level in (None, 0)])
        gt = [rasterise(rings, level.density.shape) for rings in plan_to_pixel_polygons(truth, transform)]
        for with_gaps in (True, False):
            evidence = compute_evidence(
                level.density.image,
                transform.metres_per_pixel,
                wall_extent=level.wall_extent,
                upper_extent=level.upper_extent,
                slab_seen=level.slab_seen if with_gaps else None,
            )
            segments, _ = classical_rooms(evidence)
            correct[with_gaps] += evaluate_masks([s.mask for s in segments], gt).correct_rooms
    assert correct[True] >= correct[False] + 2


def test_a_sparsely_scanned_far_floor_is_interior_but_scattered_points_outside_are_not() -> None:
    """A 7 x 4 m room open on its right: its left half's floor scanned densely, its right half's a point per
    ten pixels (far from the station); stray points beyond the opening, one per 300 pixels."""
    shape = (100, 180)
    extent = np.zeros(shape)
    extent[10:12, 10:150] = extent[88:90, 10:150] = extent[10:90, 10:12] = 20
    seen = _floor(shape, 0.8, seed=3)
    seen[:, 80:] = _floor(shape, 0.1, seed=4)[:, 80:]
    seen[:12] = seen[88:] = seen[:, :12] = False
    seen[:, 150:] = _floor(shape, 1 / 300, seed=5)[:, 150:]
    density = np.where(extent > 0, 1.0, np.where(seen, 0.2, 0.0))
    with_sparse = compute_evidence(density, MPP, wall_extent=extent, slab_seen=seen)
    dense_only = compute_evidence(
        density, MPP, wall_extent=extent, slab_seen=seen, config=EvidenceConfig(sparse_floor_m=0.0)
    )
    far = (slice(16, 84), slice(90, 145))
    assert with_sparse.interior[far].mean() > 0.95
    assert dense_only.interior[far].mean() < 0.5
    assert with_sparse.interior[16:84, 16:75].mean() > 0.95
    assert not with_sparse.interior[:, 158:].any()
