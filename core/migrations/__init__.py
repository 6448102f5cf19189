"""The database schema's versions, as Alembic migrations.

:func:`upgrade` brings any database to the newest schema; the API and every worker call it
at start-up, so a deployment upgrades itself. Processes that start at once take turns: on
PostgreSQL under an advisory lock, on SQLite under the write lock of one transaction.
New revision: ``alembic revision --autogenerate -m "what changed"`` from the repository root
(``alembic.ini``), then read the file it writes.
"""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import inspect, text
from sqlalchemy.engine import Connection, Engine

#: The first revision: the schema as it stood before migrations (a database created then
#: has the tables and no version table, and is stamped with it).
BASELINE = "0001"
#: pg_advisory_xact_lock key ("pano")
LOCK_KEY = 0x70616E6F


def alembic_config(connection: Connection | None = None) -> Config:
    config = Config()
    config.set_main_option("script_location", str(Path(__file__).parent))
    config.attributes["connection"] = connection
    return config


def head() -> str:
    return ScriptDirectory.from_config(alembic_config()).get_current_head()


def current(engine: Engine) -> str | None:
    with engine.connect() as connection:
        return MigrationContext.configure(connection).get_current_revision()


def upgrade(engine: Engine) -> None:
    """Migrate the database to :func:`head`, once however many processes call it at once."""
    with engine.begin() as connection:  # on SQLite: BEGIN IMMEDIATE (core.db), one at a time
        if connection.dialect.name == "postgresql":
            connection.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": LOCK_KEY})
        tables = set(inspect(connection).get_table_names())
        config = alembic_config(connection)
        if "jobs" in tables and "alembic_version" not in tables:
            command.stamp(config, BASELINE)
        command.upgrade(config, "head")
