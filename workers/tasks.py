"""Celery tasks: thin wrappers over ``services.jobs.execute``."""

from __future__ import annotations

import os

from services.jobs.execute import execute_job
from services.jobs.store import JobStore
from workers.app import TASK, app

_stores: dict[int, JobStore] = {}


def _store() -> JobStore:
    """One store per process (engines are not shared across the prefork boundary)."""
    pid = os.getpid()
    if pid not in _stores:
        store = JobStore.from_url(app.montescan_settings.resolved_database_url())  # type: ignore[attr-defined]
        store.create_schema()
        _stores[pid] = store
    return _stores[pid]


@app.task(name=TASK, acks_late=True, reject_on_worker_lost=True, ignore_result=True)
def run_job(job_id: str) -> str | None:
    """Run one attempt of a stored job; the database holds its state and result."""
    return execute_job(_store(), app.montescan_settings, job_id)  # type: ignore[attr-defined]
