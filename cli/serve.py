"""``montescan serve``: the HTTP API, and (unless ``--api-only``) one worker in a child process."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("serve", help="run the HTTP API (and a worker, embedded)")
    parser.add_argument("--api-only", action="store_true", help="do not start a worker (workers run elsewhere)")
    parser.add_argument("--host", default=None, help="address to bind (default: MONTESCAN_HOST)")
    parser.add_argument("--port", type=int, default=None, help="port to bind (default: MONTESCAN_PORT)")
    parser.add_argument("--concurrency", type=int, default=1, help="jobs the embedded worker runs at once")
    parser.add_argument(
        "--demo", action="store_true", help="once up, submit a simulated scan through the API and report its job"
    )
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


def _submit_demo(url: str, storage_dir: Path) -> None:
    """Simulate one s3d-like scan, POST it to ``url``/floorplan, and print the job until it ends."""
    import httpx

    from services.io.ply import write_ply
    from services.sim.scene import generate_scene

    demo = storage_dir / "demo" / "scene_s3d-like_0.ply"
    if not demo.exists():
        scene = generate_scene("s3d-like", 0, 0)
        demo.parent.mkdir(parents=True, exist_ok=True)
        write_ply(demo, scene.points, scene.colors)
    with httpx.Client(base_url=url, timeout=30) as client:
        for _ in range(120):
            try:
                if client.get("/healthz").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            time.sleep(0.5)
        with demo.open("rb") as handle:
            answer = client.post("/floorplan", files={"file": (demo.name, handle)}, headers={"Idempotency-Key": "demo"})
        if answer.status_code != 202:
            print(f"demo: submission answered {answer.status_code}: {answer.text}", flush=True)
            return
        job_url = str(httpx.URL(url).join(answer.headers["Location"]))
        print(f"demo: submitted {demo.name}; job {job_url}", flush=True)
        last = ""
        while True:
            job = client.get(job_url).json()
            line = f"demo: {job['status']} {job.get('stage') or ''} {job.get('progress', 0)}%"
            if line != last:
                print(line, flush=True)
                last = line
            if job["status"] in ("succeeded", "failed", "canceled"):
                break
            time.sleep(1.0)
        if job["status"] == "succeeded":
            print(f"demo: floor plan {job_url}/result  preview {job_url}/artifacts/preview.png", flush=True)
        else:
            print(f"demo: job ended {job['status']}: {job.get('message') or job.get('error')}", flush=True)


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
    if args.demo:
        threading.Thread(target=_submit_demo, args=(url, settings.storage_dir), daemon=True).start()
    # uvicorn re-raises SIGTERM after its graceful shutdown; make that an exit that runs the finally below.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning")
    finally:
        if worker is not None:
            _stop(worker)
    return 0
