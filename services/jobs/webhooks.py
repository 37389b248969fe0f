"""Webhook delivery per Standard Webhooks: signed thin events, retries persisted in the database.

Headers ``webhook-id`` (same across retries), ``webhook-timestamp`` and ``webhook-signature``
(``v1,<base64 HMAC-SHA256>``, signed with the owner's ``whsec_`` secret by ``standardwebhooks``).
Retries back off exponentially with full jitter; every attempt is logged. The SSRF guard resolves
the host, requires every address to be global (loopback http is allowed in embedded mode only),
connects to the checked address, follows no redirects and caps time and response size.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import random
import socket
import time
import uuid
from datetime import UTC, datetime, timedelta
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import httpx
from sqlalchemy import or_, select, update
from standardwebhooks.webhooks import Webhook

from services.errors import InputError
from services.jobs.models import DeliveryAttempt, Job, WebhookDelivery, utcnow
from services.jobs.store import JobStore
from services.settings import Settings

log = logging.getLogger(__name__)

EVENTS = ("job.succeeded", "job.failed", "job.canceled", "job.progress")
DEFAULT_EVENTS = ["job.succeeded", "job.failed", "job.canceled"]
MAX_URL_LENGTH = 2000


def base_url(settings: Settings) -> str:
    """The API's public base URL used in links of webhook payloads."""
    if settings.public_url:
        return settings.public_url.rstrip("/")
    host = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
    return f"http://{host}:{settings.port}"


def check_callback_url(url: str, embedded: bool, resolve: bool = True) -> list[str]:
    """The checked addresses of a callback URL; raises InputError when it may not be called.

    Outside embedded mode only https to global addresses; embedded mode also allows http to
    loopback (a local receiver).
    """
    if len(url) > MAX_URL_LENGTH:
        raise InputError(f"callback URL is longer than {MAX_URL_LENGTH} characters")
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise InputError("callback URL must be an absolute http(s) URL")
    if parts.username or parts.password:
        raise InputError("callback URL must not carry credentials")
    if parts.scheme == "http" and not embedded:
        raise InputError("callback URL must use https")
    if not resolve:
        return []
    try:
        port = parts.port or (443 if parts.scheme == "https" else 80)
        infos = socket.getaddrinfo(parts.hostname, port, type=socket.SOCK_STREAM)
    except (OSError, ValueError) as exc:
        raise InputError(f"callback host {parts.hostname!r} does not resolve: {exc}") from exc
    addresses = sorted({str(info[4][0]) for info in infos})
    for address in addresses:
        ip = ipaddress.ip_address(address.split("%")[0])
        if ip.is_global:
            continue
        if embedded and ip.is_loopback:
            continue
        raise InputError(f"callback host {parts.hostname!r} resolves to a non-public address ({address})")
    if parts.scheme == "http" and not all(ipaddress.ip_address(a.split("%")[0]).is_loopback for a in addresses):
        raise InputError("plain http callbacks are allowed to loopback receivers only; use https")
    return addresses


def event_payload(settings: Settings, job: Job, event: str) -> dict[str, Any]:
    """A thin Standard Webhooks payload: ids, status and links, never the result itself."""
    root = base_url(settings)
    links = {"self": f"{root}/jobs/{job.id}"}
    if job.status == "succeeded":
        links["result"] = f"{root}/jobs/{job.id}/result"
    return {
        "type": event,
        "timestamp": datetime.now(UTC).isoformat().replace("+00:00", "Z"),
        "data": {
            "id": job.id,
            "kind": job.kind,
            "status": job.status,
            "progress": job.progress,
            "stage": job.stage,
            "links": links,
        },
    }


def enqueue_event(store: JobStore, settings: Settings, job: Job, event: str) -> WebhookDelivery | None:
    """Persist one event for the job's callback, if it has one and asked for this event."""
    if not job.callback_url or event not in (job.callback_events or DEFAULT_EVENTS):
        return None
    delivery = WebhookDelivery(
        message_id=f"msg_{uuid.uuid4().hex}",
        job_id=job.id,
        event=event,
        url=job.callback_url,
        payload=event_payload(settings, job, event),
        state="pending",
        attempts=0,
        next_attempt_at=utcnow(),
    )
    with store.session() as session:
        session.add(delivery)
    return delivery


def retry_delay(settings: Settings, attempts: int) -> float:
    """Seconds before retry ``attempts`` (1-based): exponential backoff with full jitter."""
    cap = settings.webhook_retry_base_s * (2 ** (attempts - 1))
    return random.uniform(cap / 2, cap)


