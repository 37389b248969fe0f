"""``montescan serve``: the HTTP API, and (unless ``--api-only``) one worker in a child process."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("serve", help="run the HTTP API (and a worker, embedded)")
    parser.add_argument("--api-only", action="store_true", help="do not start a worker (workers run elsewhere)")
    parser.add_argument("--host", default=None, help="address to bind (default: MONTESCAN_HOST)")
    parser.add_argument("--port", type=int, default=None, help="port to bind (default: MONTESCAN_PORT)")
    parser.add_argument("--concurrency", type=int, default=1, help="jobs the embedded worker runs at once")
    parser.set_defaults(func=run)


def _die_with_parent() -> None:
    """In the worker child (Linux): receive SIGTERM when ``serve`` dies, so no worker is orphaned."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _start_worker(concurrency: int, env: dict[str, str]) -> subprocess.Popen[bytes]:
    command = [sys.executable, "-m", "cli.main", "worker", "--queues", "floorplan,layout"]
    argv = [*command, "--concurrency", str(concurrency), "--loglevel", "warning"]
    preexec = _die_with_parent if sys.platform.startswith("linux") else None
    return subprocess.Popen(argv, env=env, preexec_fn=preexec)  # preexec only calls prctl


def _stop(process: subprocess.Popen[bytes]) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from api.app import create_app
    from api.auth import is_loopback
    from services.settings import get_settings

    base = get_settings()
    settings = base.model_copy(
        update={
            "host": args.host or base.host,
            "port": args.port or base.port,
            "storage_dir": base.storage_dir.resolve(),
        }
    )
    settings.storage_dir.mkdir(parents=True, exist_ok=True)
    env = {
        **os.environ,
        "MONTESCAN_STORAGE_DIR": str(settings.storage_dir),
        "MONTESCAN_HOST": settings.host,
        "MONTESCAN_PORT": str(settings.port),
    }
    os.environ.update(env)
    get_settings.cache_clear()
    app = create_app(settings)
    worker = None if args.api_only else _start_worker(args.concurrency, env)
    url = f"http://{'127.0.0.1' if settings.host in ('0.0.0.0', '::') else settings.host}:{settings.port}"
    print(f"MonteScan API on {url}  (docs {url}/docs; storage {settings.storage_dir})", flush=True)
    print(f"database {settings.resolved_database_url()}; broker {settings.resolved_broker_url()}", flush=True)
    if app.state.anonymous_local:
        print("embedded mode: requests from localhost need no API key (keys still work)", flush=True)
    elif settings.embedded and not is_loopback(settings.host):
        print("embedded mode on a non-loopback address: API keys are required (montescan keys create)", flush=True)
    else:
        print("API keys are required (montescan keys create)", flush=True)
    if worker is not None:
        print(f"worker started (pid {worker.pid}, concurrency {args.concurrency})", flush=True)
    # uvicorn re-raises SIGTERM after its graceful shutdown; make that an exit that runs the finally below.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning")
    finally:
        if worker is not None:
            _stop(worker)
    return 0
