"""``montescan worker``: a Celery worker for floor-plan and layout jobs."""

from __future__ import annotations

import argparse
import os
import socket


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("worker", help="run a worker that executes queued jobs")
    parser.add_argument("--queues", default="floorplan,layout", help="comma-separated job kinds to serve")
    parser.add_argument("--concurrency", type=int, default=1, help="jobs run at once (processes)")
    parser.add_argument("--loglevel", default="info", help="Celery log level")
    parser.set_defaults(func=run)


def worker_argv(queues: str, concurrency: int, loglevel: str) -> list[str]:
    """Celery worker arguments for the given job kinds (queue names get the configured prefix)."""
    from services.settings import get_settings
    from workers.app import KINDS, queue_name

    settings = get_settings()
    kinds = [k.strip() for k in queues.split(",") if k.strip()]
    unknown = sorted(set(kinds) - set(KINDS))
    if unknown or not kinds:
        from services.errors import InputError

        raise InputError(f"unknown queues {', '.join(unknown) or '(none)'}; known: {', '.join(KINDS)}")
    if concurrency < 1:
        from services.errors import InputError

        raise InputError("--concurrency must be at least 1")
    return [
        "worker",
        "--queues",
        ",".join(queue_name(settings, k) for k in kinds),
        "--concurrency",
        str(concurrency),
        "--pool",
        "prefork",
        "--loglevel",
        loglevel,
        "--hostname",
        f"montescan-{os.getpid()}@{socket.gethostname()}",
        "--without-gossip",
        "--without-mingle",
    ]


def run(args: argparse.Namespace) -> int:
    argv = worker_argv(args.queues, args.concurrency, args.loglevel)
    from workers.app import app

    app.conf.worker_concurrency = args.concurrency

    app.worker_main(argv)
    return 0
