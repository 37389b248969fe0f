"""Sparse scans get coarser density maps (``pipeline.coarsening_for``, ``density.sampling_rate``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.eval.floorplan import evaluate_plan
from services.floorplan import pipeline
from services.floorplan.density import sampling_rate
from services.floorplan.pipeline import FloorplanOptions, load_levels, run_floorplan
from services.sim.scan import ScanSpec
from services.sim.scene import generate_scene


@pytest.mark.parametrize("rate", [0.3, 0.8, 1.5, 3.0, 6.0])
def test_sampling_rate_recovers_the_poisson_rate_of_a_map(rate):
    counts = np.random.default_rng(1).poisson(rate, (400, 400))
    counts[:10, :10] = 500  # a dense patch under a station does not move the estimate
    assert sampling_rate(counts) == pytest.approx(rate, rel=0.05)


def test_sampling_rate_of_empty_and_solid_maps():
    assert sampling_rate(np.zeros((8, 8), np.int64)) == 0.0
    assert sampling_rate(np.full((8, 8), 7)) == math.inf


def test_only_sparse_maps_are_coarsened_until_their_rate_would_reach_the_target():
    sparse, target = pipeline.SPARSE_RATE, pipeline.TARGET_RATE
    assert pipeline.coarsening_for(math.inf) == 1.0
    assert pipeline.coarsening_for(sparse) == 1.0
    assert pipeline.coarsening_for(0.5 * (sparse + target)) == 1.0  # below the target but not sparse
    assert pipeline.coarsening_for(0.99 * sparse) == pytest.approx(math.sqrt(target / (0.99 * sparse)))
    assert pipeline.coarsening_for(target / 2) == pytest.approx(math.sqrt(2))
    assert pipeline.coarsening_for(target / 100) == pipeline.MAX_COARSENING
    assert pipeline.coarsening_for(0.0) == 1.0  # nothing occupied: nothing to estimate


def _native(points: np.ndarray) -> float:
    """The map's metres per pixel without coarsening."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(pipeline, "coarsening_for", lambda rate: 1.0)
        return load_levels(points, FloorplanOptions())[0].density.transform.metres_per_pixel


def test_a_dense_scan_keeps_its_resolution():
    scene = generate_scene("s3d-like", 0, 1)
    native = _native(scene.points)
    assert load_levels(scene.points, FloorplanOptions())[0].density.transform.metres_per_pixel == native


def test_a_sparse_scan_gets_a_coarser_map_and_finds_most_rooms_at_either_resolution():
    """35,000 points per storey (a tenth of the preset's): at the dense scans' resolution the far floor is
    specks and walls are dots. The floor's own points (``slab_footprint``) recover the far floor and the
    long-gap join of dotted walls (``join_dotted_walls``) their walls: 33 rooms of 37 at the native resolution
    (27 without the join), 31 at the coarser one. The coarser map's gain shows over many scans (bench
    ``hard`` and ``s3d-sparse``), not on these three."""
    correct = {"adaptive": 0, "native": 0}
    truth = 0
    for index in (4, 9, 12):
        scene = generate_scene("s3d-like", 0, index, scan=ScanSpec(points=(35_000, 35_000)))
        native = _native(scene.points)
        adaptive = run_floorplan(scene.points, FloorplanOptions(method="classical"))
        assert adaptive.density.transform.metres_per_pixel > 1.1 * native
        fixed = run_floorplan(scene.points, FloorplanOptions(method="classical", resolution_m=native))
        for name, result in (("adaptive", adaptive), ("native", fixed)):
            correct[name] += evaluate_plan(result.plan, scene.plan).correct_rooms
        truth += len(scene.plan.rooms)
    assert correct["adaptive"] >= 0.8 * truth
    assert correct["native"] >= 0.8 * truth


def test_a_given_resolution_is_kept_however_sparse_the_scan():
    scene = generate_scene("s3d-like", 0, 4, scan=ScanSpec(points=(35_000, 35_000)))
    options = FloorplanOptions(resolution_m=0.05)
    assert load_levels(scene.points, options)[0].density.transform.metres_per_pixel == 0.05
