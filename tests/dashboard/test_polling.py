"""The dashboard's polling stops when its view is left, also when a poll's answer is still on
its way at that moment (it used to re-arm the timer after ``clearTimers()``)."""

from __future__ import annotations

import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
import pytest

from tests.service.fixtures import TINY_JOB, Processes, _sqlite_backend

TIMEOUT_MS = 90_000


def _pump_until(page: Any, predicate: Any, timeout_s: float = 60.0) -> None:
    """Let the page run (its events reach our handlers) until ``predicate()`` holds."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s} s waiting for {predicate}")
        page.wait_for_timeout(50)


@dataclass(frozen=True)
class View:
    """A view that polls, and where the test goes when it leaves it."""

    hash: str
    polls: str
    """The path it polls."""
    shown: str
    """A selector whose text says "queued" once the view has drawn its first answer."""
    leave_to: str
    leave_polls: str
    """The path the next view polls, and how often it must have polled after the leave (at
    its period, time for several of the left view's polls had it gone on)."""
    leave_polls_count: int


def _views(job_id: int, batch_id: int) -> dict[str, View]:
    return {
        "job": View(f"#/jobs/{job_id}", f"/jobs/{job_id}", ".status", "#/", "/jobs", 3),
        "batch": View(f"#/batches/{batch_id}", f"/batches/{batch_id}", ".counts", "#/", "/jobs",
                      3),
        "jobs list": View("#/", "/jobs", "#jobs-table .status", f"#/jobs/{job_id}",
                          f"/jobs/{job_id}", 6),
    }


@pytest.mark.parametrize("name", ["job", "batch", "jobs list"])
def test_leaving_a_view_with_a_poll_in_flight_stops_its_polling(
    tmp_path: Path, procs: Processes, page: Any, name: str
) -> None:
    # A database of its own: the session's shared SQLite has workers of other tests on it, which
    # would run these jobs. No worker here: the jobs stay queued and their views poll on.
    backend = _sqlite_backend(tmp_path)
    url = procs.server(backend)
    job_id = httpx.post(f"{url}/jobs", json=TINY_JOB, timeout=30).json()["id"]
    batch_id = httpx.post(f"{url}/batches", json={"base": TINY_JOB, "sweep": {"seed": [1, 2]}},
                          timeout=30).json()["id"]
    view = _views(job_id, batch_id)[name]
    requests: list[str] = []
    page.on("request", lambda request: requests.append(urlsplit(request.url).path))

    held: list[Any] = []
    holding = {"on": False}

    def hold_or_pass(route: Any) -> None:
        if holding["on"] and urlsplit(route.request.url).path == view.polls:
            held.append(route)
        else:
            route.continue_()

    page.route(re.compile(r".*/(jobs|batches)(/[0-9]+)?(\?.*)?$"), hold_or_pass)
    page.goto(f"{url}/{view.hash}")
    page.locator(view.shown).filter(has_text="queued").first.wait_for(timeout=TIMEOUT_MS)

    def polls(path: str, since: int = 0) -> int:
        return sum(1 for r in requests[since:] if r == path)

    _pump_until(page, lambda: polls(view.polls) >= 2)  # it polls while shown
    holding["on"] = True
    _pump_until(page, lambda: bool(held))  # a poll is in flight, its answer held back
    page.evaluate(f"location.hash = {view.leave_to!r}")
    left_at = len(requests)
    holding["on"] = False
    held[0].continue_()  # the answer arrives after the view was left

    _pump_until(page, lambda: polls(view.leave_polls, left_at) >= view.leave_polls_count,
                timeout_s=90)
    after = [r for r in requests[left_at:] if r == view.polls or r.startswith(view.polls + "/")]
    if view.polls == "/jobs":  # the job view asks for /jobs/{id}: only the list itself counts
        after = [r for r in after if r == "/jobs"]
    assert after == [], f"the left view ({name}) went on polling: {after}"
