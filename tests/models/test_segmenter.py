"""The room segmenter: evidence input, U-Net shapes, instance extraction at several thresholds, loading,
determinism, training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.scenes import pipeline_view, scene_evidence
from models.segmenter import (
    CHANNELS,
    WORK_MPP,
    LearnedSegmenter,
    RoomSegmenter,
    evidence_channels,
    instances_from_maps,
    load_segmenter,
    predict_maps,
    segment_instances,
    working_channels,
)
from models.train_segmenter import SegmenterTrainConfig, proposal_scores, save_segmenter, train_segmenter
from services.errors import InputError, ModelError


@pytest.mark.parametrize("shape", [(64, 64), (75, 129)])
def test_unet_keeps_the_map_size(shape):
    out = RoomSegmenter(width=4, levels=3).eval()(torch.rand(2, len(CHANNELS), *shape))
    assert out.shape == (2, 2, *shape)


def test_unet_rejects_a_wrong_channel_count():
    with pytest.raises(InputError, match="evidence of shape"):
        RoomSegmenter(width=4, levels=2).eval()(torch.rand(1, 1, 32, 32))


def test_evidence_channels_at_the_working_resolution(scenes):
    scene = scenes[0]  # 0.06 m per pixel
    evidence = scene_evidence(scene)
    channels = evidence_channels(evidence)
    assert channels.shape == (len(CHANNELS), *scene.density.shape) and channels.dtype == np.float32
    assert channels.min() >= 0.0 and channels.max() <= 1.0
    assert np.array_equal(channels[CHANNELS.index("wall")] > 0, evidence.wall)
    work = working_channels(evidence)
    scale = scene.metres_per_pixel / WORK_MPP
    assert work.shape[0] == len(CHANNELS) and abs(work.shape[1] - scene.density.shape[0] * scale) <= 1
    assert work[CHANNELS.index("wall")].max() > 0.5  # thin walls stay visible after shrinking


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
    assert network.in_channels == len(CHANNELS)
    with pytest.raises(ModelError, match="missing"):
        load_segmenter("cpu", path=tmp_path / "absent.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00" * 64)
    with pytest.raises(ModelError, match="corrupt"):
        load_segmenter("cpu", path=bad)
    old = tmp_path / "density_only.pt"  # a checkpoint of a network on the density map alone
    save_segmenter(RoomSegmenter(width=4, levels=2, in_channels=1), {}, old)
    checkpoint = torch.load(old, weights_only=True)
    del checkpoint["config"]["in_channels"]
    torch.save(checkpoint, old)
    with pytest.raises(ModelError, match="do not fit"):
        load_segmenter("cpu", path=old)


def test_tiny_training_lowers_the_loss_and_is_reproducible(scenes):
    config = SegmenterTrainConfig(
        steps=30, batch_size=4, crop=64, width=4, levels=2, val_every=10, occupancy_variants=1
    )
    network, history = train_segmenter(config, scenes[:4], scenes[4:])
    assert history["train_loss"][-1] < history["train_loss"][0]
    assert network.metres_per_pixel == WORK_MPP
    _, again = train_segmenter(config, scenes[:4], scenes[4:])
    assert again["train_loss"] == history["train_loss"]


def test_shipped_segmenter_is_deterministic(scenes):
    network = load_segmenter("cpu")
    evidence = scene_evidence(scenes[0])
    first = predict_maps(evidence, network)
    second = predict_maps(evidence, network)
    assert all(np.array_equal(a, b) for a, b in zip(first, second, strict=True))
    assert first[0].shape == scenes[0].density.shape


def _as_scanned(scene):
    """A drawn plan (``conftest``) as a scan shows it: no density outside the building, and rooms up to
    the walls' centre lines as the simulator's ground truth (the drawing's rooms stop at the inner face)."""
    import cv2

    from models import data

    centre = [room + np.sign(room - room.mean(0)) * 2 for room in scene.rooms_px]
    masks = data.plan_masks(centre, scene.density.shape)
    inside = cv2.dilate(masks.any(0).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    return np.where(inside, scene.density, 0).astype(np.float32), masks


def test_shipped_segmenter_finds_the_rooms_of_drawn_plans(scenes):
    network = load_segmenter("cpu")
    found = rooms = 0
    for scene in scenes:
        density, gt = _as_scanned(scene)
        masks = segment_instances(density, network=network, metres_per_pixel=scene.metres_per_pixel)
        assert all(m.shape == scene.density.shape and m.dtype == bool for m in masks)
        found += proposal_scores(masks, gt)[0]
        rooms += len(gt)
    assert found / rooms >= 0.9


def test_shipped_segmenter_recall_on_fresh_simulated_scans():
    from models.scenes import simulated_scenes

    segmenter = LearnedSegmenter(device="cpu")
    found = rooms = 0
    for scene in simulated_scenes("s3d-like", 3, seed=9_100_000):
        scene = pipeline_view(scene)  # as the pipeline loads the scan
        masks = [s.mask for s in segmenter(scene_evidence(scene))]
        found += proposal_scores(masks, scene.masks)[0]
        rooms += len(scene.masks)
    assert found / rooms >= 0.85


def test_learned_segmenter_fits_the_pipeline_interface(scenes):
    from services.floorplan.evidence import compute_evidence
    from services.floorplan.segments import Segment

    found = rooms = 0
    for scene in scenes:
        density, gt = _as_scanned(scene)
        segments = LearnedSegmenter(device="cpu")(compute_evidence(density, scene.metres_per_pixel))
        assert segments and all(isinstance(s, Segment) and s.mask.shape == scene.density.shape for s in segments)
        found += proposal_scores([s.mask for s in segments], gt)[0]
        rooms += len(gt)
    assert found / rooms >= 0.8


@pytest.mark.real_data
def test_real_occupancy_map_rooms_are_among_the_segments(real_data):
    from models.scenes import occupancy_scene

    folder = real_data / "occupancy_maps"  # LGPL, Fraunhofer IPA: academic and non-commercial use
    scene = occupancy_scene(folder / "Freiburg52_scan.png", folder / "Freiburg52_scan_gt_segmentation.png")
    masks = segment_instances(scene.density, metres_per_pixel=0.05, free=scene.free, min_area_px=240)
    found, _, _ = proposal_scores(masks, scene.masks)
    assert found / len(scene.masks) >= 0.7
