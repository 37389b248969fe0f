"""Service benchmark: job throughput and status-poll latency under load, on loopback.

Starts ``montescan serve --api-only`` and ``--workers`` ``montescan worker`` processes over a temporary
embedded backend (SQLite + filesystem broker; or ``--database-url``/``--broker-url``), submits
``--jobs`` tiny box-room scans at once while ``--pollers`` threads poll job status, and reports
submission and poll latency (p50/p99) and jobs per second. Bounded: it stops after ``--timeout``.

    .venv/bin/python bench/service.py --jobs 20 --workers 2
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from services.io.ply import write_ply  # noqa: E402

RESULTS = ROOT / "bench" / "results"
TERMINAL = {"succeeded", "failed", "canceled"}


def box_room(path: Path, n: int = 4000, seed: int = 0) -> None:
    """A 4 m x 3 m x 2.5 m room: wall and floor points (metres, z up) as PLY."""
    rng = np.random.default_rng(seed)
    side, t, z = rng.integers(0, 4, n), rng.uniform(0, 1, n), rng.uniform(0, 2.5, n)
    x = np.where(side < 2, t * 4.0, np.where(side == 2, 0.0, 4.0))
    y = np.where(side == 0, 0.0, np.where(side == 1, 3.0, t * 3.0))
    floor = np.c_[rng.uniform(0, 4, n // 2), rng.uniform(0, 3, n // 2), np.zeros(n // 2)]
    write_ply(path, np.vstack([np.c_[x, y, z], floor]))


def percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
    array = np.asarray(values) * 1000
    return {
        "n": len(values),
        "p50_ms": round(float(np.percentile(array, 50)), 2),
        "p99_ms": round(float(np.percentile(array, 99)), 2),
        "max_ms": round(float(array.max()), 2),
    }


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def start(argv: list[str], env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", *argv], env=env, cwd=ROOT, stdout=log.open("wb"), stderr=subprocess.STDOUT,
        start_new_session=True,
    )  # fmt: skip


def stop(process: subprocess.Popen[bytes]) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(process.pid, sig)
            process.wait(timeout=10)
            return
        except ProcessLookupError:
            return
        except subprocess.TimeoutExpired:
            continue


def wait_done(client: httpx.Client, ids: list[str], deadline: float) -> dict[str, dict]:
    done: dict[str, dict] = {}
    while len(done) < len(ids) and time.monotonic() < deadline:
        for job_id in ids:
            if job_id not in done:
                body = client.get(f"/jobs/{job_id}").json()
                if body["status"] in TERMINAL:
                    done[job_id] = body
        time.sleep(0.2)
    return done


def run(args: argparse.Namespace) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="montescan-bench-"))
    env = {k: v for k, v in os.environ.items() if not k.startswith("MONTESCAN_")}
    env.update(
        MONTESCAN_STORAGE_DIR=str(tmp / "storage"),
        MONTESCAN_MAX_CONCURRENT_JOBS_PER_KEY=str(args.jobs + 10),
        PYTHONPATH=str(ROOT),
    )
    schema = None
    if args.database_url.startswith("postgresql"):  # a private schema, dropped at the end
        from sqlalchemy import create_engine, text

        schema = f"montescan_bench_{os.getpid()}"
        with create_engine(args.database_url).begin() as conn:
            conn.execute(text(f'CREATE SCHEMA "{schema}"'))
        sep = "&" if "?" in args.database_url else "?"
        env["MONTESCAN_DATABASE_URL"] = f"{args.database_url}{sep}options=-csearch_path%3D{schema}"
    elif args.database_url:
        env["MONTESCAN_DATABASE_URL"] = args.database_url
    if args.broker_url:
        env.update(MONTESCAN_BROKER_URL=args.broker_url, MONTESCAN_QUEUE_PREFIX=f"bench{os.getpid()}.")
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    scan = tmp / "room.ply"
    box_room(scan)
    worker_module = "tests.service.standin" if args.standin else "cli.main"
    processes = [start(["cli.main", "serve", "--api-only", "--port", str(port)], env, tmp / "api.log")]
    for i in range(args.workers):
        processes.append(start([worker_module, "worker", "--concurrency", "1"], env, tmp / f"worker-{i}.log"))
    stop_polling = threading.Event()
    poll_latency: list[float] = []
    try:
        deadline = time.monotonic() + args.timeout
        with httpx.Client(base_url=url, timeout=30) as client:
            while time.monotonic() < deadline:
                try:
                    if client.get("/healthz").status_code == 200:
                        break
                except httpx.HTTPError:
                    time.sleep(0.2)
            data = {"iterations": str(args.iterations), "seconds": "10", "method": args.method}

            def submit(_: int) -> tuple[float, str]:
                started = time.perf_counter()
                response = client.post("/floorplan", files={"file": ("room.ply", scan.read_bytes())}, data=data)
                response.raise_for_status()
                return time.perf_counter() - started, response.json()["id"]

            _, warm = submit(0)  # warm-up: workers import the pipeline before the clock starts
            warm_body = wait_done(client, [warm], deadline)
            ids: list[str] = [warm]

            def poll() -> None:
                while not stop_polling.is_set():
                    started = time.perf_counter()
                    client.get(f"/jobs/{random.choice(ids)}")
                    poll_latency.append(time.perf_counter() - started)

            pollers = [threading.Thread(target=poll, daemon=True) for _ in range(args.pollers)]
            for thread in pollers:
                thread.start()
            started = time.perf_counter()
            with ThreadPoolExecutor(8) as pool:
                submitted = list(pool.map(submit, range(args.jobs)))
            ids[:] = [job_id for _, job_id in submitted]
            done = wait_done(client, ids, deadline)
            elapsed = time.perf_counter() - started
            stop_polling.set()
            for thread in pollers:
                thread.join(timeout=5)
    finally:
        stop_polling.set()
        for process in processes:
            stop(process)
        if args.broker_url.startswith("redis"):
            import redis

            client = redis.Redis.from_url(args.broker_url)
            for key in client.scan_iter(f"{env['MONTESCAN_QUEUE_PREFIX']}*"):
                client.delete(key)
        if schema is not None:
            from sqlalchemy import create_engine, text

            with create_engine(args.database_url).begin() as conn:
                conn.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
    statuses = [b["status"] for b in done.values()]
    return {
        "backend": "postgres+redis" if args.broker_url else "embedded (sqlite + filesystem broker)",
        "pipeline": "stand-in (tests/service/standin.py)" if args.standin else "MonteFloor",
        "jobs": args.jobs,
        "workers": args.workers,
        "iterations": args.iterations,
        "method": args.method,
        "warmup_status": warm_body.get(warm, {}).get("status"),
        "succeeded": statuses.count("succeeded"),
        "unfinished": args.jobs - len(done),
        "elapsed_s": round(elapsed, 2),
        "jobs_per_s": round(statuses.count("succeeded") / elapsed, 3) if elapsed else None,
        "submit": percentiles([s for s, _ in submitted]),
        "status_poll": percentiles(poll_latency),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--pollers", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=5, help="MCTS iterations per job")
    parser.add_argument("--method", default="mcts", choices=["full", "mcts", "dp", "classical"])
    parser.add_argument("--timeout", type=float, default=300.0, help="stop after this many seconds")
    parser.add_argument("--database-url", default="")
    parser.add_argument("--broker-url", default="")
    parser.add_argument("--standin", action="store_true", help="the test stand-in pipeline: service overhead only")
    parser.add_argument("--out", type=Path, default=RESULTS / "service.json")
    args = parser.parse_args(argv)
    report = run(args)
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"MonteScan service: {report['backend']}, {report['pipeline']}")
    for column in ("jobs", "workers", "succeeded", "elapsed s", "jobs/s", "submit p50/p99 ms", "poll p50/p99 ms"):
        table.add_column(column, justify="right")
    table.add_row(
        str(report["jobs"]),
        str(report["workers"]),
        str(report["succeeded"]),
        str(report["elapsed_s"]),
        str(report["jobs_per_s"]),
        f"{report['submit']['p50_ms']} / {report['submit']['p99_ms']}",
        f"{report['status_poll']['p50_ms']} / {report['status_poll']['p99_ms']} (n={report['status_poll']['n']})",
    )
    Console().print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"wrote {args.out}")
    return 0 if report["succeeded"] == report["jobs"] else 1


if __name__ == "__main__":
    sys.exit(main())
