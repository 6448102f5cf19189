"""Schemathesis against the service's own OpenAPI document: generated requests (a fixed
seed, a bounded number per operation) to every operation of the app in-process, the
embedded broker and SQLite beneath it. No answer may be a 5xx, and every answer must
conform to the document: a documented status code, content type and schema."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis import checks

from api.main import create_app
from core.config import Settings
from tests.service.conftest import KEYS, auth

EXAMPLES_PER_OPERATION = 10
CHECKS = [
    checks.status_code_conformance,
    checks.content_type_conformance,
    checks.response_schema_conformance,
]

DATA_DIR = Path(tempfile.mkdtemp(prefix="panoplan-schemathesis-"))
APP = create_app(Settings(data_dir=DATA_DIR / "data", api_keys=KEYS))
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)
CASES = {"count": 0}
pytestmark = pytest.mark.integration  # hundreds of requests: not part of the fast unit subset


@pytest.fixture(scope="module", autouse=True)
def report_cases():  # noqa: ANN201
    yield
    print(f"\nschemathesis: {CASES['count']} cases")


@schema.parametrize()
@settings(
    max_examples=EXAMPLES_PER_OPERATION,
    derandomize=True,
    deadline=None,
    suppress_health_check=list(HealthCheck),
    database=None,
)
def test_no_server_error_and_every_answer_as_documented(case) -> None:  # noqa: ANN001
    CASES["count"] += 1
    headers = {**(case.headers or {}), **auth()}
    response = case.call_and_validate(headers=headers, checks=CHECKS)
    # 503 is /readyz's documented answer here: no worker runs beside this app
    not_ready = case.path == "/readyz" and response.status_code == 503
    assert response.status_code < 500 or not_ready, (case.path, response.status_code, response.text)
