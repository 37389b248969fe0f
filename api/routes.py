"""The HTTP routes: submit (``/floorplan``, ``/layout``), follow and cancel (``/jobs``), health."""

from __future__ import annotations

import base64
import binascii
import json
import re
import shutil
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, File, Form, Header, Query, Request, Response, UploadFile
from fastapi.responses import FileResponse, JSONResponse
from sqlalchemy import text

from api.auth import current_owner
from api.problems import ProblemError, responses
from api.schemas import DeliveryLog, Health, JobList, JobResource, job_resource
from api.uploads import save_upload
from services.errors import InputError
from services.jobs import webhooks
from services.jobs.execute import job_dir
from services.jobs.inputs import image_size, inspect_floorplan_input
from services.jobs.models import CANCELED, QUEUED, TERMINAL, Job
from services.jobs.store import IdempotencyConflict, JobStore, NewJob
from services.settings import Settings

RETRY_AFTER_S = 2
RESULT_FORMATS = {"floorplan": {"geojson": "application/geo+json"}, "layout": {"glb": "model/gltf-binary"}}
_IDEMPOTENCY_KEY = re.compile(r"^[\x21-\x7e]{1,255}$")

router = APIRouter()
Owner = Annotated[str, Depends(current_owner)]


def _store(request: Request) -> JobStore:
    return request.app.state.store


def _settings(request: Request) -> Settings:
    return request.app.state.settings


def _idempotency_key(raw: str | None) -> str | None:
    """The key of an ``Idempotency-Key`` header (an RFC 8941 sf-string; a bare token is accepted)."""
    if raw is None:
        return None
    key = raw.strip()
    if len(key) >= 2 and key[0] == key[-1] == '"':
        key = key[1:-1]
    if not _IDEMPOTENCY_KEY.match(key):
        raise ProblemError(400, "Idempotency-Key must be 1-255 visible ASCII characters")
    return key


def _callback(url: str | None, events: str | None, settings: Settings) -> tuple[str | None, list[str]]:
    chosen = [e.strip() for e in (events or "").split(",") if e.strip()] or list(webhooks.DEFAULT_EVENTS)
    unknown = sorted(set(chosen) - set(webhooks.EVENTS))
    if unknown:
        raise ProblemError(422, f"unknown callback events {', '.join(unknown)}; known: {', '.join(webhooks.EVENTS)}")
    if not url:
        return None, chosen
    try:
        webhooks.check_callback_url(url, settings.embedded)
    except InputError as exc:
        raise ProblemError(422, str(exc), title="Callback URL refused") from exc
    return url, chosen


def _with_job_headers(response: Response, request: Request, job: Job) -> None:
    response.headers["Location"] = str(request.url_for("get_job", job_id=job.id))
    if job.status not in TERMINAL:
        response.headers["Retry-After"] = str(RETRY_AFTER_S)


SUBMIT_ERRORS = responses(400, 401, 413, 422, 429, 503)


