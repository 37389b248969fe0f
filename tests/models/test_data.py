"""Training-data generation: rasters, the IoU target, perturbations and augmentation."""

from __future__ import annotations

import numpy as np

from models import data


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max(1, (a | b).sum()))


def test_augment_moves_plan_and_map_together(scenes):
    scene = scenes[0]
    for seed in range(8):
        rng = np.random.default_rng(seed)
        image = data.plan_masks(scene.rooms_px, scene.density.shape).any(0).astype(np.float32)
        moved, (plan,) = data.augment_scene(image, [scene.rooms_px], rng)
        rendered = data.plan_masks(plan, moved.shape).any(0)
        assert _iou(rendered, moved > 0.5) == 1.0


def test_augment_moves_a_stack_of_maps_like_one_map(scenes):
    scene = scenes[1]
    image = data.plan_masks(scene.rooms_px, scene.density.shape).any(0).astype(np.float32)
    stack = np.stack([scene.density, image])
    for seed in range(6):
        one, (plan_one,) = data.augment_scene(image, [scene.rooms_px], np.random.default_rng(seed))
        both, (plan_both,) = data.augment_scene(stack, [scene.rooms_px], np.random.default_rng(seed))
        assert both.shape == (2, *one.shape) and np.array_equal(both[1], one)
        assert all(np.allclose(a, b) for a, b in zip(plan_one, plan_both, strict=True))


def test_plan_score_rewards_the_ground_truth(scenes):
    scene = scenes[1]
    gt = scene.masks
    assert data.plan_score(gt, gt) > 0.99
    missing = data.plan_score(gt, gt[1:])
    assert missing < 0.99 * len(gt[1:]) / len(gt) + 0.01
    extra = np.concatenate([gt, np.roll(gt[:1], 7, axis=2)])
    assert data.plan_score(gt, extra) < data.plan_score(gt, gt)
    assert data.plan_score(gt, gt[:0]) == 0.0
    shifted = np.roll(gt, 3, axis=2)
    assert data.plan_score(gt, shifted) < data.plan_score(gt, gt)


def test_index_image_shuffles_indices(scenes):
    masks = scenes[2].masks
    image = data.index_image(masks, np.random.default_rng(0))
    inside = {int(image[m].max()) for m in masks}
    assert inside == set(range(1, len(masks) + 1))
    assert image[~masks.any(0)].max() == 0


def test_perturbations_are_reproducible_and_vary(scenes):
    scene = scenes[3]
    first = data.sample_plan(scene.rooms_px, scene.masks, np.random.default_rng(5))
    again = data.sample_plan(scene.rooms_px, scene.masks, np.random.default_rng(5))
    assert len(first) == len(again) and all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    scores = [
        data.plan_score(scene.masks, data.plan_masks(data.sample_plan(scene.rooms_px, scene.masks, rng), (96, 96)))
        for rng in (np.random.default_rng(s) for s in range(40))
    ]
    assert min(scores) < 0.6 and max(scores) > 0.9


def test_proposal_plans_are_douglas_peucker_polygons(scenes):
    scene = scenes[4]
    plan = data.proposal_plan(scene.masks, np.random.default_rng(1))
    assert plan and all(len(room) >= 3 for room in plan)
    assert 0.0 < data.plan_score(scene.masks, data.plan_masks(plan, scene.density.shape)) < 1.0


def test_segmenter_targets_mark_walls_between_rooms(scenes):
    labels = scenes[0].labels
    interior, boundary = data.segmenter_targets(labels)
    assert interior.sum() == (labels > 0).sum()
    assert 0 < boundary.sum() < 0.5 * interior.sum()
    assert not boundary[labels == 0].any()
