"""Apply the Alembic migrations (``migrations/``) to a database."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config

from store.db import Database

MIGRATIONS_DIR = Path(__file__).resolve().parents[1] / "migrations"


def alembic_config(url: str) -> Config:
    """An Alembic config for ``url`` that needs no alembic.ini lookup."""
    config = Config(str(MIGRATIONS_DIR / "alembic.ini"))
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return config


def upgrade(database: Database, revision: str = "head") -> None:
    """Bring the schema to ``revision``. Safe to run from several processes at once: on SQLite
    the migration runs inside ``BEGIN IMMEDIATE``, on PostgreSQL under an advisory lock."""
    config = alembic_config(database.url)
    with database.write.begin() as connection:
        if not database.is_sqlite:
            connection.exec_driver_sql("SELECT pg_advisory_xact_lock(4242424242)")
        config.attributes["connection"] = connection
        command.upgrade(config, revision)
