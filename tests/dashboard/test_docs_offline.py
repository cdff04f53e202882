"""Item 13 of issue 11: /docs renders with no network but the server itself."""

from __future__ import annotations

from typing import Any

import httpx

from tests.dashboard.browser import ARTIFACTS, OfflinePage
from tests.service.fixtures import Backend, Processes

TIMEOUT_MS = 60_000


def test_swagger_ui_renders_the_operations_offline(
    sqlite_backend: Backend, session_procs: Processes, offline_page: OfflinePage
) -> None:
    url = session_procs.server(sqlite_backend)
    html = httpx.get(f"{url}/docs", timeout=30).text
    assert "cdn" not in html.lower() and "/static-docs/swagger-ui-bundle.js" in html
    pg: Any = offline_page.page
    pg.goto(f"{url}/docs")
    submit = pg.locator(".opblock.opblock-post", has_text="/jobs").first
    submit.wait_for(timeout=TIMEOUT_MS)
    assert submit.is_visible()
    assert pg.locator(".opblock").count() >= 10  # every operation, not a blank page
    submit.locator(".opblock-summary").click()  # expand it: the request body schema renders
    pg.locator(".opblock-body").first.wait_for(timeout=TIMEOUT_MS)
    pg.screenshot(path=str(ARTIFACTS / "docs.png"))
    assert offline_page.blocked == []  # nothing was even tried off localhost