@router.post(
    "/floorplan",
    status_code=202,
    response_model=JobResource,
    responses={
        202: {
            "description": "Accepted: the job resource; follow Location.",
            "headers": {
                "Location": {"schema": {"type": "string"}, "description": "URL of the job."},
                "Retry-After": {"schema": {"type": "integer"}, "description": "Seconds before polling."},
            },
        },
        **SUBMIT_ERRORS,
    },
    summary="Submit a scan for a floor plan",
)
async def submit_floorplan(
    request: Request,
    response: Response,
    owner: Owner,
    file: Annotated[UploadFile, File(description="Point cloud (PLY, LAS/LAZ, E57, XYZ/PTS, NPY) or a map image.")],
    input_kind: Annotated[
        Literal["pointcloud", "density", "occupancy"] | None,
        Form(description="What the file is; default: detected from its content."),
    ] = None,
    method: Annotated[
        Literal["full", "mcts", "dp", "classical"],
        Form(description="full: MCTS with refinement (the paper); mcts: no refinement; dp: greedy; classical."),
    ] = "full",
    iterations: Annotated[int | None, Form(ge=1, le=100_000, description="MCTS iterations (the paper's N).")] = None,
    seconds: Annotated[
        float | None, Form(gt=0, le=86_400, description="Wall-clock budget of the whole run, seconds.")
    ] = None,
    seed: Annotated[int, Form(ge=0, le=2**31 - 1)] = 0,
    refine: Annotated[bool, Form(description="Refine selected proposals by gradient descent.")] = True,
    search: Annotated[bool, Form(description="Run the MCTS search (false: greedy selection).")] = True,
    up_axis: Annotated[
        Literal["x", "y", "z", "-x", "-y", "-z"] | None, Form(description="Up axis of a point cloud; default z.")
    ] = None,
    units: Annotated[Literal["m", "cm", "mm", "ft", "in"], Form(description="Units of the input coordinates.")] = "m",
    resolution_m: Annotated[float | None, Form(gt=0, le=1, description="Map resolution, metres per pixel.")] = None,
    callback_url: Annotated[str | None, Form(max_length=2000, description="Webhook URL for job events.")] = None,
    callback_events: Annotated[
        str | None, Form(max_length=200, description="Comma-separated events; default succeeded,failed,canceled.")
    ] = None,
    idempotency_key: Annotated[str | None, Header(alias="Idempotency-Key")] = None,
) -> Any:
    """Queue MonteFloor on an upload; answers 202 with the job and its Location."""
    store, settings = _store(request), _settings(request)
    key = _idempotency_key(idempotency_key)
    url, events = _callback(callback_url, callback_events, settings)
    options = {
        "iterations": iterations or settings.mcts_iterations,
        "seconds": seconds if seconds is not None else settings.mcts_seconds,
        "seed": seed,
        "refine": refine,
        "search": search,
        "up_axis": up_axis,
        "units": units,
        "resolution_m": resolution_m,
        "input_kind": input_kind,
        "method": method,
    }
    new = NewJob(
        kind="floorplan",
        owner_id=owner,
        options=options,
        input_path="",
        input_name="",
        input_sha256="",
        input_bytes=0,
        idempotency_key=key,
        callback_url=url,
        callback_events=events,
    )
    folder = job_dir(settings, new.job_id) / "input"
    try:
        path, sha, size = await save_upload(file, folder, "scan", settings.max_upload_bytes)
        new.input_path, new.input_name, new.input_sha256, new.input_bytes = str(path), path.name, sha, size
        job = _replayed(store, new)
        if job is None:
            if store.count_unfinished(owner) >= settings.max_concurrent_jobs_per_key:
                raise ProblemError(
                    429,
                    f"this key already has {settings.max_concurrent_jobs_per_key} unfinished jobs (the limit); "
                    "wait for one to finish or cancel one",
                    headers={"Retry-After": str(RETRY_AFTER_S * 5)},
                )
            inspect_floorplan_input(path, input_kind, settings.max_points, settings.max_raster_pixels)
            try:
                job, created = store.create_job(new)
            except IdempotencyConflict as exc:
                raise ProblemError(422, str(exc), title=exc.title) from exc
            if created:
                _enqueue(request, store, job)
    except BaseException:
        shutil.rmtree(folder.parent, ignore_errors=True)
        raise
    if job.id != new.job_id:
        shutil.rmtree(folder.parent, ignore_errors=True)
        response.headers["Idempotent-Replayed"] = "true"
    _with_job_headers(response, request, job)
    return job_resource(job)


def _replayed(store: JobStore, new: NewJob) -> Job | None:
    """The job an earlier request with the same Idempotency-Key made; 422 when the request differs."""
    if new.idempotency_key is None:
        return None
    existing = store.job_by_idempotency_key(new.owner_id, new.idempotency_key)
    if existing is not None and existing.fingerprint != new.fingerprint():
        raise ProblemError(422, str(IdempotencyConflict.message), title=IdempotencyConflict.title)
    return existing


def _enqueue(request: Request, store: JobStore, job: Job) -> None:
    try:
        request.app.state.enqueue(job.id, job.kind)
    except Exception as exc:
        store.fail_unstarted(job.id, f"the job queue is unavailable: {exc}")
        raise ProblemError(503, "the job queue is unavailable; try again later", headers={"Retry-After": "30"}) from exc


