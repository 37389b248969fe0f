"""``montescan train metric|segmenter``: train a learned part on simulated scenes, reproducibly from a seed."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

CARDS = Path(__file__).resolve().parent.parent / "models" / "cards"
VAL_SEED = 1_000_000  # held-out scenes: seed + VAL_SEED, never seen in training


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("train", help="train the metric network or the room segmenter")
    parser.add_argument("model", choices=("metric", "segmenter"), help="which learned part to train")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default 0)")
    parser.add_argument("--preset", default=None, help="training presets, comma-separated, used in turn")
    parser.add_argument("--val-preset", default=None, help="held-out preset (default s3d-like)")
    parser.add_argument("--train-scenes", type=int, default=None, help="simulated training scenes")
    parser.add_argument("--val-scenes", type=int, default=None, help="simulated held-out scenes")
    parser.add_argument("--steps", type=int, default=None, help="optimiser steps")
    parser.add_argument("--batch-size", type=int, default=None)
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default 1)")
    parser.add_argument("--out", type=Path, default=None, help="weights file (default models/weights/<model>.pt)")
    parser.add_argument("--curve", type=Path, default=None, help="validation curve PNG (default models/cards/)")
    parser.add_argument(
        "--cache", type=Path, default=None, help="simulated-scene cache (default STORAGE_DIR/sim_cache)"
    )
    parser.add_argument(
        "--room-evidence",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="metric only: the per-room evidence features (models.metric.room_evidence; default on, as shipped)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def _config(args: argparse.Namespace):
    if args.model == "metric":
        from models.train_metric import MetricTrainConfig as Config
    else:
        from models.train_segmenter import SegmenterTrainConfig as Config
    config = Config()
    for name in ("seed", "preset", "val_preset", "train_scenes", "val_scenes", "steps", "batch_size", "threads", "out"):
        value = getattr(args, name)
        if value is not None:
            setattr(config, name, value)
    from services.errors import InputError

    if getattr(args, "room_evidence", None) is not None:
        if args.model != "metric":
            raise InputError("--room-evidence applies to the metric network only")
        config.room_evidence = args.room_evidence
    if config.steps < 1 or config.train_scenes < 1 or config.val_scenes < 1 or config.batch_size < 1:
        raise InputError("steps, train-scenes, val-scenes and batch-size must be positive")
    return config


def plot_curve(history: dict, keys: list[tuple[str, str]], path: Path, title: str) -> None:
    """Validation curve: one line per (label, key into history['val'] items), against the step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for label, key in keys:
        series, _, field = key.partition(".")
        ax.plot(history["step"], [v[field] for v in history[series]], marker="o", label=label)
    train_key = "train_rmse" if "train_rmse" in history else "train_loss"
    ax.plot(history["step"], history[train_key], linestyle="--", label=train_key.replace("_", " "))
    ax.set_xlabel("step")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    import torch
    from tqdm import tqdm

    from models.scenes import simulated_scenes
    from services.settings import get_settings

    config = _config(args)
    torch.set_num_threads(config.threads)
    started = time.time()
    cache = args.cache or get_settings().storage_dir / "sim_cache"
    scenes_bar = tqdm(total=config.train_scenes + config.val_scenes, disable=args.no_progress, desc="simulate")
    tick = lambda done, total: scenes_bar.update(1)  # noqa: E731
    train = simulated_scenes(config.preset, config.train_scenes, seed=config.seed, cache_dir=cache, progress=tick)
    val = simulated_scenes(
        config.val_preset, config.val_scenes, seed=config.seed + VAL_SEED, cache_dir=cache, progress=tick
    )
    scenes_bar.close()
    bar = tqdm(total=config.steps, disable=args.no_progress, desc=f"train {args.model}")

    def progress(step: int, total: int, metrics: dict) -> None:
        bar.update(1)
        if metrics:
            bar.set_postfix({k: round(v, 3) for k, v in metrics.items() if isinstance(v, float)})

    if args.model == "metric":
        from models.train_metric import save_metric, train_metric

        network, history = train_metric(config, train, val, progress)
        save_metric(network, history, config.out)
        keys = [
            ("val RMSE", "val.rmse"),
            ("val Spearman", "val.spearman"),
            ("GT beats perturbed", "val.gt_beats_perturbed"),
        ]
    else:
        from models.train_segmenter import save_segmenter, train_segmenter

        network, history = train_segmenter(config, train, val, progress)
        mpp = float(sum(s.metres_per_pixel for s in train) / len(train))
        save_segmenter(network, history, config.out, mpp)
        keys = [
            ("recall (sim)", "val.recall"),
            ("precision (sim)", "val.precision"),
            ("recall (occupancy-like)", "val_occupancy.recall"),
        ]
    bar.close()
    history["total_seconds"] = time.time() - started
    curve = args.curve or CARDS / f"{args.model}_curve.png"
    plot_curve(history, keys, curve, f"{args.model}: held-out {config.val_preset} validation")
    curve.with_name(f"{args.model}_history.json").write_text(json.dumps(history, indent=1, default=str))
    print(
        json.dumps(
            {
                "weights": str(config.out),
                "curve": str(curve),
                "seconds": round(history["total_seconds"]),
                "final": history["final"],
            },
            indent=2,
            default=str,
        )
    )
    return 0
