"""API-key authentication: ``Authorization: Bearer msk_...``; embedded mode may go key-less on localhost."""

from __future__ import annotations

import ipaddress
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from api.problems import ProblemError
from services.jobs.store import JobStore

bearer = HTTPBearer(auto_error=False, description="An API key from `montescan keys create`.")


def is_loopback(host: str | None) -> bool:
    if host in ("localhost",):
        return True
    try:
        return host is not None and ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def current_owner(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]
) -> str:
    """The owner id (API key id) of the request; 401 when it has no valid key."""
    store: JobStore = request.app.state.store
    if credentials is not None:
        key = store.authenticate(credentials.credentials)
        if key is None:
            raise ProblemError(401, "the API key is unknown or revoked", headers={"WWW-Authenticate": "Bearer"})
        return key.id
    client = request.client.host if request.client else None
    if request.app.state.anonymous_local and is_loopback(client):
        return request.app.state.local_owner
    raise ProblemError(
        401, "an API key is required (Authorization: Bearer <key>)", headers={"WWW-Authenticate": "Bearer"}
    )
