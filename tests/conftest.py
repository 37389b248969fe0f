"""Shared test configuration: real-server fixtures and the real-data folder.

Tests marked ``postgres`` or ``redis`` talk to real servers. Outside CI they skip with a
message naming the missing server; with ``CI=true`` a missing server fails the test.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path
from urllib.parse import urlparse

import pytest

ROOT = Path(__file__).resolve().parent.parent
REAL_DATA = ROOT.parent / "shared" / "real_data"
IN_CI = os.environ.get("CI", "").lower() == "true"

POSTGRES_URL = os.environ.get("MONTESCAN_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")
REDIS_URL = os.environ.get("MONTESCAN_TEST_REDIS_URL", "redis://127.0.0.1:6379/15")


def _reachable(url: str, default_port: int) -> bool:
    parsed = urlparse(url)
    try:
        with socket.create_connection((parsed.hostname or "127.0.0.1", parsed.port or default_port), timeout=1):
            return True
    except OSError:
        return False


def _need(name: str, url: str, default_port: int) -> None:
    if _reachable(url, default_port):
        return
    message = f"{name} is not answering at {url}"
    if IN_CI:
        pytest.fail(f"{message} (CI=true: server tests must run)")
    pytest.skip(message)


@pytest.fixture(autouse=True)
def _servers_for_markers(request: pytest.FixtureRequest) -> None:
    if request.node.get_closest_marker("postgres"):
        _need("PostgreSQL", POSTGRES_URL, 5432)
    if request.node.get_closest_marker("redis"):
        _need("Redis", REDIS_URL, 6379)
    if request.node.get_closest_marker("real_data") and not REAL_DATA.is_dir():
        pytest.skip(f"real data folder {REAL_DATA} is absent")


@pytest.fixture
def postgres_url() -> str:
    _need("PostgreSQL", POSTGRES_URL, 5432)
    return POSTGRES_URL


@pytest.fixture
def redis_url() -> str:
    _need("Redis", REDIS_URL, 6379)
    return REDIS_URL


@pytest.fixture
def real_data() -> Path:
    if not REAL_DATA.is_dir():
        pytest.skip(f"real data folder {REAL_DATA} is absent")
    return REAL_DATA
