"""The room segmenter: U-Net shapes, instance extraction at several thresholds, loading, training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.segmenter import RoomSegmenter, instances_from_maps, load_segmenter, segment_instances
from models.train_segmenter import SegmenterTrainConfig, proposal_scores, save_segmenter, train_segmenter
from services.errors import InputError, ModelError


@pytest.mark.parametrize("shape", [(64, 64), (75, 129)])
def test_unet_keeps_the_map_size(shape):
    out = RoomSegmenter(width=4, levels=3).eval()(torch.rand(2, 1, *shape))
    assert out.shape == (2, 2, *shape)


def test_thresholds_give_split_and_merged_alternatives():
    interior = np.zeros((60, 100), np.float32)
    interior[10:50, 10:90] = 1.0
    boundary = np.zeros_like(interior)
    boundary[10:50, 48:52] = 0.5  # a weak wall between two rooms
    masks = instances_from_maps(interior, boundary, thresholds=(0.3, 0.7))
    areas = sorted(int(m.sum()) for m in masks)
    assert len(masks) == 3  # the two rooms (t = 0.3) and their union (t = 0.7)
    assert areas[-1] == int((interior > 0.5).sum())
    assert abs(areas[0] - areas[1]) <= 80


def test_bad_maps_are_input_errors():
    network = RoomSegmenter(width=4, levels=2).eval()
    with pytest.raises(InputError):
        segment_instances(np.zeros((4, 32, 32)), network=network)
    with pytest.raises(InputError):
        segment_instances(np.full((32, 32), np.nan), network=network)


def test_weights_roundtrip_and_errors(tmp_path):
    path = tmp_path / "segmenter.pt"
    save_segmenter(RoomSegmenter(width=4, levels=2), {}, path, metres_per_pixel=0.06)
    network = load_segmenter("cpu", path=path)
    assert load_segmenter("cpu", path=path) is network and network.metres_per_pixel == 0.06
    with pytest.raises(ModelError, match="missing"):
        load_segmenter("cpu", path=tmp_path / "absent.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00" * 64)
    with pytest.raises(ModelError):
        load_segmenter("cpu", path=bad)


def test_tiny_training_lowers_the_loss(scenes):
    config = SegmenterTrainConfig(steps=30, batch_size=4, crop=64, width=4, levels=2, val_every=10)
    _, history = train_segmenter(config, scenes[:4], scenes[4:])
    assert history["train_loss"][-1] < history["train_loss"][0]


def test_shipped_segmenter_finds_the_rooms_of_drawn_plans(scenes):
    network = load_segmenter("cpu")
    found = rooms = 0
    for scene in scenes[:3]:
        masks = segment_instances(scene.density, network=network, metres_per_pixel=scene.metres_per_pixel)
        assert all(m.shape == scene.density.shape and m.dtype == bool for m in masks)
        found += proposal_scores(masks, scene.masks)[0]
        rooms += len(scene.masks)
    assert found / rooms >= 0.9


def test_shipped_segmenter_recall_on_fresh_simulated_scans():
    from models.scenes import simulated_scenes

    network = load_segmenter("cpu")
    found = rooms = 0
    for scene in simulated_scenes("s3d-like", 3, seed=9_100_000):
        masks = segment_instances(scene.density, network=network, metres_per_pixel=scene.metres_per_pixel)
        found += proposal_scores(masks, scene.masks)[0]
        rooms += len(scene.masks)
    assert found / rooms >= 0.7


def test_learned_segmenter_fits_the_pipeline_interface(scenes):
    from models.segmenter import LearnedSegmenter
    from services.floorplan.evidence import compute_evidence
    from services.floorplan.segments import Segment

    scene = scenes[1]
    segments = LearnedSegmenter(device="cpu")(compute_evidence(scene.density, scene.metres_per_pixel))
    assert segments and all(isinstance(s, Segment) and s.mask.shape == scene.density.shape for s in segments)
    found, _, _ = proposal_scores([s.mask for s in segments], scene.masks)
    assert found >= len(scene.masks) - 1  # evidence.density is rescaled to walls = 1, unlike the raw map


@pytest.mark.real_data
def test_real_occupancy_map_rooms_are_among_the_segments(real_data):
    from models.scenes import occupancy_scene

    folder = real_data / "occupancy_maps"  # LGPL, Fraunhofer IPA: academic and non-commercial use
    scene = occupancy_scene(folder / "Freiburg52_scan.png", folder / "Freiburg52_scan_gt_segmentation.png")
    masks = segment_instances(scene.density, metres_per_pixel=0.05, free=scene.free, min_area_px=240)
    found, _, _ = proposal_scores(masks, scene.masks)
    assert found / len(scene.masks) >= 0.7
