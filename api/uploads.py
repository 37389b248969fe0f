"""Streaming uploads to disk in chunks (never whole in memory), hashing and counting on the way."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

from fastapi import UploadFile

from services.errors import InputError, LimitExceeded

CHUNK = 1 << 20
_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def safe_name(filename: str | None, default: str) -> str:
    """A file name without folders or odd characters, keeping the suffix (the format hint)."""
    name = _SAFE.sub("_", Path(filename or "").name).strip("._") or default
    return name[-120:]


async def save_upload(upload: UploadFile, folder: Path, default_name: str, max_bytes: int) -> tuple[Path, str, int]:
    """Write an upload into ``folder``; returns (path, sha256 hex, bytes). LimitExceeded past ``max_bytes``."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / safe_name(upload.filename, default_name)
    digest, size = hashlib.sha256(), 0
    with path.open("wb") as out:
        while chunk := await upload.read(CHUNK):
            size += len(chunk)
            if size > max_bytes:
                out.close()
                path.unlink(missing_ok=True)
                raise LimitExceeded(f"the upload is larger than the limit of {max_bytes} bytes")
            digest.update(chunk)
            out.write(chunk)
    if size == 0:
        path.unlink(missing_ok=True)
        raise InputError(f"the uploaded file {upload.filename or default_name!r} is empty")
    return path, digest.hexdigest(), size
