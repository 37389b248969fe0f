"""The metric network f(I, F(P)): shapes, differentiability, loading, determinism, a tiny training run."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from models import data
from models.metric import (
    EvidenceMetric,
    MetricNetwork,
    RoomMetricNetwork,
    encode_plan,
    load_metric_network,
    room_evidence,
    room_masks,
)
from models.scenes import scene_evidence
from models.train_metric import (
    MetricTrainConfig,
    _batch,
    evidence_scene,
    make_example,
    make_examples,
    room_loss,
    save_metric,
    scenes_for,
    train_metric,
)
from services.errors import InputError, ModelError


def _inputs(scene, seed=0):
    density, index, *_ = make_example(scene, np.random.default_rng(seed))
    return torch.from_numpy(density)[None, None], torch.from_numpy(index)[None, None]


def test_encoding_ignores_the_room_order(scenes):
    masks = scenes[0].masks
    a = torch.from_numpy(data.index_image(masks, np.random.default_rng(1)))[None, None]
    b = torch.from_numpy(data.index_image(masks, np.random.default_rng(2)))[None, None]
    ea, eb = encode_plan(a), encode_plan(b)
    assert torch.equal(ea[:, 0], eb[:, 0])  # occupancy
    assert torch.allclose((ea[:, 2] > 0.5).float(), (eb[:, 2] > 0.5).float())  # edges


@pytest.mark.parametrize("shape", [(64, 64), (97, 131)])
def test_any_size_gives_one_iou_per_map(shape):
    network = MetricNetwork(width=8).eval()
    density = torch.rand(3, 1, *shape)
    index = torch.randint(0, 4, (3, 1, *shape)).float()
    out = network(density, index)
    assert out.shape == (3,) and bool(((out >= 0) & (out <= 1)).all())


@pytest.mark.parametrize("shape", [(64, 64), (97, 131)])
def test_room_network_gives_one_iou_per_map_of_any_size(shape):
    network = RoomMetricNetwork(width=8).eval()
    maps = torch.rand(2, 4, *shape)
    index = torch.zeros(2, 1, *shape)
    index[0, 0, 5:40, 5:30] = 1.0
    index[0, 0, 5:40, 30:60] = 2.0
    with torch.no_grad():
        out = network(maps, index)
    assert out.shape == (2,) and bool(((out >= 0) & (out <= 1)).all())
    assert float(out[1]) == 0.0  # no room: IoU 0


def test_room_masks_decode_each_room_of_the_index_image(scenes):
    masks = scenes[0].masks
    index = torch.from_numpy(data.index_image(masks, np.random.default_rng(3)))
    decoded, labels = room_masks(index)
    assert len(decoded) == len(labels) == len(masks)
    order = np.random.default_rng(3).permutation(np.arange(1, len(masks) + 1))
    for label, mask in zip(order, masks, strict=True):
        row = int(np.nonzero(labels.numpy() == label)[0][0])
        assert torch.equal(decoded[row] > 0.5, torch.from_numpy(mask))


@pytest.mark.parametrize("interior_pool", [False, True])
def test_room_network_ignores_the_room_order(scenes, interior_pool):
    scene = evidence_scene(scenes[0], 0.08)
    torch.manual_seed(0)
    network = RoomMetricNetwork(width=8, interior_pool=interior_pool).eval()
    masks = data.plan_masks(scene.rooms_px, scene.density.shape[1:])
    maps = torch.from_numpy(scene.density)[None]
    outs = [
        network(maps, torch.from_numpy(data.index_image(masks, np.random.default_rng(seed)))[None, None])
        for seed in (1, 2)
    ]
    assert torch.allclose(outs[0], outs[1], atol=1e-6)


def _two_rooms() -> tuple[torch.Tensor, np.ndarray]:
    """Evidence (4, 60, 90) of two 40 x 36 px rooms side by side, a 2 px wall between them, and their masks."""
    maps = np.zeros((4, 60, 90), np.float32)
    cv2.rectangle(maps[1], (4, 8), (85, 51), 1.0, 2)
    maps[1, 8:52, 44:46] = 1.0
    maps[2, 10:50, 6:44] = 1.0
    maps[2, 10:50, 46:84] = 1.0
    maps[2] *= 1.0 - maps[1]
    maps[0] = maps[1]
    masks = np.zeros((2, 60, 90), np.float32)
    masks[0, 10:50, 6:44] = 1.0
    masks[1, 10:50, 46:84] = 1.0
    return torch.from_numpy(maps), masks


def test_room_evidence_shows_walls_inside_merged_rooms_and_open_floor_beside_split_ones():
    maps, masks = _two_rooms()
    merged = masks.max(0)
    merged[10:50, 44:46] = 1.0
    half = masks[0].copy()
    half[:, :25] = 0.0
    rooms = torch.from_numpy(np.stack([masks[0], masks[1], merged, half]))
    core_wall, core_wall_length, core_virtual, border_on_walls, open_ring, free, core_free = room_evidence(
        rooms, maps
    ).T.tolist()
    assert core_wall[2] > 0.02 and core_wall_length[2] > 0.5  # the wall crosses the merged room's core
    assert max(core_wall_length[:2]) < 0.05 and max(core_wall[:2]) < 0.01
    assert core_virtual == [0.0] * 4
    assert min(border_on_walls[:2]) > 0.9 and border_on_walls[3] < 0.8  # the split piece's cut lies on open floor
    assert max(open_ring[:2]) < 0.05 and open_ring[3] > 0.15
    assert min(free[:2]) > 0.95 and min(core_free[:2]) > 0.99


def test_room_evidence_is_the_same_with_and_without_a_gradient_and_differentiable():
    maps, masks = _two_rooms()
    index = torch.from_numpy(masks[0] + 2 * masks[1])
    index = torch.from_numpy(cv2.GaussianBlur(index.numpy(), (5, 5), 1.0))  # soft outlines, as the rasteriser's
    fixed = room_evidence(room_masks(index)[0], maps)
    soft = index.clone().requires_grad_(True)
    traced = room_evidence(room_masks(soft)[0], maps)
    assert torch.allclose(fixed, traced.detach(), atol=1e-5)
    traced[:, 0].sum().backward()  # walls in the cores: moving the outlines changes them
    assert soft.grad is not None and float(soft.grad.abs().sum()) > 0


def test_room_evidence_networks_want_the_maps_beside_f():
    maps, masks = _two_rooms()
    network = RoomMetricNetwork(width=8, room_evidence=True).eval()
    index = torch.from_numpy(masks[0] + 2 * masks[1])[None, None]
    with torch.no_grad():
        features = network.encode(maps[None])
        assert network.parts(features, index, maps=maps[None])[0].shape == (1,)
        with pytest.raises(InputError, match="evidence maps"):
            network.parts(features, index)


def test_bad_shapes_are_an_input_error():
    with pytest.raises(InputError):
        MetricNetwork(width=8)(torch.rand(1, 1, 32, 32), torch.rand(1, 1, 32, 31))


def test_differentiable_with_respect_to_the_index_image(scenes):
    network = MetricNetwork(width=8).eval()
    density, index = _inputs(scenes[0])
    index.requires_grad_(True)
    network(density, index).sum().backward()
    assert index.grad is not None and float(index.grad.abs().sum()) > 0


def test_save_load_roundtrip_is_cached_and_deterministic(tmp_path, scenes):
    path = tmp_path / "metric.pt"
    torch.manual_seed(0)
    save_metric(MetricNetwork(width=8), {}, path)
    network = load_metric_network("cpu", path=path)
    assert load_metric_network("cpu", path=path) is network
    density, index = _inputs(scenes[1])
    assert torch.equal(network(density, index), network(density, index))


def test_missing_or_corrupt_weights_are_a_model_error(tmp_path):
    with pytest.raises(ModelError, match="missing"):
        load_metric_network("cpu", path=tmp_path / "absent.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a torch file")
    with pytest.raises(ModelError, match="corrupt"):
        load_metric_network("cpu", path=corrupt)
    foreign = tmp_path / "foreign.pt"
    torch.save({"kind": "segmenter", "state_dict": {}}, foreign)
    with pytest.raises(ModelError):
        load_metric_network("cpu", path=foreign)


def test_tiny_training_lowers_the_loss_and_is_reproducible(scenes):
    config = MetricTrainConfig(
        steps=24, batch_size=6, width=8, val_every=8, val_plans_per_scene=3, ranking_plans_per_scene=4
    )
    network, history = train_metric(config, scenes[:4], scenes[4:])
    assert history["train_rmse"][-1] < history["train_rmse"][0]
    again, _ = train_metric(config, scenes[:4], scenes[4:])
    for a, b in zip(network.state_dict().values(), again.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_one_example_per_scene_draws_as_make_example(scenes):
    scene = evidence_scene(scenes[0], 0.08)
    a = make_example(scene, np.random.default_rng(5))
    (b,) = make_examples(scene, np.random.default_rng(5), 1)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and a[2] == b[2] and a[4] == b[4]
    assert np.array_equal(a[3], b[3])


def test_plans_of_one_scene_share_its_augmented_maps(scenes):
    scene = evidence_scene(scenes[1], 0.08)
    examples = make_examples(scene, np.random.default_rng(2), 4)
    assert len(examples) == 4 and all(e[0] is examples[0][0] for e in examples)
    assert all(e[1].shape == examples[0][0].shape[1:] for e in examples)
    assert len({float(e[1].sum()) for e in examples}) > 1  # different plans
    density, index, target = _batch(examples, plans_per_scene=4)
    assert density.shape[0] == 1 and index.shape[0] == target.shape[0] == 4


def test_shared_evidence_features_give_the_loss_of_repeated_maps(scenes):
    """E computed once per scene and repeated for its plans = E of each plan's own copy of the maps."""
    torch.manual_seed(0)
    network = RoomMetricNetwork(width=8).train()
    config = MetricTrainConfig(width=8)
    rng = np.random.default_rng(4)
    examples = [e for scene in scenes[:2] for e in make_examples(evidence_scene(scene, 0.08), rng, 3)]
    shared, index, target = _batch(examples, plans_per_scene=3)
    repeated, index_again, _ = _batch(examples)
    assert shared.shape[0] == 2 and repeated.shape[0] == 6 and torch.equal(index, index_again)
    rmse_a, loss_a = room_loss(network, shared, index, target, examples, config, plans_per_scene=3)
    rmse_b, loss_b = room_loss(network, repeated, index, target, examples, config)
    assert torch.allclose(rmse_a, rmse_b, atol=1e-5) and torch.allclose(loss_a, loss_b, atol=1e-5)


