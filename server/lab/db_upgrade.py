"""In-place upgrades of older lab databases, run by ``Database.create_all`` before it checks the version.

Schema 1 -> 2: episodes may be "failed" (the recorder failed them). Only the CHECK constraint on
``episodes.status`` changes. PostgreSQL replaces the constraint; SQLite, which cannot alter a
constraint, rebuilds the table and copies every row. Either way in one transaction, with the
new ``schema_version`` written in it, so an interrupted upgrade leaves the old database as it was.
Only imports SQLAlchemy: ``server.lab.db`` passes in the tables.
"""

from __future__ import annotations

import logging
from typing import Any

from sqlalchemy import Engine, Table, inspect
from sqlalchemy.schema import CreateTable

log = logging.getLogger(__name__)
STATUS_CONSTRAINT = "episodestatus_values"


def stored_schema_version(engine: Engine) -> int | None:
    """The version in ``schema_version``, or None for a new database."""
    if not inspect(engine).has_table("schema_version"):
        return None
    with engine.connect() as connection:
        row = connection.exec_driver_sql("SELECT version FROM schema_version WHERE id = 1").first()
    return int(row[0]) if row is not None else None


def upgrade_schema(engine: Engine, episodes: Table, target_version: int) -> int | None:
    """Bring a schema-1 database to ``target_version`` (2); returns the version it upgraded from."""
    version = stored_schema_version(engine)
    if version != 1 or target_version != 2:
        return None  # new, current, or unknown (create_all refuses the unknown)
    statuses = ", ".join(f"'{value}'" for value in episodes.c.status.type.enums)  # type: ignore[attr-defined]
    if engine.dialect.name == "sqlite":
        _rebuild_sqlite(engine, episodes)
    else:
        with engine.begin() as connection:
            connection.exec_driver_sql(f"ALTER TABLE episodes DROP CONSTRAINT IF EXISTS {STATUS_CONSTRAINT}")
            connection.exec_driver_sql(
                f"ALTER TABLE episodes ADD CONSTRAINT {STATUS_CONSTRAINT} CHECK (status IN ({statuses}))"
            )
            connection.exec_driver_sql("UPDATE schema_version SET version = 2 WHERE id = 1")
    log.warning("lab database %s upgraded from schema 1 to 2 (episode status 'failed')", engine.url)
    return 1


def _rebuild_sqlite(engine: Engine, episodes: Table) -> None:
    old = {column["name"] for column in inspect(engine).get_columns("episodes")}
    columns = ", ".join(column.name for column in episodes.columns if column.name in old)
    create = str(CreateTable(episodes).compile(engine))
    raw = engine.raw_connection()
    try:
        driver: Any = raw.driver_connection  # a sqlite3.Connection
        previous = driver.isolation_level
        driver.isolation_level = None  # explicit BEGIN ... COMMIT: the DDL is inside the transaction
        cursor = driver.cursor()
        try:
            cursor.execute("BEGIN IMMEDIATE")
            try:
                cursor.execute("ALTER TABLE episodes RENAME TO episodes_schema1")
                cursor.execute(create)
                cursor.execute(f"INSERT INTO episodes ({columns}) SELECT {columns} FROM episodes_schema1")
                cursor.execute("DROP TABLE episodes_schema1")
                cursor.execute("UPDATE schema_version SET version = 2 WHERE id = 1")
                cursor.execute("COMMIT")
            except BaseException:
                cursor.execute("ROLLBACK")
                raise
        finally:
            cursor.close()
            driver.isolation_level = previous
    finally:
        raw.close()
