"""Training of the metric network f(I, F(P)) (MonteFloor, "Training the metric network").

Each step draws plans from training scenes (``models.data.sample_plan``: the paper's recipe, small
perturbations and proposal-like plans), renders F(P) with the engine's soft rasteriser (the same
image the pipeline feeds f at run time), and minimises the RMSE between f and the matched IoU with
Adam (lr 1e-3, cosine decay); the "rooms" network (``models.metric.RoomMetricNetwork``) also learns each
room's matched IoU, whether a decoded index is a room, and the denominator max(#gt, #rooms) (``room_loss``).
Validation on held-out scenes: RMSE, Spearman rank correlation, and how often the ground-truth plan scores
above its perturbed versions.

A step draws ``batch_size / plans_per_scene`` scenes and ``plans_per_scene`` plans on each, under one augmentation
per scene (``make_examples``): the evidence encoder E, which does not depend on F, runs once per scene and its
features are shared by the scene's plans (``room_loss``), and no map is zero-padded to a larger scene's size when
one scene fills the step. ``plans_per_scene`` = 1 is the earlier step (one scene per plan).

``inputs="evidence"`` (the default): each scene is taken as the pipeline loads it
(``models.scenes.pipeline_view``), its ``Evidence`` (``scene_evidence``) resampled to the working resolution
``metres_per_pixel`` (``models.segmenter.working_channels``), the ground-truth rooms scaled with it
(``evidence_scene``); plans, F and the target are made at that resolution. ``inputs="density"``: the
older network on the 256 x 256 density map.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as nnf
from scipy.optimize import linear_sum_assignment
from scipy.stats import spearmanr

from models import data
from models.metric import ARCHS, WEIGHTS, MetricNetwork, RoomMetricNetwork
from models.scenes import Scene, pipeline_view, scene_evidence
from models.segmenter import CHANNELS, working_channels
from services.errors import InputError

EVIDENCE_CHANNELS = len(CHANNELS)
WORK_MPP = 0.08
ROOM_OPTIONS = ("interior_pool", "room_evidence")  # saved in the checkpoint's config when on

ProgressFn = Callable[[int, int, dict], None]


@dataclass
class MetricTrainConfig:
    """Defaults reproduce the shipped weights (see ``models/cards/metric.md``)."""

    seed: int = 0
    preset: str = "s3d-like,s3d-like,nonmanhattan,hard"  # training scenes use these in turn
    val_preset: str = "s3d-like"
    train_scenes: int = 320
    val_scenes: int = 40
    steps: int = 2300
    batch_size: int = 16  # plans per step
    plans_per_scene: int = 8  # plans per scene and step, sharing the scene's augmentation and evidence features E
    lr: float = 1e-3
    width: int = 16
    val_every: int = 200
    val_plans_per_scene: int = 6
    ranking_plans_per_scene: int = 12
    threads: int = 1
    inputs: str = "evidence"  # "evidence": the pipeline's evidence at metres_per_pixel; "density": sqrt(density)
    arch: str = "rooms"  # "rooms": models.metric.RoomMetricNetwork; "global": MetricNetwork (global pooling)
    room_weight: float = 1.0  # rooms arch: weight of the per-room RMSE (q_i against the matched IoU)
    count_weight: float = 0.3  # rooms arch: weight of the log error of the predicted max(#gt, #rooms)
    interior_pool: bool = True  # rooms arch: also pool P on each room's interior and border band (merged / split)
    room_evidence: bool = True  # rooms arch: per-room evidence features at the working resolution (merged / split)
    metres_per_pixel: float = WORK_MPP
    out: Path = field(default_factory=lambda: WEIGHTS)


@dataclass
class EvidenceScene:
    """A scene at the metric network's working resolution: ``density`` holds the evidence channels (C, h, w)
    (``models.segmenter.working_channels``), ``rooms_px`` the ground-truth rooms in its pixels."""

    density: np.ndarray
    rooms_px: list[np.ndarray]
    name: str = ""


def evidence_scene(scene: Scene, metres_per_pixel: float = WORK_MPP) -> EvidenceScene:
    """``scene`` as the pipeline loads it and computes its evidence, at ``metres_per_pixel``."""
    view = pipeline_view(scene)
    maps = working_channels(scene_evidence(view), metres_per_pixel)
    h, w = view.density.shape
    su, sv = maps.shape[2] / w, maps.shape[1] / h
    rooms = [np.stack([(r[:, 0] + 0.5) * su - 0.5, (r[:, 1] + 0.5) * sv - 0.5], axis=1) for r in view.rooms_px]
    return EvidenceScene(maps, rooms, view.name)


def scenes_for(network: MetricNetwork, scenes: Sequence[Scene]) -> list:
    """``scenes`` as ``network`` sees them: ``evidence_scene`` for an evidence network, else unchanged."""
    if network.evidence_channels == 1:
        return list(scenes)
    return [evidence_scene(s, network.metres_per_pixel or WORK_MPP) for s in scenes]


def render_index_image(
    plan: Sequence[np.ndarray], shape: tuple[int, int], rng: np.random.Generator
) -> tuple[np.ndarray, list[int]]:
    """F(P) (H, W) float32 of a pixel plan with the engine's soft rasteriser, room indices shuffled, and the
    index of each room of ``plan`` with >= 3 vertices (in plan order; the others are not drawn)."""
    from services.engine.render import index_image, rasterize

    rooms = [[torch.as_tensor(room, dtype=torch.float32)] for room in plan if len(room) >= 3]
    if not rooms:
        return np.zeros(shape, dtype=np.float32), []
    with torch.no_grad():
        masks = rasterize(rooms, shape[0], shape[1])
        order = (rng.permutation(len(rooms)) + 1).tolist()
        return index_image(masks, order).numpy().astype(np.float32), order


def room_targets(gt_masks: np.ndarray, pred_masks: np.ndarray, order: Sequence[int]) -> np.ndarray:
    """Matched IoU of each drawn room (as ``data.plan_score`` matches them; 0 when unmatched), by index - 1."""
    ious = data.iou_matrix(gt_masks, pred_masks)
    matched = np.zeros(len(pred_masks))
    if ious.size:
        rows, cols = linear_sum_assignment(-ious)
        matched[cols] = ious[rows, cols]
    by_index = np.zeros(len(order), dtype=np.float32)
    by_index[np.asarray(order, dtype=int) - 1] = matched
    return by_index


def make_examples(
    scene: Scene | EvidenceScene,
    rng: np.random.Generator,
    count: int = 1,
    plans: Sequence[data.Plan] | None = None,
    augment: bool = True,
) -> list[tuple]:
    """``count`` examples (as ``make_example``) of one scene, all under the same augmentation (sampled plans
    unless ``plans`` is given): the maps are shared, so the evidence encoder runs once for all of them.

    Random draws in order: the plans, the augmentation, then each plan's index shuffle (``count`` = 1 draws as
    ``make_example`` always did).
    """
    density, gt_plan = scene.density, scene.rooms_px
    shape = density.shape[-2:]
    if plans is None:
        gt_masks = data.plan_masks(gt_plan, shape)
        plans = [data.sample_plan(gt_plan, gt_masks, rng) for _ in range(count)]
    plans = list(plans)
    if augment:
        density, (gt_plan, *plans) = data.augment_scene(density, [gt_plan, *plans], rng)
        if density.ndim == 2:  # the density map's percentile normalisation varies; evidence is scaled to walls
            density = data.random_gain(density, rng)
    shape = density.shape[-2:]
    maps = density.astype(np.float32)
    gt_masks = data.nonempty(data.plan_masks(gt_plan, shape))
    examples = []
    for plan in plans:
        drawn = [room for room in plan if len(room) >= 3]
        pred_masks = data.plan_masks(drawn, shape)
        target = data.plan_score(gt_masks, data.nonempty(pred_masks))
        index, order = render_index_image(drawn, shape, rng)
        examples.append((maps, index, target, room_targets(gt_masks, pred_masks, order), len(gt_masks)))
    return examples


def make_example(
    scene: Scene | EvidenceScene, rng: np.random.Generator, plan: data.Plan | None = None, augment: bool = True
):
    """(maps, F(P) (H, W), target, matched IoU of each room by index - 1, #gt rooms) for one plan of ``scene``
    (a sampled one unless ``plan`` is given); maps: the density (H, W) of a ``Scene``, the evidence channels
    (C, H, W) of an ``EvidenceScene``.

    The maps and both plans go through the same rotation / flip / shift (vertices transformed
    exactly, so F is rendered from polygons as at run time).
    """
    return make_examples(scene, rng, 1, None if plan is None else [plan], augment)[0]


def _pad(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    h, w = image.shape[-2:]
    pad = [(0, 0)] * (image.ndim - 2) + [(0, shape[0] - h), (0, shape[1] - w)]
    return np.pad(image, pad) if (h, w) != tuple(shape) else image


def _batch(examples: list[tuple], plans_per_scene: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Stacked maps (B / plans_per_scene, C, H, W), F (B, 1, H, W) and targets (B,); maps of different sizes are
    zero-padded at the bottom / right to the largest (no evidence, no room). With ``plans_per_scene`` = k,
    examples come in runs of k sharing one map (``make_examples``) and the maps are stacked once per run."""
    shape = (max(e[1].shape[0] for e in examples), max(e[1].shape[1] for e in examples))
    maps = np.stack([_pad(e[0], shape) for e in examples[::plans_per_scene]])
    density = torch.from_numpy(maps[:, None] if maps.ndim == 3 else maps)
    index = torch.from_numpy(np.stack([_pad(e[1], shape) for e in examples]))[:, None]
    target = torch.tensor([e[2] for e in examples], dtype=torch.float32)
    return density, index, target


@torch.no_grad()
def predict(network: MetricNetwork, examples: list, batch_size: int = 16) -> np.ndarray:
    """f of each example; maps of different sizes are scored one at a time (no padding, as at run time)."""
    network.eval()
    if examples and len({e[1].shape for e in examples}) > 1:
        batch_size = 1
    out = []
    for start in range(0, len(examples), batch_size):
        density, index, _ = _batch(examples[start : start + batch_size])
        out.append(network(density, index).numpy())
    return np.concatenate(out) if out else np.zeros(0)


def validation_set(scenes: Sequence[Scene], plans_per_scene: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    return [make_example(scene, rng) for scene in scenes for _ in range(plans_per_scene)]


def ranking_set(scenes: Sequence[Scene], plans_per_scene: int, seed: int) -> list[tuple[tuple, list]]:
    """Per scene: the ground-truth example and examples of its perturbed plans (targets < 0.999), unaugmented."""
    rng = np.random.default_rng(seed)
    groups = []
    for scene in scenes:
        truth = make_example(scene, rng, plan=scene.rooms_px, augment=False)
        others = []
        for _ in range(plans_per_scene):
            example = make_example(scene, rng, augment=False)
            if example[2] < 0.999 * truth[2]:
                others.append(example)
        groups.append((truth, others))
    return groups


def evaluate(network: MetricNetwork, val: list, ranking: list) -> dict[str, float]:
    """RMSE and Spearman of predicted vs true IoU; share of perturbed plans the ground truth beats."""
    pred = predict(network, val)
    target = np.array([e[2] for e in val])
    wins = total = 0
    for truth, others in ranking:
        if not others:
            continue
        scores = predict(network, [truth, *others])
        wins += int((scores[0] > scores[1:]).sum())
        total += len(others)
    return {
        "rmse": float(np.sqrt(np.mean((pred - target) ** 2))),
        "spearman": float(spearmanr(pred, target).statistic) if len(val) > 2 else float("nan"),
        "gt_beats_perturbed": wins / total if total else float("nan"),
        "val_examples": len(val),
        "ranking_pairs": total,
    }


def _rmse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Root mean squared error (differentiable at 0)."""
    return torch.sqrt(torch.mean((pred - target) ** 2) + 1e-12)


def _room_target(by_index: np.ndarray, labels: torch.Tensor) -> torch.Tensor:
    """Targets of the decoded rooms ``labels``; an index above the room count (overlapping rooms sum in F) is no
    room of the plan: target 0."""
    padded = np.zeros(max(len(by_index), int(labels.max()) if len(labels) else 0), dtype=np.float32)
    padded[: len(by_index)] = by_index
    return torch.from_numpy(padded)[labels - 1]


def room_loss(
    network: RoomMetricNetwork,
    density: torch.Tensor,
    index: torch.Tensor,
    target: torch.Tensor,
    examples: list[tuple],
    config: MetricTrainConfig,
    plans_per_scene: int = 1,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(RMSE of f, training loss): RMSE of f + room_weight * (RMSE of the rooms' q_i against their matched IoUs
    + binary cross-entropy of e_i, index i <= R) + count_weight * mean squared log error of the predicted
    denominator against max(#gt, R).

    ``density`` holds one map per run of ``plans_per_scene`` examples (``_batch``): the evidence features E are
    computed once per map and shared by the run's plans."""
    sizes = [tuple(e[1].shape) for e in examples]
    features = network.encode(density)
    if plans_per_scene > 1:
        features = features.repeat_interleave(plans_per_scene, dim=0)
    maps = density.repeat_interleave(plans_per_scene, dim=0) if network.room_evidence else None
    scores, rooms, counts = network.parts(features, index, sizes, maps)
    rmse = _rmse(scores, target)
    q = torch.cat([r[1] for r in rooms])
    q_target = torch.cat([_room_target(e[3], r[0]) for e, r in zip(examples, rooms, strict=True)])
    room_term = _rmse(q, q_target) if len(q) else q.sum()
    is_room = torch.cat([(r[0] <= len(e[3])).float() for e, r in zip(examples, rooms, strict=True)])
    exists = torch.cat([r[2] for r in rooms])
    room_term = room_term + (nnf.binary_cross_entropy(exists, is_room) if len(exists) else exists.sum())
    truth = torch.tensor([max(1, e[4], len(e[3])) for e in examples], dtype=counts.dtype)
    count_loss = torch.mean((torch.log(counts.clamp(min=0.5)) - torch.log(truth)) ** 2)
    return rmse, rmse + config.room_weight * room_term + config.count_weight * count_loss


def train_metric(
    config: MetricTrainConfig,
    train: Sequence[Scene],
    val: Sequence[Scene],
    progress: ProgressFn | None = None,
) -> tuple[MetricNetwork, dict]:
    """Train f on ``train`` scenes, validating on ``val``; returns the network and the history."""
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    if config.arch not in ARCHS or (config.arch == "rooms" and config.inputs != "evidence"):
        raise InputError(f"metric arch must be one of {', '.join(ARCHS)} ('rooms' reads the evidence)")
    if config.inputs == "evidence":
        train = [s if isinstance(s, EvidenceScene) else evidence_scene(s, config.metres_per_pixel) for s in train]
        val = [s if isinstance(s, EvidenceScene) else evidence_scene(s, config.metres_per_pixel) for s in val]
        extra = (
            {"interior_pool": config.interior_pool, "room_evidence": config.room_evidence}
            if config.arch == "rooms"
            else {}
        )
        network = ARCHS[config.arch](config.width, EVIDENCE_CHANNELS, config.metres_per_pixel, **extra)
    elif config.inputs == "density":
        network = MetricNetwork(width=config.width)
    else:
        raise InputError(f"metric inputs must be 'evidence' or 'density', got {config.inputs!r}")
    optimiser = torch.optim.Adam(network.parameters(), lr=config.lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=max(1, config.steps))
    val_examples = validation_set(val, config.val_plans_per_scene, config.seed + 1)
    ranking = ranking_set(val, config.ranking_plans_per_scene, config.seed + 2)
    history: dict = {"step": [], "train_rmse": [], "val": []}
    plans_per_scene = max(1, min(config.plans_per_scene, config.batch_size))
    scenes_per_step = max(1, config.batch_size // plans_per_scene)
    running: list[float] = []
    start = time.time()
    for step in range(1, config.steps + 1):
        network.train()
        examples = [
            example
            for _ in range(scenes_per_step)
            for example in make_examples(train[int(rng.integers(len(train)))], rng, plans_per_scene)
        ]
        density, index, target = _batch(examples, plans_per_scene)
        if isinstance(network, RoomMetricNetwork):
            rmse, loss = room_loss(network, density, index, target, examples, config, plans_per_scene)
        else:
            rmse = loss = _rmse(network(density.repeat_interleave(plans_per_scene, dim=0), index), target)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        running.append(float(rmse.detach()))
        if step % config.val_every == 0 or step == config.steps:
            metrics = evaluate(network, val_examples, ranking)
            history["step"].append(step)
            history["train_rmse"].append(float(np.mean(running)))
            history["val"].append(metrics)
            running = []
            if progress:
                progress(step, config.steps, metrics)
        elif progress:
            progress(step, config.steps, {})
    history["seconds"] = time.time() - start
    history["final"] = history["val"][-1] if history["val"] else {}
    history["config"] = data.config_record(config)
    return network, history


def save_metric(network: MetricNetwork, history: dict, path: Path) -> None:
    """Weights file read by ``models.metric.load_metric_network``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    checkpoint = {
        "kind": "metric",
        "config": {
            "arch": network.arch,
            "width": network.width,
            "evidence_channels": network.evidence_channels,
            "metres_per_pixel": network.metres_per_pixel,
            **{key: True for key in ROOM_OPTIONS if getattr(network, key, False)},
        },
        "state_dict": network.state_dict(),
        "final": history.get("final", {}),
        "train_config": history.get("config", {}),
    }
    torch.save(checkpoint, path)
