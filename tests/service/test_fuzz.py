"""Fuzz the API from ``openapi.yaml`` (schemathesis, in-process ASGI): no 5xx, every error is problem+json."""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import response_schema_conformance

from api.app import create_app
from tests.conftest import ROOT
from tests.service.conftest import FAST, Backend

MAX_EXAMPLES = 15


schema = schemathesis.openapi.from_path(ROOT / "openapi.yaml")
APP: dict = {}


@pytest.fixture(scope="module", autouse=True)
def fuzzed_app(tmp_path_factory: pytest.TempPathFactory):
    """The app under test, over a fresh embedded backend; the schema's requests go to it in-process."""
    storage = tmp_path_factory.mktemp("fuzz")
    backend = Backend("embedded", {"storage_dir": str(storage), "embedded": "true", **FAST})
    store = backend.store()
    _, token = store.create_key("fuzz")
    app = create_app(backend.settings(max_upload_bytes=200_000), store, lambda job_id, kind: None)
    APP["app"], APP["token"], APP["statuses"] = app, token, []
    yield app
    statuses = APP["statuses"]
    assert any(200 <= s < 300 for s in statuses) and any(s == 422 for s in statuses), sorted(set(statuses))
    store.engine.dispose()


@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
def test_api_never_5xx_and_errors_are_problems(case) -> None:
    for headers in ({"Authorization": f"Bearer {APP['token']}"}, {}):
        response = case.call(headers=headers, app=APP["app"])
        APP["statuses"].append(response.status_code)
        assert response.status_code < 500, f"{case.method} {case.path}: {response.status_code} {response.text[:300]}"
        if response.status_code >= 400:
            content_type = response.headers.get("content-type", [""])
            content_type = content_type[0] if isinstance(content_type, list) else content_type
            assert content_type.startswith("application/problem+json"), f"{response.status_code}: {content_type}"
            body = response.json()
            assert body["status"] == response.status_code and body["title"]
        case.validate_response(response, checks=[response_schema_conformance])
