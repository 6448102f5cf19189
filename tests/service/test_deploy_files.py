"""docker/ and docker-compose.yml cannot be built here (no Docker daemon): check what can be."""

from __future__ import annotations

import importlib
import re

import pytest

from tests.service.conftest import ROOT

yaml = pytest.importorskip("yaml")


def test_compose_runs_api_workers_redis_and_postgres_on_one_volume() -> None:
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    services = compose["services"]
    assert set(services) == {"api", "worker", "redis", "postgres"}
    for name in ("api", "worker"):
        env = services[name]["environment"]
        assert env["PANOPLAN_BROKER_URL"].startswith("redis://redis:")
        assert env["PANOPLAN_DATABASE_URL"].startswith("postgresql+psycopg2://")
        assert "data:/data" in services[name]["volumes"]
        assert (ROOT / services[name]["build"]["dockerfile"]).is_file()
        # No default keys: compose refuses to start until the operator sets them.
        assert env["PANOPLAN_API_KEYS"].startswith("${PANOPLAN_API_KEYS:?")
    assert "ports" not in services["worker"]  # workers scale: nothing to bind


def test_dockerfiles_start_what_exists() -> None:
    api = (ROOT / "docker" / "Dockerfile.api").read_text()
    worker = (ROOT / "docker" / "Dockerfile.worker").read_text()
    module, attr = re.search(r'"api\.main:(\w+)"', api).group(0).strip('"').split(":")
    assert callable(getattr(importlib.import_module(module), attr))
    assert "-A worker.celery_app worker --pool prefork" in worker
    assert importlib.import_module("worker.celery_app").celery_app.main == "panoplan"
    for text in (api, worker):
        assert "USER panoplan" in text and "OMP_NUM_THREADS=1" in text
