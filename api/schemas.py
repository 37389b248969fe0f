"""Response models of the API (the job resource, its list, the delivery log, health)."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, Literal

from pydantic import BaseModel, Field

from api.problems import Problem
from services.jobs.models import Job

Status = Literal["queued", "running", "succeeded", "failed", "canceled"]


class JobLinks(BaseModel):
    self: str
    cancel: str | None = None
    result: str | None = None
    webhooks: str


class Artifact(BaseModel):
    name: str
    media_type: str
    bytes: int
    href: str


class JobInput(BaseModel):
    name: str
    bytes: int
    sha256: str


class JobResource(BaseModel):
    """A job: status (an extensible enum), stage, monotonic progress 0-100, timestamps (UTC), links."""

    id: str
    kind: Literal["floorplan", "layout"]
    status: Status
    stage: str
    progress: int = Field(ge=0, le=100, description="Overall progress in percent; it never goes backwards.")
    message: str
    created_at: datetime
    updated_at: datetime
    started_at: datetime | None = None
    finished_at: datetime | None = None
    attempts: int
    cancel_requested: bool
    options: dict[str, Any]
    input: JobInput
    callback_url: str | None = None
    error: Problem | None = None
    artifacts: list[Artifact]
    timings: dict[str, float]
    links: JobLinks


class JobList(BaseModel):
    """One page of jobs, newest first; follow ``next`` (or the Link header) for older ones."""

    items: list[JobResource]
    next_cursor: str | None = None
    next: str | None = None


class DeliveryAttemptOut(BaseModel):
    attempted_at: datetime
    status_code: int | None
    error: str | None
    duration_ms: float


class DeliveryOut(BaseModel):
    id: str = Field(description="The webhook-id header value (same across retries).")
    event: str
    url: str
    state: Literal["pending", "delivered", "failed"]
    attempts: list[DeliveryAttemptOut]
    next_attempt_at: datetime | None


class DeliveryLog(BaseModel):
    items: list[DeliveryOut]


class Health(BaseModel):
    status: Literal["ok"]
    database: Literal["ok"]
    embedded: bool


class WebhookEventData(BaseModel):
    id: str
    kind: str
    status: Status
    progress: int
    stage: str
    links: dict[str, str]


class WebhookEvent(BaseModel):
    """Body of a webhook (Standard Webhooks: type, timestamp, data); signed in webhook-* headers."""

    type: Literal["job.succeeded", "job.failed", "job.canceled", "job.progress"]
    timestamp: datetime
    data: WebhookEventData


def _utc(moment: datetime | None) -> datetime | None:
    return moment.replace(tzinfo=UTC) if moment is not None else None


def job_resource(job: Job) -> JobResource:
    """The API view of a stored job (relative links)."""
    base = f"/jobs/{job.id}"
    finished = job.status in ("succeeded", "failed", "canceled")
    return JobResource(
        id=job.id,
        kind=job.kind,  # type: ignore[arg-type]
        status=job.status,  # type: ignore[arg-type]
        stage=job.stage,
        progress=job.progress,
        message=job.message,
        created_at=_utc(job.created_at),
        updated_at=_utc(job.updated_at),
        started_at=_utc(job.started_at),
        finished_at=_utc(job.finished_at),
        attempts=job.attempts,
        cancel_requested=job.cancel_requested,
        options=job.options or {},
        input=JobInput(name=job.input_name, bytes=job.input_bytes, sha256=job.input_sha256),
        callback_url=job.callback_url,
        error=Problem(**job.error) if job.error else None,
        artifacts=[
            Artifact(name=a["name"], media_type=a["media_type"], bytes=a["bytes"], href=f"{base}/artifacts/{a['name']}")
            for a in job.artifacts or []
        ],
        timings=job.timings or {},
        links=JobLinks(
            self=base,
            cancel=None if finished else base,
            result=f"{base}/result" if job.status == "succeeded" else None,
            webhooks=f"{base}/webhooks",
        ),
    )
