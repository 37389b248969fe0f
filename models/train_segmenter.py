"""Training of the room segmenter (U-Net from the pipeline's evidence to room-interior and room-boundary maps).

Training scenes are simulated scans as the pipeline loads them (``models.scenes``: ``Scene.pipeline``,
the pipeline's resolution and framing, the points' vertical extent as wall evidence) and occupancy-like
renderings of the same plans (``models.scenes.occupancy_like``, read like a laser map: walls, known
free floor); both go through ``services.floorplan.evidence.compute_evidence`` as at run time and are
resampled to the network's working resolution (``models.segmenter.WORK_MPP``). Each step takes random
crops around room pixels, rotated / mirrored, and minimises the binary cross-entropy of both maps with
Adam. Validation on held-out scenes, at their own resolution through ``LearnedSegmenter``'s path:
proposal recall (a ground-truth room counts if some segment has IoU >= 0.7) and precision (share of
segments with IoU >= 0.7 to some room), over the thresholds and erosions of ``segment_instances``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as nnf

from models import data
from models.scenes import Scene, occupancy_like, pipeline_view, scene_evidence
from models.segmenter import (
    CHANNELS,
    EROSIONS_M,
    THRESHOLDS,
    WEIGHTS,
    WORK_MPP,
    RoomSegmenter,
    instances_from_maps,
    predict_maps,
    working_channels,
)

ProgressFn = Callable[[int, int, dict], None]
MATCH_IOU = 0.7


@dataclass
class SegmenterTrainConfig:
    """Defaults reproduce the shipped weights (see ``models/cards/segmenter.md``)."""

    seed: int = 0
    preset: str = "s3d-like,s3d-like,nonmanhattan,large"  # training scenes use these in turn
    val_preset: str = "s3d-like"
    train_scenes: int = 320
    val_scenes: int = 40
    steps: int = 2800
    batch_size: int = 8
    crop: int = 128
    lr: float = 1e-3
    width: int = 12
    levels: int = 4
    occupancy_share: float = 0.35
    occupancy_variants: int = 2  # occupancy-like renderings per training scene, drawn once
    boundary_weight: float = 3.0
    work_mpp: float = WORK_MPP
    val_every: int = 400
    threads: int = 1
    out: Path = field(default_factory=lambda: WEIGHTS)


@dataclass
class Sample:
    """A training map at the working resolution: ``channels`` (C, H, W) float16, ``targets`` (2, H, W)
    uint8 (room interior, room boundary), ``rooms`` (N, 2) int (v, u) pixels of rooms (crop centres)."""

    channels: np.ndarray
    targets: np.ndarray
    rooms: np.ndarray


def make_sample(scene: Scene, work_mpp: float = WORK_MPP) -> Sample:
    """The scene's evidence (``scene_evidence``) resampled to ``work_mpp`` and its targets there."""
    channels = working_channels(scene_evidence(scene), work_mpp)
    h, w = channels.shape[1:]
    labels = cv2.resize(scene.labels.astype(np.float32), (w, h), interpolation=cv2.INTER_NEAREST).astype(np.int32)
    interior, boundary = data.segmenter_targets(labels)
    rooms = np.argwhere(labels > 0)
    if len(rooms) == 0:
        rooms = np.array([[h // 2, w // 2]])
    return Sample(channels.astype(np.float16), np.stack([interior, boundary]).astype(np.uint8), rooms[::7])


def make_crop(sample: Sample, rng: np.random.Generator, crop: int) -> tuple[np.ndarray, np.ndarray]:
    """(channels (C, c, c), targets (2, c, c)) float32 of a random crop around a room pixel (zero padded),
    rotated by a multiple of 90 degrees and maybe mirrored."""
    stack = np.concatenate([sample.channels.astype(np.float32), sample.targets.astype(np.float32)])
    v, u = sample.rooms[int(rng.integers(len(sample.rooms)))]
    v0 = int(v) - crop // 2 + int(rng.integers(-crop // 4, crop // 4 + 1))
    u0 = int(u) - crop // 2 + int(rng.integers(-crop // 4, crop // 4 + 1))
    h, w = stack.shape[1:]
    out = np.zeros((stack.shape[0], crop, crop), np.float32)
    sv, su = max(0, v0), max(0, u0)
    ev, eu = min(h, v0 + crop), min(w, u0 + crop)
    if ev > sv and eu > su:
        out[:, sv - v0 : ev - v0, su - u0 : eu - u0] = stack[:, sv:ev, su:eu]
    out = np.rot90(out, int(rng.integers(4)), axes=(1, 2))
    if rng.random() < 0.5:
        out = out[:, :, ::-1]
    out = np.ascontiguousarray(out)
    c = len(CHANNELS)
    return out[:c], out[c:]


def proposal_scores(masks: Sequence[np.ndarray], gt: np.ndarray) -> tuple[int, int, int]:
    """(ground-truth rooms found with IoU >= 0.7, segments matching some room, segment count)."""
    if len(gt) == 0 or not masks:
        return 0, 0, len(masks)
    ious = data.iou_matrix(gt, np.stack(masks))
    return int((ious.max(1) >= MATCH_IOU).sum()), int((ious.max(0) >= MATCH_IOU).sum()), len(masks)


@dataclass
class Case:
    """A held-out map: its evidence (as the pipeline computes it) and ground-truth room masks."""

    evidence: object
    masks: np.ndarray


def make_case(scene: Scene) -> Case:
    return Case(scene_evidence(scene), scene.masks)


def evaluate_segmenter(
    network: RoomSegmenter,
    cases: Sequence[Case | Scene],
    thresholds: Sequence[float] = THRESHOLDS,
    erosions_m: Sequence[float] = EROSIONS_M,
) -> dict[str, float]:
    """Proposal recall and precision over ``cases`` (rooms and segments pooled), each map at its own resolution."""
    network.eval()
    found = rooms = matched = segments = 0
    for case in cases:
        case = case if isinstance(case, Case) else make_case(case)
        interior, boundary = predict_maps(case.evidence, network)
        mpp = case.evidence.metres_per_pixel
        erosions = [e / mpp for e in erosions_m]
        masks = instances_from_maps(interior, boundary, thresholds, erosions_px=erosions)
        f, m, n = proposal_scores(masks, case.masks)
        found, matched, segments, rooms = found + f, matched + m, segments + n, rooms + len(case.masks)
    return {
        "recall": found / rooms if rooms else float("nan"),
        "precision": matched / segments if segments else float("nan"),
        "rooms": rooms,
        "segments": segments,
    }


def train_segmenter(
    config: SegmenterTrainConfig,
    train: Sequence[Scene],
    val: Sequence[Scene],
    progress: ProgressFn | None = None,
) -> tuple[RoomSegmenter, dict]:
    """Train the U-Net on ``train`` scenes (as the pipeline loads them, and occupancy-like renderings of
    them), validating on ``val`` and their occupancy-like renderings."""
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    prepare_start = time.time()
    train = [pipeline_view(scene) for scene in train]
    samples = [make_sample(scene, config.work_mpp) for scene in train]
    occupancy = [
        make_sample(occupancy_like(scene, rng), config.work_mpp)
        for scene in train
        for _ in range(config.occupancy_variants)
    ]
    val_rng = np.random.default_rng(config.seed + 1)
    val = [pipeline_view(scene) for scene in val]
    val_cases = [make_case(scene) for scene in val]
    val_occupancy = [make_case(occupancy_like(scene, val_rng)) for scene in val]
    network = RoomSegmenter(width=config.width, levels=config.levels, in_channels=len(CHANNELS))
    network.metres_per_pixel = config.work_mpp
    optimiser = torch.optim.Adam(network.parameters(), lr=config.lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=max(1, config.steps))
    weight = torch.tensor([1.0, config.boundary_weight]).view(1, 2, 1, 1)
    history: dict = {"step": [], "train_loss": [], "val": [], "val_occupancy": [], "seconds_at": []}
    history["prepare_seconds"] = time.time() - prepare_start
    running: list[float] = []
    start = time.time()
    for step in range(1, config.steps + 1):
        network.train()
        crops = []
        for _ in range(config.batch_size):
            pool = occupancy if occupancy and rng.random() < config.occupancy_share else samples
            crops.append(make_crop(pool[int(rng.integers(len(pool)))], rng, config.crop))
        channels = torch.from_numpy(np.stack([c[0] for c in crops]))
        target = torch.from_numpy(np.stack([c[1] for c in crops]))
        logits = network(channels)
        loss = (nnf.binary_cross_entropy_with_logits(logits, target, reduction="none") * weight).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        running.append(float(loss.detach()))
        if step % config.val_every == 0 or step == config.steps:
            metrics = evaluate_segmenter(network, val_cases)
            occupancy_metrics = evaluate_segmenter(network, val_occupancy)
            history["step"].append(step)
            history["train_loss"].append(float(np.mean(running)))
            history["val"].append(metrics)
            history["val_occupancy"].append(occupancy_metrics)
            history["seconds_at"].append(time.time() - start)
            running = []
            if progress:
                progress(step, config.steps, {**metrics, "occ_recall": occupancy_metrics["recall"]})
        elif progress:
            progress(step, config.steps, {})
    history["seconds"] = time.time() - start
    history["final"] = {"sim": history["val"][-1], "occupancy_like": history["val_occupancy"][-1]}
    history["config"] = data.config_record(config)
    return network, history


def save_segmenter(network: RoomSegmenter, history: dict, path: Path, metres_per_pixel: float | None = None) -> None:
    """Weights file read by ``models.segmenter.load_segmenter``; ``metres_per_pixel``: the working resolution
    (default: the network's own, ``network.metres_per_pixel``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    checkpoint = {
        "kind": "segmenter",
        "config": {"width": network.width, "levels": network.levels, "in_channels": network.in_channels},
        "state_dict": network.state_dict(),
        "metres_per_pixel": getattr(network, "metres_per_pixel", None) or metres_per_pixel,
        "channels": list(CHANNELS),
        "final": history.get("final", {}),
        "train_config": history.get("config", {}),
    }
    torch.save(checkpoint, path)
