"""Alembic's environment for the training database: the caller (db.TrainingDB) hands
over its connection; `alembic -x url=...` from a shell works too."""

from __future__ import annotations

from alembic import context
from sqlalchemy import create_engine

from server.training.db import Base

config = context.config
metadata = Base.metadata


def _run(connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=metadata,
        render_as_batch=connection.dialect.name == "sqlite",
    )
    with context.begin_transaction():
        context.run_migrations()


connection = config.attributes.get("connection")
if connection is not None:
    _run(connection)
else:
    url = context.get_x_argument(as_dictionary=True).get("url") or config.get_main_option(
        "sqlalchemy.url"
    )
    with create_engine(url).connect() as conn:
        _run(conn)
