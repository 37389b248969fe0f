"""The job life cycle in the store and the executor: leases, attempts, monotonic progress, cancellation."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from services.errors import Cancelled, InputError
from services.jobs import registry
from services.jobs.execute import execute_job
from services.jobs.registry import RunContext, RunOutput
from services.jobs.store import JobStore, NewJob
from tests.service.conftest import Backend
from tests.service.standin import run_standin


def new_job(store: JobStore, scan: Path, iterations: int = 5, **kwargs) -> str:
    owner = store.create_key("owner")[0].id
    new = NewJob(
        kind="floorplan",
        owner_id=owner,
        options={"iterations": iterations},
        input_path=str(scan),
        input_name=scan.name,
        input_sha256="0" * 64,
        input_bytes=scan.stat().st_size,
        **kwargs,
    )
    return store.create_job(new)[0].id


@pytest.fixture
def standin():
    registry.register("floorplan", run_standin)
    yield
    registry.unregister("floorplan")


def test_a_live_job_cannot_be_claimed_twice_and_a_lost_lease_cannot_finish(embedded: Backend, tiny_scan: Path) -> None:
    store = embedded.store()
    job_id = new_job(store, tiny_scan)
    first = store.claim(job_id, stale_after_s=30)
    assert first is not None and first.attempt == 1
    assert store.claim(job_id, stale_after_s=30) is None  # a duplicate message while the worker is alive
    time.sleep(0.05)
    second = store.claim(job_id, stale_after_s=0.01)  # the first worker went silent
    assert second is not None and second.attempt == 2
    assert not store.finish(job_id, first.lease, "succeeded")
    assert not store.report_progress(job_id, first.lease, "search", 50, "late")
    assert store.should_stop(job_id, first.lease) and not store.should_stop(job_id, second.lease)
    assert store.finish(job_id, second.lease, "succeeded")
    assert store.claim(job_id, stale_after_s=0) is None
    assert store.get_job(job_id).status == "succeeded"


def test_progress_never_goes_backwards(embedded: Backend, tiny_scan: Path) -> None:
    store = embedded.store()
    job_id = new_job(store, tiny_scan)
    claim = store.claim(job_id, 30)
    seen = []
    for percent in (10, 40, 25, 60, 5):
        store.report_progress(job_id, claim.lease, "search", percent, f"{percent}")
        seen.append(store.get_job(job_id).progress)
    assert seen == [10, 40, 40, 60, 60]


def test_execute_runs_the_registered_pipeline_and_stores_the_result(
    embedded: Backend, tiny_scan: Path, standin
) -> None:
    store, settings = embedded.store(), embedded.settings()
    job_id = new_job(store, tiny_scan, iterations=5)
    assert execute_job(store, settings, job_id) == "succeeded"
    job = store.get_job(job_id)
    assert job.progress == 100 and job.attempts == 1 and job.result_media_type == "application/geo+json"
    assert (settings.storage_dir / "jobs" / job_id / job.result_name).is_file()
    assert [a["name"] for a in job.artifacts] == ["preview.png"]
    assert execute_job(store, settings, job_id) is None  # a redelivered message does nothing


def test_input_errors_fail_the_job_with_a_problem(embedded: Backend, tiny_scan: Path) -> None:
    def broken(ctx: RunContext) -> RunOutput:
        raise InputError("the scan has no floor")

    registry.register("floorplan", broken)
    try:
        store, settings = embedded.store(), embedded.settings()
        job_id = new_job(store, tiny_scan)
        assert execute_job(store, settings, job_id) == "failed"
        job = store.get_job(job_id)
        assert job.error["status"] == 422 and "no floor" in job.error["detail"]
    finally:
        registry.unregister("floorplan")


def test_cancellation_flag_stops_a_running_job(embedded: Backend, tiny_scan: Path) -> None:
    store, settings = embedded.store(), embedded.settings(progress_interval_s=0.0)
    job_id = new_job(store, tiny_scan)
    owner = store.get_job(job_id).owner_id

    def cancel_midway(ctx: RunContext) -> RunOutput:
        ctx.progress("search", 0.3, "working")
        store.request_cancel(job_id, owner)
        for _ in range(100):
            if ctx.cancelled():
                raise Cancelled("stopped")
            time.sleep(0.01)
        raise AssertionError("the cancellation flag was never seen")

    registry.register("floorplan", cancel_midway)
    try:
        assert execute_job(store, settings, job_id) == "canceled"
        assert store.get_job(job_id).progress == 29  # kept where it stopped
    finally:
        registry.unregister("floorplan")


def test_a_job_that_keeps_killing_workers_fails_after_bounded_attempts(embedded: Backend, tiny_scan: Path) -> None:
    store, settings = embedded.store(), embedded.settings(job_max_attempts=3, job_stale_after_s=0.0)
    job_id = new_job(store, tiny_scan)
    for attempt in (1, 2, 3):
        claim = store.claim(job_id, 0.0)  # each worker "dies" right after claiming
        assert claim is not None and claim.attempt == attempt
        time.sleep(0.01)
    assert execute_job(store, settings, job_id) == "failed"
    job = store.get_job(job_id)
    assert job.attempts == 4 and job.error["title"] == "Worker lost" and "3 times" in job.error["detail"]


def test_unknown_kind_fails_cleanly(embedded: Backend, tiny_scan: Path) -> None:
    store, settings = embedded.store(), embedded.settings()
    owner = store.create_key("x")[0].id
    job = store.create_job(NewJob("layout", owner, {}, str(tiny_scan), tiny_scan.name, "0" * 64, 1))[0]
    assert execute_job(store, settings, job.id) == "failed"
    assert "no pipeline" in store.get_job(job.id).error["detail"]
