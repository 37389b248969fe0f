"""The job store: API keys, jobs and their life cycle, as compare-and-set updates on the database.

Every state change a worker makes names the job's current *lease* (a token the worker got when it
claimed the job); a worker that lost its lease (its job was re-queued after it stopped sending
heartbeats) cannot overwrite the result of the worker that took over, so a job completes once.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import uuid
from base64 import b64encode
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import Engine, and_, case, func, or_, select, update
from sqlalchemy.exc import IntegrityError, OperationalError, ProgrammingError
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import NullPool, StaticPool

from services.errors import MonteScanError
from services.jobs.db import make_engine
from services.jobs.models import (
    CANCELED,
    FAILED,
    QUEUED,
    RUNNING,
    TERMINAL,
    UNFINISHED,
    ApiKey,
    Base,
    Job,
    utcnow,
)

LOCAL_OWNER = "local"
KEY_PREFIX = "msk"


class IdempotencyConflict(MonteScanError):
    """The Idempotency-Key was used before with a different request."""

    title = "Idempotency key reused"
    message = "this Idempotency-Key was already used with a different request; use a new key for a new request"


@dataclass
class NewJob:
    """What the API hands the store to create a job."""

    kind: str
    owner_id: str
    options: dict[str, Any]
    input_path: str
    input_name: str
    input_sha256: str
    input_bytes: int
    idempotency_key: str | None = None
    callback_url: str | None = None
    callback_events: list[str] = field(default_factory=list)
    job_id: str = field(default_factory=lambda: f"job_{uuid.uuid4().hex}")

    def fingerprint(self) -> str:
        """SHA-256 of everything that defines the request (kind, options, input bytes, callback)."""
        import json

        body = json.dumps(
            [self.kind, self.options, self.input_sha256, self.input_name, self.callback_url, self.callback_events],
            sort_keys=True,
        )
        return hashlib.sha256(body.encode()).hexdigest()


@dataclass
class Claim:
    """A worker's right to run one attempt of a job."""

    job: Job
    lease: str
    attempt: int


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


