"""Training of the room segmenter (U-Net to room-interior and room-boundary maps).

Each step takes random crops of training scenes (simulated density maps, and with probability
``occupancy_share`` an occupancy-like rendering of the same plan, see ``models.scenes.occupancy_like``),
rotated / mirrored, and minimises the binary cross-entropy of both maps with Adam. Validation on
held-out scenes: proposal recall (a ground-truth room counts if some segment has IoU >= 0.7) and
precision (share of segments with IoU >= 0.7 to some room), over the thresholds of ``segment_instances``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as nnf

from models import data
from models.scenes import Scene, occupancy_like
from models.segmenter import EROSIONS_M, THRESHOLDS, WEIGHTS, RoomSegmenter, instances_from_maps, predict_maps

ProgressFn = Callable[[int, int, dict], None]
MATCH_IOU = 0.7


@dataclass
class SegmenterTrainConfig:
    """Defaults reproduce the shipped weights (see ``models/cards/segmenter.md``)."""

    seed: int = 0
    preset: str = "s3d-like,s3d-like,nonmanhattan,hard"  # training scenes use these in turn
    val_preset: str = "s3d-like"
    train_scenes: int = 320
    val_scenes: int = 40
    steps: int = 1000
    batch_size: int = 8
    crop: int = 96
    lr: float = 1e-3
    width: int = 12
    levels: int = 4
    occupancy_share: float = 0.35
    boundary_weight: float = 3.0
    val_every: int = 100
    threads: int = 1
    out: Path = field(default_factory=lambda: WEIGHTS)


def make_crop(scene: Scene, rng: np.random.Generator, crop: int) -> tuple[np.ndarray, np.ndarray]:
    """(density (1, c, c), targets (2, c, c)) of a random crop (zero padded), rotated, mirrored, rescaled."""
    interior, boundary = data.segmenter_targets(scene.labels)
    stack = np.stack([scene.density, interior, boundary]).astype(np.float32)
    h, w = stack.shape[1:]
    pad_v, pad_u = max(0, crop - h), max(0, crop - w)
    if pad_v or pad_u:
        stack = np.pad(stack, ((0, 0), (0, pad_v), (0, pad_u)))
        h, w = stack.shape[1:]
    v = int(rng.integers(h - crop + 1))
    u = int(rng.integers(w - crop + 1))
    stack = np.rot90(stack[:, v : v + crop, u : u + crop], int(rng.integers(4)), axes=(1, 2))
    if rng.random() < 0.5:
        stack = stack[:, :, ::-1]
    stack = np.ascontiguousarray(stack)
    return data.random_gain(stack[:1], rng), stack[1:]


def proposal_scores(masks: Sequence[np.ndarray], gt: np.ndarray) -> tuple[int, int, int]:
    """(ground-truth rooms found with IoU >= 0.7, segments matching some room, segment count)."""
    if len(gt) == 0 or not masks:
        return 0, 0, len(masks)
    ious = data.iou_matrix(gt, np.stack(masks))
    return int((ious.max(1) >= MATCH_IOU).sum()), int((ious.max(0) >= MATCH_IOU).sum()), len(masks)


def evaluate_segmenter(
    network: RoomSegmenter, scenes: Sequence[Scene], thresholds: Sequence[float] = THRESHOLDS
) -> dict[str, float]:
    """Proposal recall and precision over ``scenes`` (rooms and segments pooled)."""
    network.eval()
    found = rooms = matched = segments = 0
    for scene in scenes:
        interior, boundary = predict_maps(scene.density, network)
        erosions = [e / scene.metres_per_pixel for e in EROSIONS_M]
        masks = instances_from_maps(interior, boundary, thresholds, erosions_px=erosions)
        f, m, n = proposal_scores(masks, scene.masks)
        found, matched, segments, rooms = found + f, matched + m, segments + n, rooms + len(scene.masks)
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
    """Train the U-Net on ``train`` scenes, validating on ``val`` and their occupancy-like renderings."""
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    network = RoomSegmenter(width=config.width, levels=config.levels)
    optimiser = torch.optim.Adam(network.parameters(), lr=config.lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=max(1, config.steps))
    val_rng = np.random.default_rng(config.seed + 1)
    val_occupancy = [occupancy_like(scene, val_rng) for scene in val]
    weight = torch.tensor([1.0, config.boundary_weight]).view(1, 2, 1, 1)
    history: dict = {"step": [], "train_loss": [], "val": [], "val_occupancy": []}
    running: list[float] = []
    start = time.time()
    for step in range(1, config.steps + 1):
        network.train()
        crops = []
        for _ in range(config.batch_size):
            scene = train[int(rng.integers(len(train)))]
            if rng.random() < config.occupancy_share:
                scene = occupancy_like(scene, rng)
            crops.append(make_crop(scene, rng, config.crop))
        density = torch.from_numpy(np.stack([c[0] for c in crops]))
        target = torch.from_numpy(np.stack([c[1] for c in crops]))
        logits = network(density)
        loss = (nnf.binary_cross_entropy_with_logits(logits, target, reduction="none") * weight).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        schedule.step()
        running.append(float(loss.detach()))
        if step % config.val_every == 0 or step == config.steps:
            metrics = evaluate_segmenter(network, val)
            occupancy = evaluate_segmenter(network, val_occupancy)
            history["step"].append(step)
            history["train_loss"].append(float(np.mean(running)))
            history["val"].append(metrics)
            history["val_occupancy"].append(occupancy)
            running = []
            if progress:
                progress(step, config.steps, {**metrics, "occ_recall": occupancy["recall"]})
        elif progress:
            progress(step, config.steps, {})
    history["seconds"] = time.time() - start
    history["final"] = {"sim": history["val"][-1], "occupancy_like": history["val_occupancy"][-1]}
    history["config"] = data.config_record(config)
    return network, history


def save_segmenter(network: RoomSegmenter, history: dict, path: Path, metres_per_pixel: float | None) -> None:
    """Weights file read by ``models.segmenter.load_segmenter``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    checkpoint = {
        "kind": "segmenter",
        "config": {"width": network.width, "levels": network.levels},
        "state_dict": network.state_dict(),
        "metres_per_pixel": metres_per_pixel,
        "final": history.get("final", {}),
        "train_config": history.get("config", {}),
    }
    torch.save(checkpoint, path)
