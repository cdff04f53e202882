"""The submit page's study form is built from GET /studies (engine.studies.STUDIES): its
options are the engine's studies, the fields a study sets itself are disabled, and a study
started from the form runs at the engine's values (the obstacles study at noise pi/540, not
the preset's pi/180 as the dashboard's own copy of the studies once did)."""

from __future__ import annotations

import math
from typing import Any

import httpx
import pytest

from engine.studies import STUDIES
from tests.dashboard.browser import ARTIFACTS
from tests.service.fixtures import Backend, Processes, wait_for

TIMEOUT_MS = 90_000


@pytest.fixture
def service(sqlite_backend: Backend, procs: Processes) -> str:
    """A server and a worker of this test only (stopped at its end: no worker left to run
    the next modules' jobs)."""
    url = procs.server(sqlite_backend)
    procs.worker(sqlite_backend, concurrency=1)
    return url


def test_the_study_form_offers_the_engine_studies_and_runs_them_as_defined(
    service: str, page: Any
) -> None:
    page.goto(f"{service}/#/new")
    form = page.locator("#study-form")
    options = form.locator("[name=study] option")
    wait_for(lambda: options.count() == len(STUDIES), timeout_s=30)
    assert [options.nth(i).get_attribute("value") for i in range(options.count())] == list(
        STUDIES)
    assert "thesis table 2" in options.nth(0).inner_text()
    method, particles = form.locator("[name=method]"), form.locator("[name=particles]")
    form.locator("[name=study]").select_option("particles")  # sweeps filter.particles
    assert particles.is_disabled() and method.is_enabled()
    form.locator("[name=study]").select_option("compare")  # sweeps filter.method
    assert method.is_disabled() and particles.is_enabled()
    form.locator("[name=study]").select_option("beyond")  # sets the method, not the particles
    assert method.is_disabled() and particles.is_enabled()
    assert form.locator("[name=repeats]").input_value() == str(STUDIES["beyond"].default_repeats)
    assert STUDIES["beyond"].description in form.locator(".study-description").inner_text()

    form.locator("[name=study]").select_option("obstacles")
    assert method.is_enabled() and particles.is_enabled()
    particles.fill("100")
    form.locator("[name=repeats]").fill("1")
    page.screenshot(path=str(ARTIFACTS / "study-form.png"))
    form.locator("button[type=submit]").click()
    page.wait_for_url("**/#/batches/*", timeout=TIMEOUT_MS)
    batch_id = int(page.url.rsplit("/", 1)[1])
    batch = httpx.get(f"{service}/batches/{batch_id}", timeout=30).json()
    assert batch["name"] == "study obstacles (bootstrap)" and batch["repeats"] == 1
    assert batch["sweep"] == STUDIES["obstacles"].as_sweep().sweep
    jobs = httpx.get(f"{service}/jobs", params={"batch": batch_id}, timeout=30).json()["items"]
    specs = [httpx.get(f"{service}/jobs/{j['id']}", timeout=30).json()["spec"] for j in jobs]
    assert sorted(len(s["scene"]["obstacles"]) for s in specs) == [1, 2, 3]  # resolved presets
    assert {s["scene"]["noise_std_rad"] for s in specs} == {math.pi / 540}  # the engine's value
    assert {s["filter"]["particles"] for s in specs} == {100}
    counts = page.locator(".counts")
    wait_for(lambda: "3 succeeded" in counts.inner_text(), timeout_s=120)
