"""What the browser tests share: where Chromium and the screenshots are, an offline page."""

from __future__ import annotations

import shutil
from typing import Any
from urllib.parse import urlsplit

from tests.service.fixtures import REPO

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARTIFACTS = REPO / "artifacts" / "dashboard"
LOCAL_HOSTS = {"127.0.0.1", "localhost"}


class OfflinePage:
    """A page whose every request off localhost is aborted (and recorded), as on a lab
    network without Internet access."""

    def __init__(self, page: Any) -> None:
        self.page = page
        self.blocked: list[str] = []
        page.route("**/*", self._route)

    def _route(self, route: Any) -> None:
        url = route.request.url
        if urlsplit(url).scheme in {"http", "https"} and urlsplit(url).hostname not in LOCAL_HOSTS:
            self.blocked.append(url)
            route.abort()
        else:
            route.continue_()
