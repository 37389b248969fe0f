"""Service fixtures: backends (embedded SQLite + filesystem broker, or PostgreSQL + Redis), an API
server on a loopback port, worker processes that are always killed at the end, tiny scans."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import uvicorn

from services.io.ply import write_ply
from services.jobs.store import JobStore
from services.settings import Settings
from tests.conftest import ROOT

# End-to-end tests run the real MonteFloor pipeline once it exists; MONTESCAN_TEST_STANDIN_PIPELINE=1
# forces the test-only stand-in (tests/service/standin.py) while the pipeline is being repaired.
REAL_PIPELINE = (ROOT / "services" / "floorplan" / "pipeline.py").is_file() and not os.environ.get(
    "MONTESCAN_TEST_STANDIN_PIPELINE"
)
TERMINAL = {"succeeded", "failed", "canceled"}

# Quick knobs so heartbeats, sweeps and retries happen within a test's patience.
FAST = {
    "job_heartbeat_s": "0.5",
    "job_stale_after_s": "3",
    "progress_interval_s": "0.2",
    "webhook_retry_base_s": "0.3",
    "webhook_timeout_s": "3",
    "max_concurrent_jobs_per_key": "100",
}


def box_room_points(width: float = 4.0, depth: float = 3.0, height: float = 2.5, n: int = 12000, seed: int = 0):
    """(2N, 3) points of one box room: four walls (N), floor and ceiling (N/2 each), metres, z up."""
    rng = np.random.default_rng(seed)
    side = rng.integers(0, 4, n)
    t, z = rng.uniform(0, 1, n), rng.uniform(0, height, n)
    x = np.where(side < 2, t * width, np.where(side == 2, 0.0, width))
    y = np.where(side == 0, 0.0, np.where(side == 1, depth, t * depth))
    flat = [
        np.c_[rng.uniform(0, width, n // 2), rng.uniform(0, depth, n // 2), np.full(n // 2, h)] for h in (0, height)
    ]
    return np.vstack([np.c_[x, y, z], *flat])


@pytest.fixture
def tiny_scan(tmp_path: Path) -> Path:
    path = tmp_path / "room.ply"
    write_ply(path, box_room_points())
    return path


@dataclass
class Backend:
    """Where jobs live and travel: settings for in-process use, env for worker processes."""

    name: str
    values: dict[str, str]
    cleanups: list[Any] = field(default_factory=list)

    @property
    def env(self) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith("MONTESCAN_")}
        env.update({f"MONTESCAN_{k.upper()}": v for k, v in self.values.items()})
        env["PYTHONPATH"] = str(ROOT)
        return env

    def settings(self, **overrides: Any) -> Settings:
        return Settings(**{**self.values, **overrides})

    def store(self) -> JobStore:
        store = JobStore.from_url(self.settings().resolved_database_url())
        store.create_schema()
        return store


def embedded_backend(tmp_path: Path) -> Backend:
    storage = tmp_path / "storage"
    storage.mkdir()
    return Backend("embedded", {"storage_dir": str(storage), "embedded": "true", **FAST})


@pytest.fixture
def embedded(tmp_path: Path) -> Backend:
    return embedded_backend(tmp_path)


@pytest.fixture
def servers(tmp_path: Path, postgres_url: str, redis_url: str) -> Iterator[Backend]:
    """PostgreSQL (a private schema) + Redis (db 15, private key and queue prefix), cleaned up after."""
    import redis
    from sqlalchemy import create_engine, text

    tag = uuid.uuid4().hex[:10]
    schema = f"montescan_test_{tag}"
    admin = create_engine(postgres_url)
    with admin.begin() as conn:
        conn.execute(text(f'CREATE SCHEMA "{schema}"'))
    storage = tmp_path / "storage"
    storage.mkdir()
    sep = "&" if "?" in postgres_url else "?"
    backend = Backend(
        "servers",
        {
            "storage_dir": str(storage),
            "embedded": "false",
            "database_url": f"{postgres_url}{sep}options=-csearch_path%3D{schema}",
            "broker_url": redis_url,
            "queue_prefix": f"t{tag}.",
            **FAST,
        },
    )
    yield backend
    with admin.begin() as conn:
        conn.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
    admin.dispose()
    client = redis.Redis.from_url(redis_url)
    for key in client.scan_iter(f"t{tag}.*"):
        client.delete(key)


class ApiServer:
    """The app served by uvicorn on a free loopback port, in a thread of the test process."""

    def __init__(self, settings: Settings) -> None:
        from api.app import create_app

        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        settings = settings.model_copy(update={"host": "127.0.0.1", "port": port})
        self.app = create_app(settings)
        self.url = f"http://127.0.0.1:{port}"
        self.server = uvicorn.Server(uvicorn.Config(self.app, host="127.0.0.1", port=port, log_level="warning"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            if time.monotonic() > deadline:
                raise RuntimeError("API server did not start")
            time.sleep(0.05)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)


@pytest.fixture
def api_server() -> Iterator[Any]:
    started: list[ApiServer] = []

    def start(backend: Backend) -> ApiServer:
        server = ApiServer(backend.settings())
        started.append(server)
        return server

    yield start
    for server in started:
        server.stop()


class Workers:
    """Worker processes (own process groups) that the fixture always kills at the end."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.processes: list[subprocess.Popen[bytes]] = []

    def start(self, backend: Backend, concurrency: int = 1, standin: bool = False) -> subprocess.Popen[bytes]:
        module = "tests.service.standin" if standin or not REAL_PIPELINE else "cli.main"
        log = (self.log_dir / f"worker-{len(self.processes)}.log").open("wb")
        process = subprocess.Popen(
            [sys.executable, "-m", module, "worker", "--queues", "floorplan,layout", "--concurrency", str(concurrency)],
            env=backend.env,
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.processes.append(process)
        return process

    @staticmethod
    def kill(process: subprocess.Popen[bytes], sig: int = signal.SIGKILL) -> None:
        """Kill the worker and its pool children (the whole process group), as a dead machine would."""
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, sig)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=10)

    def logs(self) -> str:
        return "\n".join(p.read_text(errors="replace")[-3000:] for p in sorted(self.log_dir.glob("worker-*.log")))

    def stop_all(self) -> None:
        for process in self.processes:
            if process.poll() is None:
                self.kill(process, signal.SIGKILL)
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(process.pid, signal.SIGKILL)  # pool children that outlived their parent


@pytest.fixture
def workers(tmp_path: Path) -> Iterator[Workers]:
    log_dir = tmp_path / "worker-logs"
    log_dir.mkdir()
    pool = Workers(log_dir)
    yield pool
    pool.stop_all()


def wait_for(client: httpx.Client, job_id: str, timeout: float, until: set[str] = TERMINAL) -> dict[str, Any]:
    """Poll a job (honouring a short interval) until its status is in ``until``; returns the last body."""
    deadline = time.monotonic() + timeout
    body: dict[str, Any] = {}
    while time.monotonic() < deadline:
        response = client.get(f"/jobs/{job_id}")
        assert response.status_code == 200, response.text
        body = response.json()
        if body["status"] in until:
            return body
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} still {body.get('status')} after {timeout}s: {body}")


def submit(client: httpx.Client, scan: Path, **data: Any) -> httpx.Response:
    files = {"file": (scan.name, scan.read_bytes(), "application/octet-stream")}
    return client.post("/floorplan", files=files, data={k: str(v) for k, v in data.items()})