@router.post(
    "/layout",
    status_code=202,
    response_model=JobResource,
    responses={**SUBMIT_ERRORS, **responses(501)},
    summary="Submit an image for a 3D layout (not available yet: 501 after validation)",
)
async def submit_layout(
    request: Request,
    owner: Owner,
    image: Annotated[UploadFile, File(description="RGB image (PNG, JPEG, WebP, TIFF).")],
    depth: Annotated[UploadFile | None, File(description="Optional depth image (16-bit PNG).")] = None,
    depth_scale: Annotated[float, Form(gt=0, le=100_000, description="Depth units per metre (1000: mm).")] = 1000.0,
    intrinsics: Annotated[
        str | None, Form(max_length=2000, description='JSON: {"fx","fy","cx","cy"} or a 3x3 matrix.')
    ] = None,
    iterations: Annotated[int | None, Form(ge=1, le=100_000)] = None,
    seconds: Annotated[float | None, Form(gt=0, le=86_400)] = None,
    seed: Annotated[int, Form(ge=0, le=2**31 - 1)] = 0,
    idempotency_key: Annotated[str | None, Header(alias="Idempotency-Key")] = None,
) -> Any:
    """Validate a layout request; the MonteRoom pipeline is not part of this release (501)."""
    settings = _settings(request)
    _idempotency_key(idempotency_key)
    _parse_intrinsics(intrinsics)
    folder = settings.storage_dir.resolve() / "tmp" / f"layout-{id(request)}"
    try:
        path, _, _ = await save_upload(image, folder, "image", settings.max_upload_bytes)
        width, height = image_size(path, settings.max_image_pixels)
        if depth is not None:
            depth_path, _, _ = await save_upload(depth, folder, "depth", settings.max_upload_bytes)
            if image_size(depth_path, settings.max_image_pixels, "depth image") != (width, height):
                raise InputError("the depth image must have the same size as the image")
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    raise ProblemError(501, "the layout pipeline (MonteRoom) is not available yet; the request itself is valid")


def _parse_intrinsics(raw: str | None) -> None:
    if raw is None:
        return
    try:
        value = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise ProblemError(422, f"intrinsics is not JSON: {exc}") from exc
    if isinstance(value, dict):
        if not all(isinstance(value.get(k), int | float) and value[k] > 0 for k in ("fx", "fy", "cx", "cy")):
            raise ProblemError(422, "intrinsics needs positive numbers fx, fy, cx, cy")
    elif not (
        isinstance(value, list)
        and len(value) == 3
        and all(isinstance(r, list) and len(r) == 3 and all(isinstance(v, int | float) for v in r) for r in value)
    ):
        raise ProblemError(422, "intrinsics must be an object {fx, fy, cx, cy} or a 3x3 matrix")


def _own_job(request: Request, job_id: str, owner: str) -> Job:
    job = _store(request).get_job(job_id, owner)
    if job is None:
        raise ProblemError(404, f"no job {job_id!r}")
    return job


@router.get("/jobs/{job_id}", response_model=JobResource, responses=responses(401, 404), name="get_job")
def get_job(request: Request, response: Response, job_id: str, owner: Owner) -> Any:
    """The job's status, stage, progress, message and links; Retry-After while unfinished."""
    job = _own_job(request, job_id, owner)
    if job.status not in TERMINAL:
        response.headers["Retry-After"] = str(RETRY_AFTER_S)
    return job_resource(job)


def _encode_cursor(seq: int) -> str:
    return base64.urlsafe_b64encode(f"s{seq}".encode()).decode().rstrip("=")


def _decode_cursor(cursor: str) -> int:
    try:
        raw = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)).decode()
        if not raw.startswith("s"):
            raise ValueError(raw)
        return int(raw[1:])
    except (ValueError, binascii.Error, UnicodeDecodeError) as exc:
        raise ProblemError(400, "the cursor is not one this API issued") from exc


@router.get("/jobs", response_model=JobList, responses=responses(400, 401))
def list_jobs(
    request: Request,
    response: Response,
    owner: Owner,
    limit: Annotated[int, Query(ge=1, le=100)] = 20,
    cursor: Annotated[str | None, Query(max_length=100, description="From a previous page's next_cursor.")] = None,
) -> Any:
    """The caller's jobs, newest first, one page at a time (keyset pagination)."""
    before = _decode_cursor(cursor) if cursor else None
    jobs = _store(request).list_jobs(owner, limit + 1, before)
    page, more = jobs[:limit], len(jobs) > limit
    next_cursor = _encode_cursor(page[-1].seq) if more else None
    next_url = str(request.url.include_query_params(cursor=next_cursor, limit=limit)) if next_cursor else None
    if next_url:
        response.headers["Link"] = f'<{next_url}>; rel="next"'
    return JobList(items=[job_resource(j) for j in page], next_cursor=next_cursor, next=next_url)


