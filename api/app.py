"""The FastAPI application: ``create_app(settings, store, enqueue)``."""

from __future__ import annotations

from collections.abc import Callable

from fastapi import FastAPI

from api import problems
from api.auth import is_loopback
from api.routes import router
from api.schemas import WebhookEvent
from services.jobs.store import JobStore
from services.settings import Settings, get_settings

FORM_OVERHEAD_BYTES = 1 << 20  # room for the multipart framing and the option fields
Enqueue = Callable[[str, str], None]

DESCRIPTION = """Indoor scans to floor plans (MonteFloor: MCTS with refinement over room proposals).

Submit a scan to `POST /floorplan`; the answer is `202 Accepted` with the job and its `Location`.
Poll `GET /jobs/{id}` (honour `Retry-After`) until `status` is `succeeded`, `failed` or `canceled`
(the status enum is extensible), then fetch `GET /jobs/{id}/result`. Errors are RFC 9457
`application/problem+json`. Authenticate with `Authorization: Bearer <key>` (`montescan keys create`).
"""


def create_app(
    settings: Settings | None = None, store: JobStore | None = None, enqueue: Enqueue | None = None
) -> FastAPI:
    """The API over a job store; ``enqueue(job_id, kind)`` publishes a job (default: the Celery app)."""
    settings = settings or get_settings()
    if store is None:
        store = JobStore.from_url(settings.resolved_database_url())
    store.create_schema()
    if enqueue is None:
        from workers.app import make_enqueue

        enqueue = make_enqueue(settings)
    app = FastAPI(
        title="MonteScan",
        version="0.1.0",
        description=DESCRIPTION,
        max_body_size=settings.max_upload_bytes + FORM_OVERHEAD_BYTES,
    )
    app.state.settings = settings
    app.state.store = store
    app.state.enqueue = enqueue
    app.state.anonymous_local = settings.embedded and is_loopback(settings.host)
    app.state.local_owner = store.local_owner().id if app.state.anonymous_local else None
    problems.install(app)
    app.include_router(router)
    for event in ("job.succeeded", "job.failed", "job.canceled", "job.progress"):
        _document_webhook(app, event)
    return app


def _document_webhook(app: FastAPI, event: str) -> None:
    def receiver(body: WebhookEvent) -> None:
        """Sent to a job's callback_url, signed per Standard Webhooks (webhook-id, -timestamp, -signature)."""

    app.webhooks.post(event, summary=f"{event} event", operation_id=f"webhook_{event.replace('.', '_')}")(receiver)
