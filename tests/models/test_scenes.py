"""Scene sources: the simulator cache, occupancy maps as density maps, occupancy-like renderings."""

from __future__ import annotations

import numpy as np
import pytest

from models.scenes import occupancy_like, occupancy_scene, pipeline_view, scene_evidence, simulated_scenes


def test_simulated_scenes_are_reproducible_and_cached(tmp_path):
    first = simulated_scenes("s3d-like", 1, seed=123, cache_dir=tmp_path)
    again = simulated_scenes("s3d-like", 1, seed=123, cache_dir=tmp_path)
    fresh = simulated_scenes("s3d-like", 1, seed=123)
    assert len(list(tmp_path.glob("*.npz"))) == 1
    for a, b in ((first[0], again[0]), (first[0], fresh[0])):
        assert np.array_equal(a.density, b.density) and np.array_equal(a.masks, b.masks)
    scene = first[0]
    assert scene.density.shape == (256, 256) and len(scene.masks) >= 3
    assert scene.density[scene.masks.any(0)].mean() > 0  # rooms lie on scanned floor


def test_occupancy_like_keeps_the_rooms_and_draws_walls(scenes):
    scene = scenes[0]
    rendered = occupancy_like(scene, np.random.default_rng(0))
    assert np.array_equal(rendered.masks, scene.masks)
    walls = rendered.density == 1.0
    assert 0 < walls.mean() < 0.3
    assert walls[scene.masks.any(0)].mean() < 0.3  # room interiors stay mostly free


@pytest.mark.real_data
def test_real_occupancy_map_loads_with_its_rooms(real_data):
    folder = real_data / "occupancy_maps"
    scene = occupancy_scene(folder / "Freiburg52_scan.png", folder / "Freiburg52_scan_gt_segmentation.png")
    assert scene.density.shape == scene.masks.shape[1:] and len(scene.masks) == 10
    assert scene.free is not None and scene.free[scene.masks.any(0)].mean() > 0.9
    assert scene.density.max() == 1.0 and scene.density[scene.free].max() == 0.0


def test_simulated_scenes_carry_the_pipelines_view(tmp_path):
    from services.floorplan.pipeline import FloorplanOptions, load_input
    from services.sim import generate_scene

    scene = simulated_scenes("s3d-like", 1, seed=123, cache_dir=tmp_path)[0]
    cached = simulated_scenes("s3d-like", 1, seed=123, cache_dir=tmp_path)[0]
    loaded = load_input(generate_scene("s3d-like", 123, 0).points, FloorplanOptions())
    for view in (scene.pipeline, cached.pipeline):
        assert view is not None and view.density.shape == loaded.density.image.shape
        assert np.array_equal(view.wall_extent, loaded.wall_extent)
        assert np.array_equal(view.upper_extent, loaded.upper_extent)
        assert view.metres_per_pixel == loaded.density.transform.metres_per_pixel
        assert len(view.masks) == len(scene.masks)
    assert pipeline_view(scene) is scene.pipeline
    evidence = scene_evidence(scene.pipeline)
    rooms = scene.pipeline.masks.any(0)
    assert evidence.wall.any() and evidence.interior[rooms].mean() > 0.5  # rooms lie on free floor


def test_occupancy_like_reads_as_an_occupancy_map(scenes):
    rendered = occupancy_like(scenes[2], np.random.default_rng(1))
    assert rendered.free is not None and not (rendered.free & (rendered.density > 0)).any()
    assert rendered.free[rendered.masks.any(0)].mean() > 0.7
    evidence = scene_evidence(rendered)
    assert np.array_equal(evidence.wall, rendered.density > 0)