def _claim_due(store: JobStore, limit: int, job_id: str | None) -> list[WebhookDelivery]:
    now = utcnow()
    with store.session() as session:
        query = select(WebhookDelivery).where(
            WebhookDelivery.state == "pending",
            WebhookDelivery.next_attempt_at <= now,
            or_(WebhookDelivery.locked_until.is_(None), WebhookDelivery.locked_until < now),
        )
        if job_id is not None:
            query = query.where(WebhookDelivery.job_id == job_id)
        candidates = list(session.scalars(query.order_by(WebhookDelivery.next_attempt_at).limit(limit)))
    claimed = []
    for delivery in candidates:
        with store.session() as session:
            done = session.execute(
                update(WebhookDelivery)
                .where(
                    WebhookDelivery.id == delivery.id,
                    WebhookDelivery.state == "pending",
                    or_(WebhookDelivery.locked_until.is_(None), WebhookDelivery.locked_until < now),
                )
                .values(locked_until=now + timedelta(minutes=2))
            )
        if done.rowcount:
            claimed.append(delivery)
    return claimed


def deliver_due(store: JobStore, settings: Settings, limit: int = 20, job_id: str | None = None) -> int:
    """Attempt every due delivery (at most ``limit``); returns how many were attempted."""
    deliveries = _claim_due(store, limit, job_id)
    for delivery in deliveries:
        _attempt(store, settings, delivery)
    return len(deliveries)


def _attempt(store: JobStore, settings: Settings, delivery: WebhookDelivery) -> None:
    owner = store.get_job(delivery.job_id)
    secret = store.webhook_secret(owner.owner_id) if owner else None
    started = time.perf_counter()
    status_code: int | None = None
    error: str | None = None
    if secret is None:
        error = "the job's owner has no webhook secret"
    else:
        try:
            status_code = send(delivery, secret, settings)
            if not 200 <= status_code < 300:
                error = f"receiver answered HTTP {status_code}"
        except (InputError, httpx.HTTPError, OSError) as exc:
            error = f"{type(exc).__name__}: {exc}"
    attempts = delivery.attempts + 1
    delivered = error is None
    exhausted = not delivered and attempts >= settings.webhook_max_attempts
    state = "delivered" if delivered else ("failed" if exhausted else "pending")
    next_at = utcnow() + timedelta(seconds=retry_delay(settings, attempts))
    with store.session() as session:
        session.add(
            DeliveryAttempt(
                delivery_id=delivery.id,
                status_code=status_code,
                error=error,
                duration_ms=(time.perf_counter() - started) * 1000,
            )
        )
        session.execute(
            update(WebhookDelivery)
            .where(WebhookDelivery.id == delivery.id)
            .values(attempts=attempts, state=state, next_attempt_at=next_at, locked_until=None)
        )


def send(delivery: WebhookDelivery, secret: str, settings: Settings) -> int:
    """POST one signed event to its URL through the SSRF guard; returns the HTTP status."""
    addresses = check_callback_url(delivery.url, settings.embedded)
    parts = urlsplit(delivery.url)
    address = addresses[0]
    host_in_url = f"[{address}]" if ":" in address else address
    netloc = host_in_url + (f":{parts.port}" if parts.port else "")
    pinned = urlunsplit((parts.scheme, netloc, parts.path or "/", parts.query, ""))
    body = json.dumps(delivery.payload, separators=(",", ":"))
    now = datetime.now(UTC)
    headers = {
        "content-type": "application/json",
        "user-agent": "MonteScan-Webhooks/1",
        "host": parts.netloc.rsplit("@", 1)[-1],
        "webhook-id": delivery.message_id,
        "webhook-timestamp": str(int(now.timestamp())),
        "webhook-signature": Webhook(secret).sign(delivery.message_id, now, body),
    }
    timeout = httpx.Timeout(settings.webhook_timeout_s)
    extensions = {"sni_hostname": parts.hostname} if parts.scheme == "https" else {}
    with (
        httpx.Client(timeout=timeout, follow_redirects=False, trust_env=False) as client,
        client.stream("POST", pinned, content=body, headers=headers, extensions=extensions) as response,
    ):
        read = 0
        for chunk in response.iter_bytes():
            read += len(chunk)
            if read > settings.webhook_max_response_bytes:
                break
        return response.status_code


def delivery_log(store: JobStore, job_id: str) -> list[dict[str, Any]]:
    """Every delivery of a job with its attempts, oldest first."""
    with store.session() as session:
        deliveries = list(
            session.scalars(
                select(WebhookDelivery).where(WebhookDelivery.job_id == job_id).order_by(WebhookDelivery.id)
            )
        )
        ids = [d.id for d in deliveries]
        query = select(DeliveryAttempt).where(DeliveryAttempt.delivery_id.in_(ids)).order_by(DeliveryAttempt.id)
        attempts = list(session.scalars(query)) if ids else []
    by_delivery: dict[int, list[dict[str, Any]]] = {}
    for a in attempts:
        by_delivery.setdefault(a.delivery_id, []).append(
            {
                "attempted_at": a.attempted_at.replace(tzinfo=UTC),
                "status_code": a.status_code,
                "error": a.error,
                "duration_ms": round(a.duration_ms, 1),
            }
        )
    return [
        {
            "id": d.message_id,
            "event": d.event,
            "url": d.url,
            "state": d.state,
            "attempts": by_delivery.get(d.id, []),
            "next_attempt_at": d.next_attempt_at.replace(tzinfo=UTC) if d.state == "pending" else None,
        }
        for d in deliveries
    ]
