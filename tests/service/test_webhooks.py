"""Webhooks: Standard Webhooks signatures checked by a local receiver, retries, the SSRF guard."""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest
from standardwebhooks.webhooks import Webhook

from services.errors import InputError
from services.jobs import registry, webhooks
from services.jobs.execute import execute_job
from services.jobs.store import NewJob
from tests.service.conftest import Backend
from tests.service.standin import run_standin


class Receiver:
    """A webhook receiver on loopback that fails its first ``failures`` requests with ``fail_status``."""

    def __init__(self, failures: int = 0, fail_status: int = 500, redirect_to: str | None = None) -> None:
        self.requests: list[dict[str, Any]] = []
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802 - http.server naming
                body = self.rfile.read(int(self.headers["content-length"]))
                receiver.requests.append({"headers": dict(self.headers), "body": body, "at": time.monotonic()})
                if redirect_to:
                    self.send_response(302)
                    self.send_header("Location", redirect_to)
                elif len(receiver.requests) <= failures:
                    self.send_response(fail_status)
                else:
                    self.send_response(204)
                self.end_headers()

            def log_message(self, *args: Any) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/hooks/montescan"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def receivers():
    made: list[Receiver] = []

    def make(**kwargs: Any) -> Receiver:
        made.append(Receiver(**kwargs))
        return made[-1]

    yield make
    for receiver in made:
        receiver.close()


@pytest.fixture(autouse=True)
def standin():
    registry.register("floorplan", run_standin)
    yield
    registry.unregister("floorplan")


def run_job_with_callback(backend: Backend, scan: Path, url: str, events: list[str]) -> tuple[Any, str, str]:
    store, settings = backend.store(), backend.settings()
    key, _ = store.create_key("hooks")
    job, _ = store.create_job(
        NewJob("floorplan", key.id, {"iterations": 3}, str(scan), scan.name, "0" * 64, 1, None, url, events)
    )
    assert execute_job(store, settings, job.id) == "succeeded"
    return store, job.id, key.webhook_secret


def deliver_until_settled(store, settings, job_id: str, timeout: float = 15) -> list[dict[str, Any]]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        webhooks.deliver_due(store, settings)
        log = webhooks.delivery_log(store, job_id)
        if log and all(d["state"] != "pending" for d in log):
            return log
        time.sleep(0.05)
    raise AssertionError(f"deliveries still pending: {webhooks.delivery_log(store, job_id)}")


def test_receiver_verifies_signed_thin_events(embedded: Backend, tiny_scan: Path, receivers) -> None:
    receiver = receivers()
    store, job_id, secret = run_job_with_callback(embedded, tiny_scan, receiver.url, ["job.succeeded", "job.progress"])
    log = deliver_until_settled(store, embedded.settings(), job_id)
    assert {d["state"] for d in log} == {"delivered"}
    events = []
    for request in receiver.requests:
        payload = Webhook(secret).verify(request["body"], request["headers"])  # raises on a bad signature
        assert request["headers"]["webhook-signature"].startswith("v1,")
        events.append(payload["type"])
        assert payload["data"]["id"] == job_id and payload["data"]["links"]["self"].endswith(f"/jobs/{job_id}")
        assert len(request["body"]) < 2000  # thin: links, not the plan
    assert events[-1] == "job.succeeded" and "job.progress" in events
    succeeded = json.loads(receiver.requests[-1]["body"])
    assert succeeded["data"]["links"]["result"].endswith(f"/jobs/{job_id}/result")
    with pytest.raises(Exception, match="signature"):
        Webhook("whsec_" + "A" * 32).verify(receiver.requests[-1]["body"], receiver.requests[-1]["headers"])


def test_failing_receiver_gets_retries_with_backoff(embedded: Backend, tiny_scan: Path, receivers) -> None:
    receiver = receivers(failures=2)
    store, job_id, secret = run_job_with_callback(embedded, tiny_scan, receiver.url, ["job.succeeded"])
    log = deliver_until_settled(store, embedded.settings(), job_id)
    assert len(log) == 1 and log[0]["state"] == "delivered"
    assert [a["status_code"] for a in log[0]["attempts"]] == [500, 500, 204]
    ids = {r["headers"]["webhook-id"] for r in receiver.requests}
    assert ids == {log[0]["id"]}  # the same message id on every retry
    gaps = [b["at"] - a["at"] for a, b in zip(receiver.requests, receiver.requests[1:], strict=False)]
    base = embedded.settings().webhook_retry_base_s
    assert gaps[0] >= base / 2 * 0.9 and gaps[1] >= base * 0.9  # exponential backoff (with full jitter)
    for request in receiver.requests:
        Webhook(secret).verify(request["body"], request["headers"])


def test_retries_stop_after_the_attempt_limit(embedded: Backend, tiny_scan: Path, receivers) -> None:
    receiver = receivers(failures=100, fail_status=503)
    backend = Backend(embedded.name, {**embedded.values, "webhook_max_attempts": "3", "webhook_retry_base_s": "0.05"})
    store, job_id, _ = run_job_with_callback(backend, tiny_scan, receiver.url, ["job.succeeded"])
    log = deliver_until_settled(store, backend.settings(), job_id)
    assert log[0]["state"] == "failed" and len(log[0]["attempts"]) == 3 == len(receiver.requests)


def test_redirects_are_not_followed(embedded: Backend, tiny_scan: Path, receivers) -> None:
    target = receivers()
    receiver = receivers(redirect_to=target.url)
    backend = Backend(embedded.name, {**embedded.values, "webhook_max_attempts": "1"})
    store, job_id, _ = run_job_with_callback(backend, tiny_scan, receiver.url, ["job.succeeded"])
    log = deliver_until_settled(store, backend.settings(), job_id)
    assert log[0]["attempts"][0]["status_code"] == 302 and log[0]["state"] == "failed"
    assert target.requests == []


@pytest.mark.parametrize(
    ("url", "embedded_mode", "needle"),
    [
        ("http://169.254.169.254/latest/meta-data", True, "non-public"),
        ("https://10.0.0.8/hook", False, "non-public"),
        ("https://[::1]/hook", False, "non-public"),
        ("http://example.com/hook", False, "https"),
        ("https://user:pw@example.com/hook", False, "credentials"),
        ("gopher://127.0.0.1/", True, "http(s)"),
        ("https://does-not-exist.invalid/hook", False, "resolve"),
    ],
)
def test_ssrf_guard_refuses(url: str, embedded_mode: bool, needle: str) -> None:
    with pytest.raises(InputError, match=None) as info:
        webhooks.check_callback_url(url, embedded_mode)
    assert needle in str(info.value)


def test_loopback_http_is_allowed_only_in_embedded_mode() -> None:
    assert webhooks.check_callback_url("http://127.0.0.1:8123/x", embedded=True) == ["127.0.0.1"]
    with pytest.raises(InputError):
        webhooks.check_callback_url("http://127.0.0.1:8123/x", embedded=False)
