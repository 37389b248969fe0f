"""The room segmenter: U-Net shapes, instance extraction at several thresholds, loading, training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.segmenter import RoomSegmenter, instances_from_maps, load_segmenter, segment_instances
from models.train_segmenter import SegmenterTrainConfig, save_segmenter, train_segmenter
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


def test_shipped_segmenter_finds_rooms_of_a_drawn_plan(scenes):
    scene = scenes[0]
    masks = segment_instances(scene.density, network=load_segmenter("cpu"))
    assert masks and all(m.shape == scene.density.shape and m.dtype == bool for m in masks)


def test_learned_segmenter_fits_the_pipeline_interface(tmp_path, scenes):
    from models.segmenter import LearnedSegmenter
    from services.floorplan.evidence import compute_evidence
    from services.floorplan.segments import Segment

    path = tmp_path / "segmenter.pt"
    torch.manual_seed(0)
    save_segmenter(RoomSegmenter(width=4, levels=2), {}, path, metres_per_pixel=0.06)
    scene = scenes[0]
    segments = LearnedSegmenter(device="cpu", path=path, min_area_m2=0.01)(compute_evidence(scene.density, 0.06))
    assert all(isinstance(s, Segment) and s.mask.shape == scene.density.shape for s in segments)
