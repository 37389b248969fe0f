"""``montescan sim``: write a simulated dataset (PLY scans + GeoJSON ground truth + index.json)."""

from __future__ import annotations

import argparse
import json
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    from services.sim.presets import PRESETS

    parser = subparsers.add_parser(
        "sim",
        help="simulate indoor scans and their ground-truth floor plans",
        description="Write DIR/scene_XXXXX.ply, DIR/scene_XXXXX.geojson (metres) and DIR/index.json.",
    )
    parser.add_argument("--preset", default="s3d-like", choices=sorted(PRESETS), help="scene family")
    parser.add_argument("--count", type=int, default=10, help="number of scenes")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed (scene i depends on seed and i only)")
    parser.add_argument("--out", help="output folder (required unless --list)")
    parser.add_argument("--density", action="store_true", help="also write scene_XXXXX_density.npy (256 x 256)")
    parser.add_argument(
        "--z-bin", type=float, default=None, metavar="M", help="density maps count distinct height bins of M metres"
    )
    parser.add_argument("--workers", type=int, default=1, help="processes")
    parser.add_argument("--list", action="store_true", help="print the presets and exit")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from services.sim.dataset import write_dataset
    from services.sim.presets import PRESETS

    if args.list:
        for name, preset in PRESETS.items():
            print(f"{name:<14}{preset.description}")
        return 0
    if not args.out:
        from services.errors import InputError

        raise InputError("--out DIR is required")

    def progress(done: int, total: int) -> None:
        if sys.stderr.isatty() or done == total:
            print(f"\rscenes {done}/{total}", end="\n" if done == total else "", file=sys.stderr)

    index = write_dataset(
        args.preset,
        args.count,
        args.seed,
        args.out,
        density=args.density,
        z_bin_m=args.z_bin,
        workers=args.workers,
        progress=progress,
    )
    print(
        json.dumps(
            {
                "out": args.out,
                "preset": index["preset"],
                "count": index["count"],
                "seconds": index["seconds"],
                "summary": index["summary"],
            },
            indent=1,
        )
    )
    return 0
