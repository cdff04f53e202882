"""The submit form sends a method only the filter fields it takes, read from the service's
/openapi.json (one filter schema per method): an EKF job from the form is accepted although
the form always has a particle count, and its stored spec has no particles."""

from __future__ import annotations

from typing import Any

import httpx
import pytest

from engine.spec import METHOD_FIELDS
from tests.service.fixtures import Backend, Processes

TIMEOUT_MS = 90_000


@pytest.fixture
def service(sqlite_backend: Backend, procs: Processes) -> str:
    """A server of this test only; no worker (the jobs just queue)."""
    return procs.server(sqlite_backend)


@pytest.mark.parametrize("method", ["ekf", "sis"])
def test_the_job_form_sends_the_fields_the_method_takes(
    service: str, page: Any, method: str
) -> None:
    page.goto(f"{service}/#/new")
    form = page.locator("#job-form")
    form.locator("[name=method]").select_option(method)
    form.locator("[name=particles]").fill("300")
    form.locator("[name=resampling]").select_option("systematic")
    form.locator("[name=name]").fill(f"form {method}")
    form.locator("button[type=submit]").click()
    page.wait_for_url("**/#/jobs/*", timeout=TIMEOUT_MS)
    job_id = int(page.url.rsplit("/", 1)[1])
    spec = httpx.get(f"{service}/jobs/{job_id}", timeout=30).json()["spec"]
    assert spec["filter"]["method"] == method
    assert set(spec["filter"]) == METHOD_FIELDS[method]
    if method == "ekf":
        assert "particles" not in spec["filter"] and "resampling" not in spec["filter"]
    else:  # a particle method still gets the form's particles and resampling
        assert spec["filter"]["particles"] == 300
        assert spec["filter"]["resampling"] == "systematic"
