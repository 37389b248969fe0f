"""The FastAPI application: ``create_app(settings, store, enqueue)``."""

from __future__ import annotations

from collections.abc import Callable

from fastapi import FastAPI
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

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
    )
    app.add_middleware(BodyLimit, max_bytes=settings.max_upload_bytes + FORM_OVERHEAD_BYTES)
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


class BodyLimit:
    """Refuse request bodies over ``max_bytes`` with a 413 problem: at once when Content-Length says
    so, else as soon as the streamed body passes the limit (nothing more is read)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        detail = f"the request body is larger than the limit of {self.max_bytes} bytes"
        length = dict(scope.get("headers") or []).get(b"content-length", b"")
        if length.isdigit() and int(length) > self.max_bytes:
            body = {"type": "about:blank", "title": "Content Too Large", "status": 413, "detail": detail}
            body["instance"] = scope.get("path", "")
            await JSONResponse(body, 413, media_type=problems.PROBLEM_JSON)(scope, receive, send)
            return
        seen = 0

        async def limited() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise HTTPException(413, detail)
            return message

        await self.app(scope, limited, send)


def _document_webhook(app: FastAPI, event: str) -> None:
    def receiver(body: WebhookEvent) -> None:
        """Sent to a job's callback_url, signed per Standard Webhooks (webhook-id, -timestamp, -signature)."""

    app.webhooks.post(event, summary=f"{event} event", operation_id=f"webhook_{event.replace('.', '_')}")(receiver)