@router.delete(
    "/jobs/{job_id}",
    response_model=JobResource,
    responses={202: {"model": JobResource, "description": "Cancellation requested."}, **responses(401, 404, 409)},
)
def cancel_job(request: Request, job_id: str, owner: Owner) -> Any:
    """Cancel: a queued job is canceled at once (200); a running one stops at its next check (202)."""
    store = _store(request)
    before = _own_job(request, job_id, owner)
    if before.status in TERMINAL:
        raise ProblemError(409, f"the job already {before.status}")
    job = store.request_cancel(job_id, owner)
    assert job is not None
    if before.status == QUEUED and job.status == CANCELED:
        webhooks.enqueue_event(store, _settings(request), job, "job.canceled")
    status = 200 if job.status in TERMINAL else 202
    headers = {} if job.status in TERMINAL else {"Retry-After": str(RETRY_AFTER_S)}
    return JSONResponse(job_resource(job).model_dump(mode="json"), status_code=status, headers=headers)


def _job_file(request: Request, job: Job, relative: str) -> Path:
    path = (job_dir(_settings(request), job.id) / relative).resolve()
    if not path.is_file():
        raise ProblemError(410, "the file of this job is no longer stored")
    return path


@router.get(
    "/jobs/{job_id}/result",
    responses={
        200: {"content": {"application/geo+json": {}, "model/gltf-binary": {}}, "description": "The result."},
        **responses(400, 401, 404, 409, 410),
    },
    response_class=Response,
)
def get_result(
    request: Request,
    job_id: str,
    owner: Owner,
    format: Annotated[str | None, Query(max_length=20, description="geojson (floor plans) or glb (layouts).")] = None,
) -> Any:
    """The result of a succeeded job: GeoJSON for floor plans, glTF binary for layouts."""
    job = _own_job(request, job_id, owner)
    formats = RESULT_FORMATS[job.kind]
    chosen = format or next(iter(formats))
    if chosen not in formats:
        raise ProblemError(400, f"format {chosen!r} is not available for {job.kind} jobs; use {', '.join(formats)}")
    if job.status != "succeeded" or not job.result_name:
        headers = {} if job.status in TERMINAL else {"Retry-After": str(RETRY_AFTER_S)}
        raise ProblemError(409, f"the job is {job.status}; a result exists only once it succeeded", headers=headers)
    path = _job_file(request, job, job.result_name)
    return FileResponse(path, media_type=formats[chosen], filename=f"{job.id}.{chosen}")


@router.get(
    "/jobs/{job_id}/artifacts/{name}",
    responses={200: {"content": {"image/png": {}}, "description": "The artifact."}, **responses(401, 404, 410)},
    response_class=Response,
)
def get_artifact(request: Request, job_id: str, name: str, owner: Owner) -> Any:
    """A named artifact of a job (e.g. ``preview.png``)."""
    job = _own_job(request, job_id, owner)
    artifact = next((a for a in job.artifacts or [] if a["name"] == name), None)
    if artifact is None:
        raise ProblemError(404, f"job {job_id} has no artifact {name!r}")
    return FileResponse(_job_file(request, job, artifact["path"]), media_type=artifact["media_type"])


@router.get("/jobs/{job_id}/webhooks", response_model=DeliveryLog, responses=responses(401, 404))
def get_deliveries(request: Request, job_id: str, owner: Owner) -> Any:
    """The webhook delivery log of a job: every event and each attempt."""
    job = _own_job(request, job_id, owner)
    return DeliveryLog(items=webhooks.delivery_log(_store(request), job.id))


@router.get("/healthz", response_model=Health, responses=responses(503))
def healthz(request: Request) -> Any:
    """Liveness and database reachability."""
    try:
        with _store(request).engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception as exc:
        raise ProblemError(503, f"the database is unreachable: {type(exc).__name__}") from exc
    return Health(status="ok", database="ok", embedded=_settings(request).embedded)
