"""Service test fixtures (shared with tests/store, tests/api, tests/worker)."""

from tests.service.fixtures import (  # noqa: F401
    api,
    api_urls,
    backend,
    clean,
    procs,
    session_procs,
    sqlite_backend,
)
