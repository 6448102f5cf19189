"""Alembic's entry point: migrate the connection core.migrations.upgrade hands over, or,
run from the command line, the database of the service's settings."""

from __future__ import annotations

from alembic import context
from sqlalchemy import create_engine

from core.db import Base

connection = context.config.attributes.get("connection")


def run(connection) -> None:  # noqa: ANN001 - a SQLAlchemy Connection
    context.configure(
        connection=connection,
        target_metadata=Base.metadata,
        # SQLite cannot ALTER most things: Alembic rebuilds the table instead.
        render_as_batch=connection.dialect.name == "sqlite",
        compare_type=True,
    )
    with context.begin_transaction():
        context.run_migrations()


if connection is not None:
    run(connection)
else:
    from core.config import get_settings

    with create_engine(get_settings().resolved_database_url).connect() as own:
        run(own)
        own.commit()
