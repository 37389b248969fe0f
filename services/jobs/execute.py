"""Running one attempt of a stored job: claim, heartbeat, progress, cancellation, result, events.

This is the whole body of the worker task; the Celery task only calls :func:`execute_job`.
"""

from __future__ import annotations

import logging
import shutil
import threading
import time
from pathlib import Path
from typing import Any

from services.errors import Cancelled, InputError, LimitExceeded, MonteScanError
from services.jobs import webhooks
from services.jobs.models import CANCELED, FAILED, SUCCEEDED
from services.jobs.registry import RunContext, runner_for
from services.jobs.store import Claim, JobStore
from services.settings import Settings

log = logging.getLogger(__name__)


def job_dir(settings: Settings, job_id: str) -> Path:
    """Folder of one job's input and outputs under the storage folder."""
    return settings.storage_dir.resolve() / "jobs" / job_id


def problem(status: int, title: str, detail: str) -> dict[str, Any]:
    """An RFC 9457 problem object as stored on a failed job."""
    return {"type": "about:blank", "title": title, "status": status, "detail": detail}


class _Attempt:
    """Progress and cancellation callables of one attempt, throttled to ``progress_interval_s``."""

    def __init__(self, store: JobStore, claim: Claim, settings: Settings) -> None:
        self.store, self.job_id, self.lease = store, claim.job.id, claim.lease
        self.settings = settings
        self.progress_events = bool(claim.job.callback_url) and "job.progress" in (claim.job.callback_events or [])
        self.interval = settings.progress_interval_s
        self._last_write = 0.0
        self._last_stage = ""
        self._last_check = 0.0
        self._stop = False
        self._done = threading.Event()
        self._beat = threading.Thread(target=self._heartbeat, args=(settings.job_heartbeat_s,), daemon=True)
        self._beat.start()

    def _heartbeat(self, every: float) -> None:
        while not self._done.wait(every):
            try:
                if not self.store.heartbeat(self.job_id, self.lease):
                    self._stop = True
            except Exception:  # a database hiccup must not kill the job; the next beat retries
                log.warning("heartbeat of %s failed", self.job_id, exc_info=True)

    def progress(self, stage: str, fraction: float, message: str) -> None:
        now = time.monotonic()
        new_stage = stage != self._last_stage
        if not new_stage and now - self._last_write < self.interval:
            return
        self._last_write, self._last_stage = now, stage
        percent = int(max(0.0, min(1.0, float(fraction))) * 99)  # 100 only once the result is stored
        if not self.store.report_progress(self.job_id, self.lease, stage, percent, message):
            self._stop = True
        elif new_stage and self.progress_events:  # job.progress: one event per stage, delivered by the sweeper
            job = self.store.get_job(self.job_id)
            if job is not None:
                webhooks.enqueue_event(self.store, self.settings, job, "job.progress")

    def cancelled(self) -> bool:
        now = time.monotonic()
        if not self._stop and now - self._last_check >= self.interval:
            self._last_check = now
            self._stop = self.store.should_stop(self.job_id, self.lease)
        return self._stop

    def close(self) -> None:
        self._done.set()
        self._beat.join(timeout=5)


def execute_job(store: JobStore, settings: Settings, job_id: str) -> str | None:
    """Run one attempt of ``job_id``; returns its final status, or None when nothing ran.

    Nothing runs when the job is finished, unknown, or alive on another worker (a duplicate
    message). Failures of the input are the job's ``failed`` status, not exceptions.
    """
    claim = store.claim(job_id, settings.job_stale_after_s)
    if claim is None:
        return None
    if claim.attempt > settings.job_max_attempts:
        detail = f"the job was interrupted {claim.attempt - 1} times (limit {settings.job_max_attempts} attempts)"
        status = _finish(store, settings, claim, FAILED, "worker lost", problem(500, "Worker lost", detail))
        return status
    attempt = _Attempt(store, claim, settings)
    out_dir = job_dir(settings, job_id) / f"attempt-{claim.attempt}"
    shutil.rmtree(out_dir, ignore_errors=True)
    out_dir.mkdir(parents=True)
    try:
        runner = runner_for(claim.job.kind)
        context = RunContext(
            input_path=Path(claim.job.input_path),
            options=dict(claim.job.options),
            out_dir=out_dir,
            progress=attempt.progress,
            cancelled=attempt.cancelled,
        )
        attempt.progress("started", 0.0, f"attempt {claim.attempt}")
        output = runner(context)
    except Cancelled:
        return _finish(store, settings, claim, CANCELED, "canceled", None)
    except LimitExceeded as exc:
        return _finish(store, settings, claim, FAILED, str(exc), problem(413, exc.title, str(exc)))
    except InputError as exc:
        return _finish(store, settings, claim, FAILED, str(exc), problem(422, exc.title, str(exc)))
    except MonteScanError as exc:
        return _finish(store, settings, claim, FAILED, str(exc), problem(500, exc.title, str(exc)))
    except Exception as exc:
        log.exception("job %s failed", job_id)
        detail = f"{type(exc).__name__}: {exc}"
        return _finish(store, settings, claim, FAILED, detail, problem(500, "Internal error", detail))
    finally:
        attempt.close()
    rel = out_dir.name
    artifacts = [
        {"name": name, "media_type": media, "path": f"{rel}/{name}", "bytes": (out_dir / name).stat().st_size}
        for name, media in output.artifacts.items()
    ]
    values = {
        "result_name": f"{rel}/{output.result_name}",
        "result_media_type": output.result_media_type,
        "artifacts": artifacts,
        "timings": output.timings,
        "progress": 100,
    }
    return _finish(store, settings, claim, SUCCEEDED, "done", None, **values)


def _finish(
    store: JobStore,
    settings: Settings,
    claim: Claim,
    status: str,
    message: str,
    error: dict[str, Any] | None,
    **values: Any,
) -> str | None:
    if not store.finish(claim.job.id, claim.lease, status, message=message[:2000], error=error, **values):
        log.warning("job %s: lease lost before finishing; another worker owns it", claim.job.id)
        return None
    job = store.get_job(claim.job.id)
    if job is not None:
        webhooks.enqueue_event(store, settings, job, f"job.{status}")
        webhooks.deliver_due(store, settings, job_id=job.id)
    return status