@pytest.mark.parametrize("plans_per_scene", [1, 3])
def test_tiny_training_with_plans_per_scene_is_reproducible(scenes, plans_per_scene):
    config = MetricTrainConfig(
        steps=3, batch_size=6, plans_per_scene=plans_per_scene, width=8, val_every=3, val_plans_per_scene=2
    )
    config.ranking_plans_per_scene = 3
    network, history = train_metric(config, scenes[:3], scenes[3:])
    again, _ = train_metric(config, scenes[:3], scenes[3:])
    assert np.isfinite(history["final"]["rmse"])
    for a, b in zip(network.state_dict().values(), again.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_evidence_scene_scales_rooms_with_the_evidence(scenes):
    scene = scenes[2]  # 0.06 m/px -> 0.08 m/px
    work = evidence_scene(scene, 0.08)
    assert work.density.shape == (4, 72, 72)
    rooms = data.plan_masks(work.rooms_px, work.density.shape[1:])
    native = scene.masks.astype(np.float32)
    resized = np.stack([cv2.resize(m, (72, 72), interpolation=cv2.INTER_AREA) for m in native]) > 0.5
    for a, b in zip(rooms, resized, strict=True):
        assert (a & b).sum() / (a | b).sum() > 0.9


def test_old_density_checkpoints_still_load(tmp_path, scenes):
    path = tmp_path / "old.pt"
    torch.manual_seed(0)
    network = MetricNetwork(width=8)
    torch.save({"kind": "metric", "config": {"width": 8}, "state_dict": network.state_dict()}, path)
    loaded = load_metric_network("cpu", path=path)
    assert loaded.evidence_channels == 1
    density, index = _inputs(scenes[0])
    assert torch.equal(loaded(density, index), network.eval()(density, index))


def test_interior_pooling_is_saved_with_the_weights_and_older_room_checkpoints_load_without_it(tmp_path, scenes):
    scene = evidence_scene(scenes[1], 0.08)
    maps = torch.from_numpy(scene.density)[None]
    masks = data.plan_masks(scene.rooms_px, scene.density.shape[1:])
    index = torch.from_numpy(data.index_image(masks, np.random.default_rng(0)))[None, None]
    torch.manual_seed(0)
    pooled = RoomMetricNetwork(width=8, evidence_channels=4, metres_per_pixel=0.08, interior_pool=True).eval()
    save_metric(pooled, {}, tmp_path / "pooled.pt")
    loaded = load_metric_network("cpu", path=tmp_path / "pooled.pt")
    assert loaded.interior_pool and torch.equal(loaded(maps, index), pooled(maps, index))
    plain = RoomMetricNetwork(width=8, evidence_channels=4, metres_per_pixel=0.08).eval()
    config = {"arch": "rooms", "width": 8, "evidence_channels": 4, "metres_per_pixel": 0.08}
    torch.save({"kind": "metric", "config": config, "state_dict": plain.state_dict()}, tmp_path / "older.pt")
    older = load_metric_network("cpu", path=tmp_path / "older.pt")
    assert not older.interior_pool and torch.equal(older(maps, index), plain(maps, index))
    with pytest.raises(RuntimeError):  # the interior and border features widen the room head's input
        plain.load_state_dict(pooled.state_dict())
    full = RoomMetricNetwork(8, 4, 0.08, interior_pool=True, room_evidence=True).eval()
    save_metric(full, {}, tmp_path / "full.pt")
    loaded = load_metric_network("cpu", path=tmp_path / "full.pt")
    assert loaded.room_evidence and torch.equal(loaded(maps, index), full(maps, index))
    assert not older.room_evidence and not pooled.room_evidence


def test_evidence_network_wants_its_channels():
    network = MetricNetwork(width=8, evidence_channels=4, metres_per_pixel=0.08).eval()
    with pytest.raises(InputError, match="EvidenceMetric"):
        network(torch.rand(1, 1, 32, 32), torch.rand(1, 1, 32, 32))
    assert network(torch.rand(2, 4, 40, 33), torch.rand(2, 1, 40, 33)).shape == (2,)


@pytest.mark.parametrize("arch", [MetricNetwork, RoomMetricNetwork])
def test_evidence_metric_is_a_differentiable_scene_metric_on_windows(scenes, arch):
    torch.manual_seed(0)
    network = arch(width=8, evidence_channels=4, metres_per_pixel=0.08).eval()
    scene = scenes[3]
    metric = EvidenceMetric(network, scene_evidence(scene))
    masks = torch.from_numpy(scene.masks.astype(np.float32))
    full = (masks * torch.arange(1, len(masks) + 1).view(-1, 1, 1)).sum(0)
    for window in [(0, 0, 96, 96), (10, 20, 70, 90)]:
        u0, v0, u1, v1 = window
        index = full[v0:v1, u0:u1].clone().requires_grad_(True)
        value = metric(torch.zeros(v1 - v0, u1 - u0), index, window)
        assert value.shape == () and 0.0 <= float(value.detach()) <= 1.0
        value.backward()
        assert index.grad is not None and float(index.grad.abs().sum()) > 0
    assert metric.maps((0, 0, 96, 96)).shape == (1, 4, 72, 72)


def test_tiny_evidence_training_saves_a_loadable_evidence_network(tmp_path, scenes):
    config = MetricTrainConfig(steps=4, batch_size=3, width=8, val_every=2, val_plans_per_scene=2)
    config.ranking_plans_per_scene = 3
    network, history = train_metric(config, scenes[:3], scenes[3:])
    save_metric(network, history, tmp_path / "metric.pt")
    loaded = load_metric_network("cpu", path=tmp_path / "metric.pt")
    assert isinstance(loaded, RoomMetricNetwork) and loaded.interior_pool
    assert (loaded.evidence_channels, loaded.metres_per_pixel) == (4, 0.08)
    assert np.isfinite(history["final"]["rmse"])


def test_tiny_training_with_room_evidence_saves_it(tmp_path, scenes):
    config = MetricTrainConfig(steps=2, batch_size=4, plans_per_scene=2, width=8, val_every=2, room_evidence=True)
    config.val_plans_per_scene, config.ranking_plans_per_scene = 2, 2
    network, history = train_metric(config, scenes[:3], scenes[3:])
    save_metric(network, history, tmp_path / "metric.pt")
    assert load_metric_network("cpu", path=tmp_path / "metric.pt").room_evidence
    assert np.isfinite(history["final"]["rmse"])


def test_shipped_network_loads_and_is_fast_enough_to_call():
    network = load_metric_network("cpu")
    c = network.evidence_channels
    out = network(torch.zeros(1, c, 256, 256), torch.zeros(1, 1, 256, 256))
    assert out.shape == (1,)


def test_ground_truth_plan_outranks_its_perturbations_on_fresh_scenes():
    from models.scenes import simulated_scenes
    from models.train_metric import predict, ranking_set

    network = load_metric_network("cpu")
    groups = ranking_set(scenes_for(network, simulated_scenes("s3d-like", 3, seed=9_100_000)), 12, seed=3)
    wins = total = 0
    for truth, others in groups:
        scores = predict(network, [truth, *others])
        wins += int((scores[0] > scores[1:]).sum())
        total += len(others)
    assert total >= 20 and wins / total >= 0.9


def test_pipeline_runs_with_the_shipped_metric_network(scenes):
    """run_floorplan binds NetworkMetric to the map's evidence; unbound, it says what it needs."""
    from services.floorplan.metric import NetworkMetric
    from services.floorplan.pipeline import FloorplanOptions, run_floorplan

    metric = NetworkMetric(load_metric_network("cpu"))
    with pytest.raises(InputError, match="bind"):
        metric(torch.zeros(16, 16), torch.zeros(16, 16), (0, 0, 16, 16))
    scene = scenes[0]
    options = FloorplanOptions(method="full", iterations=8, resolution_m=scene.metres_per_pixel, metric=metric)
    result = run_floorplan(scene.density, options)
    assert result.plan.rooms and all(room.polygon.is_valid for room in result.plan.rooms)
