"""``montescan info``: versions, settings and the compute device."""

from __future__ import annotations

import argparse
import json


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("info", help="print versions, settings and the compute device")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from services.settings import get_settings

    settings = get_settings()
    print(
        json.dumps(
            {
                "torch": torch.__version__,
                "device": "cuda" if torch.cuda.is_available() else "cpu",
                "database_url": settings.resolved_database_url(),
                "broker_url": settings.resolved_broker_url(),
                "storage_dir": str(settings.storage_dir),
            },
            indent=2,
        )
    )
    return 0
