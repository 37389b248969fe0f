"""The HTTP API in-process (no worker): auth isolation, idempotency, limits, malformed input, errors."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import yaml

from api.app import create_app
from api.openapi import render
from services.io.ply import write_ply
from tests.conftest import ROOT
from tests.service.conftest import Backend

PROBLEM = "application/problem+json"


class Api:
    """An app over an embedded backend, its published jobs, and clients for two keys and none."""

    def __init__(self, backend: Backend, **overrides: Any) -> None:
        self.backend = backend
        self.published: list[tuple[str, str]] = []
        self.store = backend.store()
        self.app = create_app(backend.settings(**overrides), self.store, lambda j, k: self.published.append((j, k)))
        _, self.token_a = self.store.create_key("a")
        _, self.token_b = self.store.create_key("b")

    def client(self, token: str | None = None, host: str = "127.0.0.1") -> httpx.Client:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        transport = httpx.ASGITransport(app=self.app, client=(host, 40000))
        return httpx.Client(transport=transport, base_url="http://test", headers=headers)


def _async_client(api: Api, token: str | None = None, host: str = "127.0.0.1") -> httpx.AsyncClient:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    transport = httpx.ASGITransport(app=api.app, client=(host, 40000))
    return httpx.AsyncClient(transport=transport, base_url="http://test", headers=headers)


def call(api: Api, method: str, url: str, token: str | None = None, host: str = "127.0.0.1", **kwargs: Any):
    import asyncio

    async def go() -> httpx.Response:
        async with _async_client(api, token, host) as client:
            return await client.request(method, url, **kwargs)

    return asyncio.run(go())


def ply_bytes(tmp_path: Path, n: int = 200) -> bytes:
    path = tmp_path / f"scan{n}.ply"
    write_ply(path, np.random.default_rng(n).uniform(0, 4, (n, 3)))
    return path.read_bytes()


def post_scan(api: Api, token: str | None, body: bytes, name: str = "scan.ply", headers=None, **data: Any):
    files = {"file": (name, body, "application/octet-stream")}
    return call(
        api, "POST", "/floorplan", token, files=files, data={k: str(v) for k, v in data.items()}, headers=headers or {}
    )


@pytest.fixture
def api(embedded: Backend) -> Api:
    return Api(embedded)


def assert_problem(response: httpx.Response, status: int) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body = response.json()
    assert body["status"] == status and body["title"]
    return body


def test_submit_answers_202_with_location_and_queues_the_job(api: Api, tmp_path: Path) -> None:
    response = post_scan(api, api.token_a, ply_bytes(tmp_path), iterations=7, units="cm")
    assert response.status_code == 202
    job = response.json()
    assert response.headers["location"].endswith(f"/jobs/{job['id']}")
    assert int(response.headers["retry-after"]) > 0
    assert job["status"] == "queued" and job["progress"] == 0
    assert job["options"]["iterations"] == 7 and job["options"]["units"] == "cm"
    assert api.published == [(job["id"], "floorplan")]
    stored = Path(api.store.get_job(job["id"]).input_path)
    assert stored.read_bytes() == ply_bytes(tmp_path)
    polled = call(api, "GET", f"/jobs/{job['id']}", api.token_a)
    assert polled.status_code == 200 and polled.headers["retry-after"]
    assert polled.json()["id"] == job["id"]


def test_keys_see_only_their_own_jobs(embedded: Backend, tmp_path: Path) -> None:
    api = Api(embedded, embedded=False)
    job_id = post_scan(api, api.token_a, ply_bytes(tmp_path)).json()["id"]
    for method, url in [
        ("GET", f"/jobs/{job_id}"),
        ("GET", f"/jobs/{job_id}/result"),
        ("DELETE", f"/jobs/{job_id}"),
        ("GET", f"/jobs/{job_id}/artifacts/preview.png"),
        ("GET", f"/jobs/{job_id}/webhooks"),
    ]:
        body = assert_problem(call(api, method, url, api.token_b), 404)
        assert job_id in body["detail"] or "no" in body["detail"]
        assert_problem(call(api, method, url, None), 401)
        assert_problem(call(api, method, url, "msk_nope_nope"), 401)
    assert call(api, "GET", "/jobs", api.token_b).json()["items"] == []
    assert [j["id"] for j in call(api, "GET", "/jobs", api.token_a).json()["items"]] == [job_id]
    assert_problem(post_scan(api, None, ply_bytes(tmp_path)), 401)


def test_revoked_key_is_refused(api: Api) -> None:
    key, token = api.store.create_key("temp")
    assert call(api, "GET", "/jobs", token).status_code == 200
    assert api.store.revoke_key(key.id)
    assert_problem(call(api, "GET", "/jobs", token), 401)


def test_embedded_mode_allows_no_key_from_localhost_only(api: Api, tmp_path: Path) -> None:
    assert call(api, "GET", "/jobs").status_code == 200
    assert_problem(call(api, "GET", "/jobs", host="203.0.113.9"), 401)
    local = post_scan(api, None, ply_bytes(tmp_path)).json()["id"]
    assert_problem(call(api, "GET", f"/jobs/{local}", api.token_a), 404)


def test_idempotency_key_replays_and_conflicts(api: Api, tmp_path: Path) -> None:
    body = ply_bytes(tmp_path)
    first = post_scan(api, api.token_a, body, headers={"Idempotency-Key": '"k-1"'}, iterations=5)
    again = post_scan(api, api.token_a, body, headers={"Idempotency-Key": "k-1"}, iterations=5)
    assert first.status_code == again.status_code == 202
    assert first.json()["id"] == again.json()["id"]
    assert again.headers["idempotent-replayed"] == "true"
    assert len(api.published) == 1
    other = post_scan(api, api.token_b, body, headers={"Idempotency-Key": "k-1"}, iterations=5)
    assert other.json()["id"] != first.json()["id"]  # keys are scoped per API key
    changed = post_scan(api, api.token_a, body, headers={"Idempotency-Key": "k-1"}, iterations=6)
    assert "different request" in assert_problem(changed, 422)["detail"]
    changed_file = post_scan(
        api, api.token_a, ply_bytes(tmp_path, 300), headers={"Idempotency-Key": "k-1"}, iterations=5
    )
    assert_problem(changed_file, 422)
    assert_problem(post_scan(api, api.token_a, body, headers={"Idempotency-Key": "bad key"}), 400)
    jobs_dir = Path(api.backend.values["storage_dir"]) / "jobs"
    assert len(list(jobs_dir.iterdir())) == 2  # replays and refusals leave no upload behind


def test_oversized_upload_is_413_and_leaves_nothing(embedded: Backend, tmp_path: Path) -> None:
    api = Api(embedded, max_upload_bytes=2000)
    body = assert_problem(post_scan(api, api.token_a, ply_bytes(tmp_path, 2000)), 413)
    assert "limit" in body["detail"]
    jobs_dir = Path(embedded.values["storage_dir"]) / "jobs"
    assert not jobs_dir.exists() or not any(jobs_dir.iterdir())
    assert api.published == []


def test_streamed_upload_over_the_file_limit_is_413(embedded: Backend, tmp_path: Path) -> None:
    api = Api(embedded, max_upload_bytes=3000)  # the body limit has headroom; the file check catches it
    body = assert_problem(post_scan(api, api.token_a, ply_bytes(tmp_path, 250)), 413)
    assert "3000 bytes" in body["detail"]


def test_point_and_pixel_limits_are_413(embedded: Backend, tmp_path: Path) -> None:
    api = Api(embedded, max_points=100, max_raster_pixels=1000)
    assert "points" in assert_problem(post_scan(api, api.token_a, ply_bytes(tmp_path, 150)), 413)["detail"]
    from PIL import Image

    image = tmp_path / "map.png"
    Image.new("L", (50, 50)).save(image)
    assert "pixels" in assert_problem(post_scan(api, api.token_a, image.read_bytes(), "map.png"), 413)["detail"]


def test_per_key_concurrent_jobs_limit_is_429(embedded: Backend, tmp_path: Path) -> None:
    api = Api(embedded, max_concurrent_jobs_per_key=2)
    for _ in range(2):
        assert post_scan(api, api.token_a, ply_bytes(tmp_path)).status_code == 202
    refused = post_scan(api, api.token_a, ply_bytes(tmp_path))
    assert "unfinished jobs" in assert_problem(refused, 429)["detail"]
    assert refused.headers["retry-after"]
    assert post_scan(api, api.token_b, ply_bytes(tmp_path)).status_code == 202


@pytest.mark.parametrize(
    ("name", "content", "needle"),
    [
        ("scan.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 5\n", "end_header"),
        ("scan.ply", b"", "empty"),
        ("scan.las", b"\x00\x01\x02garbage" * 50, "unrecognised"),
        ("notes.txt", b"hello world, this is not a scan\n", "unrecognised"),
        ("map.png", b"\x89PNG\r\n\x1a\n" + b"\x00" * 40, "image"),
    ],
)
def test_malformed_files_are_422_with_a_reason(api: Api, name: str, content: bytes, needle: str) -> None:
    body = assert_problem(post_scan(api, api.token_a, content, name), 422)
    assert needle in body["detail"].lower() or needle in body["detail"]
    assert api.published == []


def test_validation_errors_point_at_the_field(api: Api, tmp_path: Path) -> None:
    body = assert_problem(post_scan(api, api.token_a, ply_bytes(tmp_path), iterations=0, units="furlong"), 422)
    pointers = {e["pointer"] for e in body["errors"]}
    assert {"#/iterations", "#/units"} <= pointers
    missing = assert_problem(call(api, "POST", "/floorplan", api.token_a, data={"iterations": "3"}), 422)
    assert "#/file" in {e["pointer"] for e in missing["errors"]}


def test_callback_urls_are_checked(embedded: Backend, tmp_path: Path) -> None:
    api = Api(embedded)
    refused = post_scan(api, api.token_a, ply_bytes(tmp_path), callback_url="http://10.1.2.3/hook")
    assert "non-public" in assert_problem(refused, 422)["detail"]
    assert_problem(post_scan(api, api.token_a, ply_bytes(tmp_path), callback_url="ftp://x/y"), 422)
    assert_problem(post_scan(api, api.token_a, ply_bytes(tmp_path), callback_events="job.exploded"), 422)
    ok = post_scan(api, api.token_a, ply_bytes(tmp_path), callback_url="http://127.0.0.1:9/hook")
    assert ok.status_code == 202 and ok.json()["callback_url"] == "http://127.0.0.1:9/hook"
    production = Api(embedded, embedded=False)
    refused = post_scan(production, production.token_a, ply_bytes(tmp_path), callback_url="http://127.0.0.1:9/hook")
    assert "https" in assert_problem(refused, 422)["detail"]
    refused = post_scan(production, production.token_a, ply_bytes(tmp_path), callback_url="https://127.0.0.1/hook")
    assert "non-public" in assert_problem(refused, 422)["detail"]


def test_jobs_are_paginated_newest_first_without_gaps(api: Api, tmp_path: Path) -> None:
    ids = [post_scan(api, api.token_a, ply_bytes(tmp_path)).json()["id"] for _ in range(5)]
    seen, url = [], "/jobs?limit=2"
    while url:
        page = call(api, "GET", url, api.token_a)
        assert page.status_code == 200
        body = page.json()
        assert len(body["items"]) <= 2
        seen += [j["id"] for j in body["items"]]
        url = body["next"]
        if url:
            assert 'rel="next"' in page.headers["link"]
    assert seen == ids[::-1]
    assert_problem(call(api, "GET", "/jobs?cursor=not-a-cursor", api.token_a), 400)


def test_cancel_queued_job_and_result_conflicts(api: Api, tmp_path: Path) -> None:
    job_id = post_scan(api, api.token_a, ply_bytes(tmp_path)).json()["id"]
    result = call(api, "GET", f"/jobs/{job_id}/result", api.token_a)
    assert "queued" in assert_problem(result, 409)["detail"] and result.headers["retry-after"]
    canceled = call(api, "DELETE", f"/jobs/{job_id}", api.token_a)
    assert canceled.status_code == 200 and canceled.json()["status"] == "canceled"
    assert "retry-after" not in call(api, "GET", f"/jobs/{job_id}", api.token_a).headers
    assert_problem(call(api, "DELETE", f"/jobs/{job_id}", api.token_a), 409)
    assert_problem(call(api, "GET", f"/jobs/{job_id}/result?format=dxf", api.token_a), 400)


def test_layout_validates_then_answers_501(api: Api, tmp_path: Path) -> None:
    from PIL import Image

    image, depth = tmp_path / "rgb.png", tmp_path / "depth.png"
    Image.new("RGB", (32, 24)).save(image)
    Image.new("I;16", (32, 24)).save(depth)
    files = {"image": ("rgb.png", image.read_bytes()), "depth": ("depth.png", depth.read_bytes())}
    good = call(
        api, "POST", "/layout", api.token_a, files=files, data={"intrinsics": '{"fx":30,"fy":30,"cx":16,"cy":12}'}
    )
    assert "not available" in assert_problem(good, 501)["detail"]
    bad = call(api, "POST", "/layout", api.token_a, files=files, data={"intrinsics": "[[1,2],[3]]"})
    assert "3x3" in assert_problem(bad, 422)["detail"]
    junk = call(api, "POST", "/layout", api.token_a, files={"image": ("x.png", b"not an image")})
    assert "not a readable image" in assert_problem(junk, 422)["detail"]
    Image.new("I;16", (10, 10)).save(depth)
    files["depth"] = ("depth.png", depth.read_bytes())
    assert "same size" in assert_problem(call(api, "POST", "/layout", api.token_a, files=files), 422)["detail"]
    assert_problem(call(api, "POST", "/layout", None, host="198.51.100.1", files=files), 401)
    assert api.published == []


def test_unknown_routes_and_methods_are_problems(api: Api) -> None:
    assert_problem(call(api, "GET", "/nowhere", api.token_a), 404)
    assert_problem(call(api, "PUT", "/jobs", api.token_a), 405)
    assert call(api, "GET", "/healthz").json() == {"status": "ok", "database": "ok", "embedded": True}


def test_openapi_yaml_matches_the_app() -> None:
    committed = ROOT / "openapi.yaml"
    assert committed.is_file(), "run: python -m api.openapi"
    assert yaml.safe_load(committed.read_text()) == yaml.safe_load(render()), "run: python -m api.openapi"
    spec = json.loads(json.dumps(yaml.safe_load(committed.read_text())))
    assert spec["openapi"].startswith("3.1")
    assert {"/floorplan", "/layout", "/jobs", "/jobs/{job_id}", "/jobs/{job_id}/result", "/healthz"} <= set(
        spec["paths"]
    )
    assert {"job.succeeded", "job.failed", "job.canceled"} <= set(spec["webhooks"])


def test_keys_command_creates_lists_and_revokes(embedded: Backend) -> None:
    def keys(*argv: str) -> str:
        out = subprocess.run([sys.executable, "-m", "cli.main", "keys", *argv], env=embedded.env, cwd=ROOT,
                             capture_output=True, text=True, timeout=60)  # fmt: skip
        assert out.returncode == 0, out.stderr
        return out.stdout

    created = keys("create", "--name", "ci robot")
    token = re.search(r"api key:\s+(msk_\S+)", created).group(1)
    key_id = re.search(r"key id:\s+(\S+)", created).group(1)
    assert "whsec_" in created
    store = embedded.store()
    assert store.authenticate(token).id == key_id
    assert token.split("_", 2)[2] not in (
        Path(embedded.values["storage_dir"]) / "montescan.sqlite3"
    ).read_bytes().decode("latin-1")  # only a hash is stored
    assert "ci robot" in keys("list")
    keys("revoke", key_id)
    assert store.authenticate(token) is None


def test_celery_app_is_configured_for_reliability(embedded: Backend) -> None:
    from workers.app import make_celery, queue_name

    settings = embedded.settings(job_time_limit_s=600, broker_url="redis://127.0.0.1:6379/15", queue_prefix="p.")
    conf = make_celery(settings).conf
    assert conf.task_acks_late and conf.task_reject_on_worker_lost and conf.worker_prefetch_multiplier == 1
    assert conf.task_soft_time_limit < conf.task_time_limit == 600
    assert conf.broker_transport_options["visibility_timeout"] > conf.task_time_limit
    assert {q.name for q in conf.task_queues} == {"p.floorplan", "p.layout"}
    assert queue_name(settings, "layout") == "p.layout"
    assert conf.task_ignore_result  # job state lives in the database


def test_worker_processes_share_the_cores_out(embedded: Backend, monkeypatch) -> None:
    from workers.app import torch_threads

    monkeypatch.setattr("os.cpu_count", lambda: 8)
    assert torch_threads(embedded.settings(), 2) == 4
    assert torch_threads(embedded.settings(), 16) == 1
    assert torch_threads(embedded.settings(torch_threads=3), 2) == 3


def test_filesystem_broker_keeps_every_folder_in_the_storage_dir(embedded: Backend) -> None:
    from workers.app import broker_options

    settings = embedded.settings(broker_url="")
    storage = settings.storage_dir.resolve()
    folders = {k: v for k, v in broker_options(settings).items() if k.endswith("folder") or k.startswith("data_folder")}
    assert {"data_folder_in", "data_folder_out", "processed_folder", "control_folder"} <= set(folders)
    assert all(str(v).startswith(str(storage)) for v in folders.values())


def test_request_bodies_over_the_limit_are_413_problems(embedded: Backend) -> None:
    api = Api(embedded, max_upload_bytes=1000)  # body limit: the upload limit plus 1 MiB of form overhead
    declared = post_scan(api, api.token_a, b"ply\n" + b"x" * (3 << 20))
    assert "larger than the limit" in assert_problem(declared, 413)["detail"]

    async def chunks():  # no Content-Length: the limit applies while the body streams in
        yield b'--b\r\nContent-Disposition: form-data; name="file"; filename="a.ply"\r\n\r\nply\n'
        for _ in range(30):
            yield b"y" * 100_000
        yield b"\r\n--b--\r\n"

    streamed = call(api, "POST", "/floorplan", api.token_a, content=chunks(),
                    headers={"content-type": "multipart/form-data; boundary=b"})  # fmt: skip
    assert "larger than the limit" in assert_problem(streamed, 413)["detail"]
    assert api.published == []