class JobStore:
    """Queries and compare-and-set updates on the job tables of one database."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self._sessions = sessionmaker(engine, expire_on_commit=False)

    @classmethod
    def from_url(cls, url: str) -> JobStore:
        """A store on ``url``. SQLite files get a fresh connection per session (NullPool): the API and
        the workers are separate processes and no connection may keep serving an old snapshot."""
        if url in ("sqlite://", "sqlite:///:memory:"):
            return cls(make_engine(url, poolclass=StaticPool))
        if url.startswith("sqlite"):
            return cls(make_engine(url, poolclass=NullPool))
        return cls(make_engine(url))

    def create_schema(self) -> None:
        """Create missing tables; tolerates another process creating them at the same moment."""
        for attempt in range(3):
            try:
                Base.metadata.create_all(self.engine)
                return
            except (IntegrityError, OperationalError, ProgrammingError):
                if attempt == 2:
                    raise

    @contextmanager
    def session(self) -> Iterator[Session]:
        with self._sessions.begin() as session:
            yield session

    # --- API keys -------------------------------------------------------------------------------

    def create_key(self, name: str) -> tuple[ApiKey, str]:
        """A new key and its token ``msk_<id>_<secret>`` (shown once; only a hash is kept)."""
        key_id, secret = secrets.token_hex(6), secrets.token_urlsafe(24)
        key = ApiKey(
            id=key_id,
            name=name,
            secret_sha256=_sha256(secret),
            webhook_secret="whsec_" + b64encode(secrets.token_bytes(24)).decode(),
        )
        with self.session() as session:
            session.add(key)
        return key, f"{KEY_PREFIX}_{key_id}_{secret}"

    def authenticate(self, token: str) -> ApiKey | None:
        """The live key a token belongs to, or None (constant-time hash comparison)."""
        parts = token.split("_", 2)
        if len(parts) != 3 or parts[0] != KEY_PREFIX or parts[1] == LOCAL_OWNER:
            return None
        with self.session() as session:
            key = session.get(ApiKey, parts[1])
        if key is None or key.revoked_at is not None:
            return None
        return key if hmac.compare_digest(key.secret_sha256, _sha256(parts[2])) else None

    def list_keys(self) -> list[ApiKey]:
        with self.session() as session:
            return list(session.scalars(select(ApiKey).where(ApiKey.id != LOCAL_OWNER).order_by(ApiKey.created_at)))

    def revoke_key(self, key_id: str) -> bool:
        with self.session() as session:
            done = session.execute(
                update(ApiKey).where(ApiKey.id == key_id, ApiKey.revoked_at.is_(None)).values(revoked_at=utcnow())
            )
            return bool(done.rowcount)

    def local_owner(self) -> ApiKey:
        """The owner of key-less embedded requests (created on first use, with its webhook secret)."""
        with self.session() as session:
            key = session.get(ApiKey, LOCAL_OWNER)
            if key is not None:
                return key
        try:
            with self.session() as session:
                key = ApiKey(
                    id=LOCAL_OWNER,
                    name="embedded mode, no key",
                    secret_sha256="",
                    webhook_secret="whsec_" + b64encode(secrets.token_bytes(24)).decode(),
                )
                session.add(key)
            return key
        except IntegrityError:
            return self.local_owner()

    def webhook_secret(self, owner_id: str) -> str | None:
        with self.session() as session:
            key = session.get(ApiKey, owner_id)
            return key.webhook_secret if key else None

    # --- jobs, API side ---------------------------------------------------------------------------

    def create_job(self, new: NewJob) -> tuple[Job, bool]:
        """Insert a job, or return the one the same Idempotency-Key made (created=False).

        Raises IdempotencyConflict when the key was used with a different request.
        """
        fingerprint = new.fingerprint()
        if new.idempotency_key is not None:
            existing = self.job_by_idempotency_key(new.owner_id, new.idempotency_key)
            if existing is not None:
                return self._replay(existing, fingerprint), False
        job = Job(
            id=new.job_id,
            kind=new.kind,
            owner_id=new.owner_id,
            status=QUEUED,
            stage="queued",
            progress=0,
            message="waiting for a worker",
            options=new.options,
            input_path=new.input_path,
            input_name=new.input_name,
            input_sha256=new.input_sha256,
            input_bytes=new.input_bytes,
            fingerprint=fingerprint,
            idempotency_key=new.idempotency_key,
            callback_url=new.callback_url,
            callback_events=new.callback_events,
            artifacts=[],
            timings={},
        )
        try:
            with self.session() as session:
                session.add(job)
        except IntegrityError:
            existing = self.job_by_idempotency_key(new.owner_id, new.idempotency_key or "")
            if existing is None:
                raise
            return self._replay(existing, fingerprint), False
        return job, True

    def job_by_idempotency_key(self, owner_id: str, key: str) -> Job | None:
        with self.session() as session:
            return session.scalar(select(Job).where(Job.owner_id == owner_id, Job.idempotency_key == key))

    @staticmethod
    def _replay(existing: Job, fingerprint: str) -> Job:
        if existing.fingerprint != fingerprint:
            raise IdempotencyConflict(IdempotencyConflict.message)
        return existing

    def fail_unstarted(self, job_id: str, detail: str) -> None:
        """Fail a queued job that could not be published."""
        now = utcnow()
        error = {"type": "about:blank", "title": "Queue unavailable", "status": 503, "detail": detail}
        with self.session() as session:
            session.execute(
                update(Job)
                .where(Job.id == job_id, Job.status == QUEUED)
                .values(status=FAILED, stage=FAILED, message=detail, error=error, finished_at=now, updated_at=now)
            )

    def count_unfinished(self, owner_id: str) -> int:
        with self.session() as session:
            return int(
                session.scalar(
                    select(func.count()).select_from(Job).where(Job.owner_id == owner_id, Job.status.in_(UNFINISHED))
                )
                or 0
            )

    def get_job(self, job_id: str, owner_id: str | None = None) -> Job | None:
        """The job, or None when it does not exist or belongs to another owner."""
        with self.session() as session:
            query = select(Job).where(Job.id == job_id)
            if owner_id is not None:
                query = query.where(Job.owner_id == owner_id)
            return session.scalar(query)

    def list_jobs(self, owner_id: str, limit: int, before_seq: int | None = None) -> list[Job]:
        """Up to ``limit`` jobs of an owner, newest first, strictly older than ``before_seq``."""
        with self.session() as session:
            query = select(Job).where(Job.owner_id == owner_id)
            if before_seq is not None:
                query = query.where(Job.seq < before_seq)
            return list(session.scalars(query.order_by(Job.seq.desc()).limit(limit)))

    def request_cancel(self, job_id: str, owner_id: str) -> Job | None:
        """Cancel a queued job now; ask a running one to stop (its worker sees the flag)."""
        now = utcnow()
        with self.session() as session:
            session.execute(
                update(Job)
                .where(Job.id == job_id, Job.owner_id == owner_id, Job.status == QUEUED)
                .values(
                    status=CANCELED,
                    stage="canceled",
                    message="canceled before it started",
                    cancel_requested=True,
                    finished_at=now,
                    updated_at=now,
                )
            )
            session.execute(
                update(Job)
                .where(Job.id == job_id, Job.owner_id == owner_id, Job.status == RUNNING)
                .values(cancel_requested=True, message="cancellation requested", updated_at=now)
            )
        return self.get_job(job_id, owner_id)

    # --- jobs, worker side ------------------------------------------------------------------------

    def claim(self, job_id: str, stale_after_s: float) -> Claim | None:
        """Start an attempt of a queued job, or of a running one whose worker went silent.

        Returns None when the job is finished, unknown, or alive on another worker. The caller
        fails a claim whose ``attempt`` exceeds its limit (the job keeps killing workers).
        """
        lease, now = uuid.uuid4().hex, utcnow()
        stale = now - timedelta(seconds=stale_after_s)
        with self.session() as session:
            done = session.execute(
                update(Job)
                .where(
                    Job.id == job_id,
                    Job.cancel_requested.is_(False),
                    or_(Job.status == QUEUED, and_(Job.status == RUNNING, Job.heartbeat_at < stale)),
                )
                .values(
                    status=RUNNING,
                    lease=lease,
                    attempts=Job.attempts + 1,
                    heartbeat_at=now,
                    updated_at=now,
                    started_at=func.coalesce(Job.started_at, now),
                )
            )
            if not done.rowcount:
                self._cancel_abandoned(session, job_id, stale)
                return None
            job = session.scalar(select(Job).where(Job.id == job_id))
        assert job is not None
        return Claim(job=job, lease=lease, attempt=job.attempts)

    @staticmethod
    def _cancel_abandoned(session: Session, job_id: str, stale: datetime) -> None:
        """A job whose worker died after cancellation was asked is simply canceled."""
        now = utcnow()
        session.execute(
            update(Job)
            .where(Job.id == job_id, Job.status == RUNNING, Job.cancel_requested.is_(True), Job.heartbeat_at < stale)
            .values(status=CANCELED, stage="canceled", message="canceled", finished_at=now, updated_at=now)
        )

    def heartbeat(self, job_id: str, lease: str) -> bool:
        """Prove the lease holder is alive; False when the lease was lost."""
        with self.session() as session:
            done = session.execute(
                update(Job)
                .where(Job.id == job_id, Job.lease == lease, Job.status == RUNNING)
                .values(heartbeat_at=utcnow())
            )
            return bool(done.rowcount)

    def report_progress(self, job_id: str, lease: str, stage: str, percent: int, message: str) -> bool:
        """Record stage and message; progress only moves forward (0-100)."""
        percent = max(0, min(100, int(percent)))
        now = utcnow()
        with self.session() as session:
            done = session.execute(
                update(Job)
                .where(Job.id == job_id, Job.lease == lease, Job.status == RUNNING)
                .values(
                    stage=stage[:60],
                    message=message[:2000],
                    progress=case((Job.progress < percent, percent), else_=Job.progress),
                    updated_at=now,
                    heartbeat_at=now,
                )
            )
            return bool(done.rowcount)

    def should_stop(self, job_id: str, lease: str) -> bool:
        """True when cancellation was requested or this worker no longer holds the job."""
        with self.session() as session:
            row = session.execute(select(Job.cancel_requested, Job.lease, Job.status).where(Job.id == job_id)).first()
        return row is None or bool(row.cancel_requested) or row.lease != lease or row.status != RUNNING

    def finish(self, job_id: str, lease: str, status: str, **values: Any) -> bool:
        """Move a running job to a terminal status, if ``lease`` still holds it."""
        assert status in TERMINAL
        now = utcnow()
        with self.session() as session:
            done = session.execute(
                update(Job)
                .where(Job.id == job_id, Job.lease == lease, Job.status == RUNNING)
                .values(status=status, stage=status, finished_at=now, updated_at=now, **values)
            )
            return bool(done.rowcount)

    def stale_running(self, stale_after_s: float) -> list[Job]:
        """Running jobs whose worker stopped sending heartbeats and that were not re-published since."""
        stale = utcnow() - timedelta(seconds=stale_after_s)
        with self.session() as session:
            query = select(Job).where(Job.status == RUNNING, Job.heartbeat_at < stale, Job.enqueued_at < stale)
            return list(session.scalars(query))

    def forgotten_queued(self, requeue_after_s: float) -> list[Job]:
        """Queued jobs published long ago: their message may have been lost with a worker."""
        old = utcnow() - timedelta(seconds=requeue_after_s)
        with self.session() as session:
            return list(session.scalars(select(Job).where(Job.status == QUEUED, Job.enqueued_at < old)))

    def mark_requeued(self, job: Job) -> bool:
        """Note that a stale or forgotten job is published again; False when another sweeper did it."""
        with self.session() as session:
            done = session.execute(
                update(Job)
                .where(Job.id == job.id, Job.status == job.status, Job.enqueued_at == job.enqueued_at)
                .values(enqueued_at=utcnow())
            )
            return bool(done.rowcount)
