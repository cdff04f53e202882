"""Dashboard tests reuse the service fixtures of the root conftest (real API server, worker,
SQLite file) and drive Debian's Chromium with Playwright (no browser download)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.dashboard.browser import ARTIFACTS, CHROMIUM, OfflinePage
from tests.service.fixtures import Processes, _sqlite_backend


@pytest.fixture(scope="module")
def module_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """An API server and one worker on a SQLite file of the module's own, stopped when the module
    ends: a worker left running on the session's shared database would run other tests' jobs
    (the no-heartbeats chaos run, the polling test's queued jobs)."""
    backend = _sqlite_backend(tmp_path_factory.mktemp("dashboard-db"))
    processes = Processes(logs=tmp_path_factory.mktemp("dashboard-procs"))
    try:
        url = processes.server(backend)
        processes.worker(backend, concurrency=1)
        yield url
    finally:
        processes.stop_all()
        backend.db.dispose()


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    playwright_api = pytest.importorskip("playwright.sync_api")
    if not Path(CHROMIUM).exists():
        pytest.fail(f"expected Debian's chromium at {CHROMIUM} (apt-get install chromium)")
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with playwright_api.sync_playwright() as p:
        launched = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield launched
        launched.close()


@pytest.fixture
def offline_page(browser: Any) -> Iterator[OfflinePage]:
    """A fresh browser context with no network but localhost; fails on a JavaScript error."""
    context = browser.new_context(viewport={"width": 1400, "height": 1100}, accept_downloads=True)
    offline = OfflinePage(context.new_page())
    errors: list[str] = []
    offline.page.on("pageerror", lambda error: errors.append(str(error)))
    yield offline
    context.close()
    assert not errors, errors  # no JavaScript exception on any page


@pytest.fixture
def page(offline_page: OfflinePage) -> Any:
    """The offline page itself (the dashboard needs nothing but its own server)."""
    return offline_page.page
