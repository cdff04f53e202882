"""Engine and session factory.

SQLite: WAL, ``synchronous=FULL``, a long busy timeout, foreign keys on, and every write
transaction opened with ``BEGIN IMMEDIATE`` (a deferred read-then-write transaction fails at
once with "database is locked", ignoring the busy timeout). Reads use a second engine whose
transactions are plain ``BEGIN`` so they never queue behind writers. SQLite serves one host:
never put the file on a network filesystem; PostgreSQL is the multi-machine path.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine, make_url
from sqlmodel import Session


def normalise_url(url: str) -> str:
    """``postgresql://`` and ``postgres://`` mean psycopg 3 (the driver we ship)."""
    for prefix in ("postgres://", "postgresql://"):
        if url.startswith(prefix):
            return "postgresql+psycopg://" + url[len(prefix):]
    return url


def _sqlite_engine(url: str, busy_timeout_s: float, begin: str) -> Engine:
    parsed = make_url(url)
    if parsed.database and parsed.database != ":memory:":
        Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)
    engine = sa.create_engine(
        url,
        connect_args={"timeout": busy_timeout_s, "check_same_thread": False},
        pool_size=8,
        max_overflow=16,
        pool_pre_ping=False,
    )

    @sa.event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        # Let SQLAlchemy's "begin" event below issue BEGIN itself.
        dbapi_connection.isolation_level = None
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA synchronous=FULL")
        cursor.execute(f"PRAGMA busy_timeout={int(busy_timeout_s * 1000)}")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.close()

    @sa.event.listens_for(engine, "begin")
    def _on_begin(connection: Connection) -> None:
        connection.exec_driver_sql(begin)

    return engine


TRANSIENT_ERRORS: tuple[type[sa.exc.SQLAlchemyError], ...] = (
    sa.exc.OperationalError,  # locked, disk full, read-only file, connection refused or dropped
    sa.exc.InterfaceError,  # a connection closed under us
    sa.exc.InternalError,  # PostgreSQL: a read-only transaction (standby), admin shutdown
    sa.exc.TimeoutError,  # no pooled connection in time
    sa.exc.DisconnectionError,
)
"""Database errors that say nothing about the statement: the same write may succeed later."""


def is_transient(error: sa.exc.SQLAlchemyError) -> bool:
    """Whether retrying the same write later can succeed (storage or connection trouble), as
    opposed to a write the database will always refuse (a constraint, a value it cannot hold)."""
    if isinstance(error, sa.exc.DBAPIError) and error.connection_invalidated:
        return True
    return isinstance(error, TRANSIENT_ERRORS)


def error_message(error: BaseException) -> str:
    """A database error's own message, one line, without SQLAlchemy's statement dump."""
    original = getattr(error, "orig", None)
    text = str(original if original is not None else error).strip()
    return text.splitlines()[0] if text else type(error).__name__


class Database:
    """The write and read engines of one database URL."""

    def __init__(self, url: str, *, busy_timeout_s: float = 60.0) -> None:
        self.url = normalise_url(url)
        self.is_sqlite = self.url.startswith("sqlite")
        if self.is_sqlite:
            self.write = _sqlite_engine(self.url, busy_timeout_s, "BEGIN IMMEDIATE")
            self.read = _sqlite_engine(self.url, busy_timeout_s, "BEGIN")
        else:
            self.write = sa.create_engine(
                self.url, pool_pre_ping=True, pool_size=10, max_overflow=40
            )
            self.read = self.write

    @contextmanager
    def writing(self) -> Iterator[Connection]:
        """A write transaction (``BEGIN IMMEDIATE`` on SQLite), committed on success."""
        with self.write.begin() as connection:
            yield connection

    @contextmanager
    def reading(self) -> Iterator[Connection]:
        """A read-only transaction (one snapshot), rolled back at the end."""
        with self.read.connect() as connection, connection.begin() as transaction:
            yield connection
            transaction.rollback()

    @contextmanager
    def session(self) -> Iterator[Session]:
        """An ORM session on the read engine, for read-only use."""
        with Session(self.read) as session:
            yield session

    def ping(self) -> bool:
        """Whether the database answers."""
        try:
            with self.read.connect() as connection:
                connection.exec_driver_sql("SELECT 1")
        except sa.exc.SQLAlchemyError:
            return False
        return True

    def dispose(self) -> None:
        """Close every pooled connection."""
        self.write.dispose()
        if self.read is not self.write:
            self.read.dispose()
