"""Dashboard tests reuse the service fixtures of the root conftest (real API server, worker,
SQLite file) and drive Debian's Chromium with Playwright (no browser download)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.dashboard.browser import ARTIFACTS, CHROMIUM, OfflinePage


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
