"""RFC 9457 problem details: the one error shape of the API (``application/problem+json``)."""

from __future__ import annotations

import logging
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from services.errors import InputError, LimitExceeded, MonteScanError

PROBLEM_JSON = "application/problem+json"
log = logging.getLogger(__name__)


class InvalidParam(BaseModel):
    """One invalid part of a request, located by a JSON pointer into the request (form or query)."""

    pointer: str = Field(description="JSON pointer to the invalid member, e.g. '#/iterations'.")
    detail: str


class Problem(BaseModel):
    """An RFC 9457 problem details object."""

    type: str = Field("about:blank", description="URI reference naming the problem type.")
    title: str
    status: int
    detail: str | None = None
    instance: str | None = None
    errors: list[InvalidParam] | None = Field(None, description="Validation errors, one per invalid member.")


class ProblemError(Exception):
    """Raised by routes to answer with a problem (and optional headers)."""

    def __init__(self, status: int, detail: str, title: str | None = None, headers: dict[str, str] | None = None):
        super().__init__(detail)
        self.status, self.detail = status, detail
        self.title = title or HTTPStatus(status).phrase
        self.headers = headers or {}


def problem_response(
    request: Request,
    status: int,
    title: str,
    detail: str | None,
    headers: dict[str, str] | None = None,
    **extra: Any,
) -> JSONResponse:
    body = Problem(title=title, status=status, detail=detail, instance=request.url.path, **extra)
    return JSONResponse(
        body.model_dump(exclude_none=True, mode="json"), status_code=status, media_type=PROBLEM_JSON, headers=headers
    )


def _pointer(loc: tuple[Any, ...]) -> str:
    parts = [str(p) for p in loc[1:]] if loc and loc[0] in ("body", "query", "path", "header") else list(map(str, loc))
    return "#/" + "/".join(p.replace("~", "~0").replace("/", "~1") for p in parts)


def install(app: FastAPI) -> None:
    """Register the handlers that turn every error into problem+json."""

    @app.exception_handler(ProblemError)
    async def _problem(request: Request, exc: ProblemError) -> JSONResponse:
        return problem_response(request, exc.status, exc.title, exc.detail, exc.headers)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        status = exc.status_code
        detail = exc.detail if isinstance(exc.detail, str) else None
        return problem_response(request, status, HTTPStatus(status).phrase, detail, dict(exc.headers or {}))

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            InvalidParam(pointer=_pointer(tuple(e.get("loc", ()))), detail=str(e.get("msg", ""))) for e in exc.errors()
        ]
        detail = "; ".join(f"{e.pointer}: {e.detail}" for e in errors) or "the request is invalid"
        return problem_response(request, 422, "Validation failed", detail, errors=[e.model_dump() for e in errors])

    @app.exception_handler(LimitExceeded)
    async def _limit(request: Request, exc: LimitExceeded) -> JSONResponse:
        return problem_response(request, 413, exc.title, str(exc))

    @app.exception_handler(InputError)
    async def _input(request: Request, exc: InputError) -> JSONResponse:
        return problem_response(request, 422, exc.title, str(exc))

    @app.exception_handler(MonteScanError)
    async def _domain(request: Request, exc: MonteScanError) -> JSONResponse:
        return problem_response(request, 422, exc.title, str(exc))

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s", request.url.path)
        return problem_response(request, 500, "Internal Server Error", "an unexpected error occurred; it was logged")


def responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses=`` entries declaring problem+json for the given statuses."""
    return {s: {"model": Problem, "content": {PROBLEM_JSON: {}}, "description": HTTPStatus(s).phrase} for s in statuses}
