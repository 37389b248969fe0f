"""End to end over HTTP on loopback with real worker processes: embedded defaults (SQLite + filesystem
broker) and production shape (PostgreSQL + Redis); killed workers; cancellation; 50 concurrent jobs."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
from shapely.geometry import shape
from standardwebhooks.webhooks import Webhook

from tests.conftest import ROOT
from tests.service.conftest import REAL_PIPELINE, Backend, submit, wait_for
from tests.service.standin import completed_runs
from tests.service.test_webhooks import Receiver

QUICK = {"method": "mcts", "iterations": 5, "seconds": 60}  # MCTS on a tiny scan: few iterations, no time cut
QUICKEST = {"method": "classical"}  # the 50-job load test: the pipeline without search
SCAN_BOUNDS = (-0.5, -0.5, 4.5, 3.5)  # the box room of tiny_scan is 4 m x 3 m


def client_for(url: str, token: str | None) -> httpx.Client:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    return httpx.Client(base_url=url, headers=headers, timeout=30)


def check_plan(client: httpx.Client, job_id: str) -> None:
    result = client.get(f"/jobs/{job_id}/result")
    assert result.status_code == 200, result.text
    assert result.headers["content-type"].startswith("application/geo+json")
    plan = result.json()
    assert plan["type"] == "FeatureCollection" and plan["features"]
    rooms = [shape(feature["geometry"]) for feature in plan["features"]]
    for room in rooms:
        xmin, ymin, xmax, ymax = room.bounds
        assert xmin >= SCAN_BOUNDS[0] and ymin >= SCAN_BOUNDS[1] and xmax <= SCAN_BOUNDS[2] and ymax <= SCAN_BOUNDS[3]
    assert 8.0 < max(room.area for room in rooms) < 16.0  # the 4 m x 3 m room is found
    preview = client.get(f"/jobs/{job_id}/artifacts/preview.png")
    assert preview.status_code == 200 and preview.content.startswith(b"\x89PNG")


def submit_and_follow(client: httpx.Client, scan: Path, timeout: float = 120) -> dict:
    response = submit(client, scan, **(QUICK if REAL_PIPELINE else {"iterations": 20}))
    assert response.status_code == 202, response.text
    job_id = response.json()["id"]
    assert client.get(response.headers["location"]).json()["id"] == job_id
    progress = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        body = client.get(f"/jobs/{job_id}").json()
        progress.append(body["progress"])
        if body["status"] in ("succeeded", "failed", "canceled"):
            break
        time.sleep(0.1)
    assert progress == sorted(progress), f"progress went backwards: {progress}"
    return body


def run_end_to_end(backend: Backend, api_server, workers, scan: Path) -> None:
    store = backend.store()
    _, token = store.create_key("e2e")
    server = api_server(backend)
    workers.start(backend)
    with client_for(server.url, token) as client:
        body = submit_and_follow(client, scan)
        assert body["status"] == "succeeded", f"{body}\n{workers.logs()}"
        assert body["progress"] == 100 and body["attempts"] == 1 and body["finished_at"]
        check_plan(client, body["id"])
        listed = client.get("/jobs").json()["items"]
        assert [j["id"] for j in listed] == [body["id"]]


@pytest.mark.slow
def test_end_to_end_embedded_defaults(embedded: Backend, api_server, workers, tiny_scan: Path) -> None:
    assert embedded.settings().resolved_broker_url() == "filesystem://"
    assert embedded.settings().resolved_database_url().startswith("sqlite:///")
    run_end_to_end(embedded, api_server, workers, tiny_scan)


@pytest.mark.slow
def test_worker_delivers_signed_webhook(embedded: Backend, api_server, workers, tiny_scan: Path) -> None:
    receiver = Receiver(failures=1)
    try:
        store = embedded.store()
        key, token = store.create_key("hooks")
        server = api_server(embedded)
        workers.start(Backend(embedded.name, {**embedded.values, "public_url": server.url}), standin=True)
        with client_for(server.url, token) as client:
            response = submit(client, tiny_scan, iterations=5, callback_url=receiver.url)
            job_id = response.json()["id"]
            assert wait_for(client, job_id, 60)["status"] == "succeeded"
            deadline = time.monotonic() + 20
            while len(receiver.requests) < 2 and time.monotonic() < deadline:  # first attempt fails, then a retry
                time.sleep(0.1)
            log = client.get(f"/jobs/{job_id}/webhooks").json()["items"]
        assert len(receiver.requests) == 2, workers.logs()
        payload = Webhook(key.webhook_secret).verify(receiver.requests[-1]["body"], receiver.requests[-1]["headers"])
        assert payload["type"] == "job.succeeded" and payload["data"]["links"]["result"].startswith(server.url)
        assert log[0]["event"] == "job.succeeded" and [a["status_code"] for a in log[0]["attempts"]][:1] == [500]
    finally:
        receiver.close()


@pytest.mark.slow
@pytest.mark.postgres
@pytest.mark.redis
def test_end_to_end_postgres_and_redis(servers: Backend, api_server, workers, tiny_scan: Path) -> None:
    run_end_to_end(servers, api_server, workers, tiny_scan)


@pytest.mark.slow
@pytest.mark.skipif(not REAL_PIPELINE, reason="montescan serve runs the real pipeline, which is absent")
def test_serve_runs_api_and_worker_with_one_command(embedded: Backend, tiny_scan: Path, tmp_path: Path) -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    log = (tmp_path / "serve.log").open("w+b")
    process = subprocess.Popen(
        [sys.executable, "-m", "cli.main", "serve", "--port", str(port)],
        env=embedded.env,
        cwd=ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        with client_for(url, None) as client:  # embedded mode: no key needed from localhost
            body = submit_and_follow(client, tiny_scan)
            output = (tmp_path / "serve.log").read_text()
            assert body["status"] == "succeeded", f"{body}\n{output}"
            check_plan(client, body["id"])
        assert f"MonteScan API on {url}" in output
        assert "embedded mode: requests from localhost need no API key" in output
        worker_pid = int(re.search(r"worker started \(pid (\d+)", output).group(1))
        process.terminate()  # SIGTERM to serve alone: it must stop its worker before it exits
        assert process.wait(timeout=40) == 0
        with pytest.raises(ProcessLookupError):
            os.kill(worker_pid, 0)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)  # whatever is left of the group
        process.wait(timeout=10)


def kill_mid_job_then_recover(backend: Backend, api_server, workers, scan: Path) -> None:
    store = backend.store()
    _, token = store.create_key("kill")
    server = api_server(backend)
    first = workers.start(backend, standin=True)
    with client_for(server.url, token) as client:
        job_id = submit(client, scan, iterations=150).json()["id"]
        body = wait_for(client, job_id, 60, until={"running"})
        while body["progress"] < 20:
            body = client.get(f"/jobs/{job_id}").json()
            time.sleep(0.05)
        before = body["progress"]
        workers.kill(first)  # SIGKILL to the worker and its pool children, mid-search
        workers.start(backend, standin=True)
        body = wait_for(client, job_id, 60)
        assert body["status"] == "succeeded", f"{body}\n{workers.logs()}"
        assert body["attempts"] == 2 and body["progress"] == 100 and before < 100
        assert completed_runs(Path(backend.values["storage_dir"])).count(job_id) == 1  # completed once
        check_plan(client, job_id)


@pytest.mark.slow
def test_killed_worker_job_completes_once_embedded(embedded: Backend, api_server, workers, tiny_scan: Path) -> None:
    kill_mid_job_then_recover(embedded, api_server, workers, tiny_scan)


@pytest.mark.slow
@pytest.mark.postgres
@pytest.mark.redis
def test_killed_worker_job_completes_once_redis(servers: Backend, api_server, workers, tiny_scan: Path) -> None:
    kill_mid_job_then_recover(servers, api_server, workers, tiny_scan)


@pytest.mark.slow
def test_delete_cancels_a_running_job(embedded: Backend, api_server, workers, tiny_scan: Path) -> None:
    server = api_server(embedded)
    workers.start(embedded, standin=True)
    with client_for(server.url, None) as client:
        job_id = submit(client, tiny_scan, iterations=1000).json()["id"]
        wait_for(client, job_id, 60, until={"running"})
        response = client.delete(f"/jobs/{job_id}")
        assert response.status_code == 202 and response.json()["cancel_requested"]
        body = wait_for(client, job_id, 20)
        assert body["status"] == "canceled" and body["progress"] < 100
        assert client.get(f"/jobs/{job_id}/result").status_code == 409
    assert job_id not in completed_runs(Path(embedded.values["storage_dir"]))


@pytest.mark.slow
def test_fifty_concurrent_submissions_two_workers(embedded: Backend, api_server, workers, tiny_scan: Path) -> None:
    store = embedded.store()
    _, token = store.create_key("load")
    server = api_server(embedded)
    standin = not REAL_PIPELINE
    for _ in range(2):
        workers.start(embedded, standin=standin)
    with client_for(server.url, token) as client:
        with ThreadPoolExecutor(10) as pool:
            quick = QUICKEST if REAL_PIPELINE else {"iterations": 5}
            responses = list(pool.map(lambda _: submit(client, tiny_scan, **quick), range(50)))
        assert [r.status_code for r in responses] == [202] * 50
        ids = [r.json()["id"] for r in responses]
        assert len(set(ids)) == 50
        finished = [wait_for(client, job_id, 120) for job_id in ids]
        assert [b["status"] for b in finished] == ["succeeded"] * 50, workers.logs()
        assert all(b["attempts"] == 1 for b in finished)
        listed = [j["id"] for j in client.get("/jobs?limit=100").json()["items"]]
        assert sorted(listed) == sorted(ids)
        plans = {client.get(f"/jobs/{job_id}/result").text for job_id in ids}
        assert len(plans) == 1  # the same scan gives the same plan in every job: no cross-talk
        check_plan(client, ids[0])
    if standin:
        runs = completed_runs(Path(embedded.values["storage_dir"]))
        assert sorted(runs) == sorted(ids)  # each ran exactly once
