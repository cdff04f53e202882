"""Dashboard tests reuse the service fixtures (real API server, worker, SQLite file)."""

from tests.service.fixtures import (  # noqa: F401
    procs,
    session_procs,
    sqlite_backend,
)
