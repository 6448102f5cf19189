"""The database schema's migrations (core.migrations): they build exactly the models' schema,
adopt a database made before them, and run once when several processes start together."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import create_engine, inspect, select

from core import migrations
from core.db import Base, Job, get_engine, session_scope
from core.transitions import new_job
from tests.service.conftest import Database

ROOT = Path(__file__).resolve().parents[2]


def _differences(engine) -> list:  # noqa: ANN001
    with engine.connect() as connection:
        return compare_metadata(MigrationContext.configure(connection), Base.metadata)


def test_the_migrations_build_the_models_schema(database: Database) -> None:
    engine = get_engine(database.url)  # migrates
    assert migrations.current(engine) == migrations.head()
    assert _differences(engine) == [], "a model changed without a migration"


def test_downgrade_and_upgrade_again(tmp_path: Path) -> None:
    engine = get_engine(f"sqlite:///{tmp_path / 'db.sqlite'}")
    with engine.begin() as connection:
        command.downgrade(migrations.alembic_config(connection), "base")
    assert set(inspect(engine).get_table_names()) == {"alembic_version"}
    migrations.upgrade(engine)
    assert migrations.current(engine) == migrations.head() and _differences(engine) == []


def test_a_database_made_before_migrations_is_adopted_with_its_jobs(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'old.sqlite'}"
    old = create_engine(url)
    Base.metadata.create_all(old)  # how the schema was made before it had versions
    with old.begin() as connection:
        connection.execute(Job.__table__.insert(), [_row("kept")])
    old.dispose()
    engine = get_engine(url)
    assert migrations.current(engine) == migrations.head()
    with session_scope(url) as session:
        assert session.execute(select(Job.id)).scalars().all() == ["kept"]


def _row(job_id: str) -> dict:
    job = new_job(job_id, "alice", "incremental", {}, None)
    columns = {column.name for column in Job.__table__.columns}
    row = {name: getattr(job, name) for name in columns if getattr(job, name) is not None}
    return {**row, "progress": 0.0, "generation": 0, "redispatches": 0, "webhook_sent": False,
            "webhook_attempts": 0}  # fmt: skip


@pytest.mark.parametrize("n", [4])
def test_processes_starting_together_migrate_once(database: Database, n: int) -> None:
    code = (
        "import sys; from core.db import get_engine; from core import migrations; "
        "print(migrations.current(get_engine(sys.argv[1])))"
    )
    processes = [
        subprocess.Popen(
            [sys.executable, "-c", code, database.url],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(n)
    ]
    results = [process.communicate(timeout=120) for process in processes]
    assert all(p.returncode == 0 for p in processes), [err for _, err in results]
    assert [out.strip() for out, _ in results] == [migrations.head()] * n
    engine = get_engine(database.url)
    with engine.connect() as connection:
        versions = connection.exec_driver_sql("SELECT version_num FROM alembic_version").all()
    assert versions == [(migrations.head(),)]
