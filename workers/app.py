"""The Celery app (``celery -A workers.app worker``): queues per job kind, job state in the database.

Reliability settings: late acknowledgement, reject on worker loss, prefetch 1, soft and hard time
limits from ``job_time_limit_s``, and a Redis visibility timeout above the hard limit. Embedded
mode uses kombu's filesystem transport in ``<storage>/broker``; since that transport cannot
redeliver a message whose worker died, a sweeper in every worker re-publishes jobs whose heartbeat
stopped (it serves Redis too, long before the visibility timeout would).
"""

from __future__ import annotations

import logging
import os
import threading
import uuid
from functools import lru_cache
from pathlib import Path
from typing import Any

from celery import Celery
from celery.signals import worker_process_init, worker_ready, worker_shutdown
from kombu import Queue

from services.settings import Settings, get_settings

log = logging.getLogger(__name__)
KINDS = ("floorplan", "layout")
TASK = "montescan.run_job"


def queue_name(settings: Settings, kind: str) -> str:
    return f"{settings.queue_prefix}{kind}"


def soft_time_limit(settings: Settings) -> float:
    """Soft limit: the task gets SoftTimeLimitExceeded (the job fails cleanly) before the hard kill."""
    return max(1.0, settings.job_time_limit_s - min(60.0, settings.job_time_limit_s * 0.1))


def broker_options(settings: Settings) -> dict[str, Any]:
    url = settings.resolved_broker_url()
    if url.startswith("filesystem"):
        folder = settings.storage_dir.resolve() / "broker"
        queue, processed, control = folder / "queue", folder / "processed", folder / "control"
        for path in (queue, processed, control):
            path.mkdir(parents=True, exist_ok=True)
        return {
            "data_folder_in": str(queue),
            "data_folder_out": str(queue),
            "processed_folder": str(processed),
            "control_folder": str(control),
            "store_processed": False,
            "polling_interval": 0.2,
        }
    options: dict[str, Any] = {"visibility_timeout": settings.job_time_limit_s + 600}
    if url.startswith(("redis", "rediss")) and settings.queue_prefix:
        options["global_keyprefix"] = settings.queue_prefix
    return options


def make_celery(settings: Settings) -> Celery:
    """A Celery app configured from ``settings``."""
    app = Celery("montescan", broker=settings.resolved_broker_url(), include=["workers.tasks"])
    app.conf.update(
        broker_transport_options=broker_options(settings),
        broker_connection_retry_on_startup=True,
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        task_time_limit=settings.job_time_limit_s,
        task_soft_time_limit=soft_time_limit(settings),
        task_ignore_result=True,
        result_backend=None,
        task_queues=[Queue(queue_name(settings, kind), routing_key=queue_name(settings, kind)) for kind in KINDS],
        task_default_queue=queue_name(settings, "floorplan"),
        task_serializer="json",
        accept_content=["json"],
        worker_hijack_root_logger=False,
        worker_redirect_stdouts=False,
    )
    app.montescan_settings = settings  # type: ignore[attr-defined]
    return app


@lru_cache(maxsize=4)
def _publisher(settings_json: str) -> Celery:
    return make_celery(Settings.model_validate_json(settings_json))


def publish(settings: Settings, job_id: str, kind: str) -> None:
    """Publish one run of a job onto its kind's queue."""
    celery = _publisher(settings.model_dump_json())
    celery.send_task(TASK, args=[job_id], queue=queue_name(settings, kind), task_id=f"{job_id}.{uuid.uuid4().hex[:8]}")


def make_enqueue(settings: Settings):  # noqa: ANN201 - returns the API's enqueue callable
    def enqueue(job_id: str, kind: str) -> None:
        publish(settings, job_id, kind)

    return enqueue


app = make_celery(get_settings())


class Maintenance(threading.Thread):
    """Worker-side loop: deliver due webhooks, re-publish jobs whose worker died or whose message was lost."""

    def __init__(self, settings: Settings) -> None:
        super().__init__(name="montescan-maintenance", daemon=True)
        self.settings = settings
        self.stopped = threading.Event()

    def run(self) -> None:
        from services.jobs import webhooks
        from services.jobs.store import JobStore

        store = JobStore.from_url(self.settings.resolved_database_url())
        store.create_schema()
        every = max(0.2, min(1.0, self.settings.job_stale_after_s / 4))
        while not self.stopped.is_set():
            try:
                self.sweep(store)
                webhooks.deliver_due(store, self.settings)
            except Exception:
                log.warning("maintenance pass failed", exc_info=True)
            self.stopped.wait(every)

    def sweep(self, store: Any) -> None:
        jobs = store.stale_running(self.settings.job_stale_after_s)
        jobs += store.forgotten_queued(self.settings.job_requeue_after_s)
        for job in jobs:
            if store.mark_requeued(job):
                log.warning("re-publishing job %s (%s, attempt %d so far)", job.id, job.status, job.attempts)
                publish(self.settings, job.id, job.kind)


_maintenance: list[Maintenance] = []


@worker_ready.connect
def _start_maintenance(**_: Any) -> None:
    thread = Maintenance(app.montescan_settings)  # type: ignore[attr-defined]
    thread.start()
    _maintenance.append(thread)
    log.info("montescan worker %d ready (storage %s)", os.getpid(), Path(app.montescan_settings.storage_dir).resolve())


def torch_threads(settings: Settings, concurrency: int | None) -> int:
    """Torch threads of one pool process: the setting, else the cores shared by the processes."""
    if settings.torch_threads > 0:
        return settings.torch_threads
    return max(1, (os.cpu_count() or 1) // max(1, concurrency or 1))


@worker_process_init.connect
def _preload_pipelines(**_: Any) -> None:
    """Import the pipelines in each pool process, after the fork (a parent that had run torch
    before forking can leave its children's thread pools deadlocked), and share the cores out."""
    import torch

    from services.jobs.registry import PIPELINES, preload

    torch.set_num_threads(torch_threads(app.montescan_settings, app.conf.worker_concurrency))  # type: ignore[attr-defined]

    for failure in preload(list(PIPELINES)):
        log.warning("pipeline not loaded (%s); its jobs will fail", failure)


@worker_shutdown.connect
def _stop_maintenance(**_: Any) -> None:
    for thread in _maintenance:
        thread.stopped.set()
