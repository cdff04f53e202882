"""Fixtures for every test package: the shared data folder, and the real service components
(SQLite and PostgreSQL backends, uvicorn servers, worker subprocesses) from
``tests.service.fixtures``, used by tests/store, tests/api, tests/worker and tests/dashboard."""

from pathlib import Path

import pytest

from tests.service.fixtures import (  # noqa: F401
    api,
    api_urls,
    backend,
    clean,
    procs,
    session_procs,
    sqlite_backend,
)

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """``../shared`` beside the checkout: thesis, fixtures, real data."""
    if not SHARED.is_dir():
        pytest.fail(f"expected the shared data folder at {SHARED}")
    return SHARED
