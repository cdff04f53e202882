"""The thesis' own numbers (its tables 2-5) are drawn over a batch only when every run is on one
of its planar presets (a real server and worker, Chromium): a particle sweep on seed-cube gets
table 3, the same sweep on the 3D lab-8-cams preset gets none (its scene is not the thesis')."""

from __future__ import annotations

from typing import Any

import httpx
import pytest

from tests.service.fixtures import wait_for

SWEEP = {"filter.particles": [100, 500]}  # two of table 3's columns


@pytest.fixture(scope="module")
def service(module_service: str) -> str:
    return module_service


def _batch(url: str, preset: str) -> int:
    body = {"name": f"particles on {preset}", "base": {"scene": {"preset": preset, "frames": 10},
                                                       "filter": {"method": "bootstrap"}},
            "sweep": SWEEP, "repeats": 1}
    answer = httpx.post(f"{url}/batches", json=body, timeout=30)
    assert answer.status_code == 202, answer.text
    batch_id = int(answer.json()["id"])
    wait_for(lambda: httpx.get(f"{url}/batches/{batch_id}", timeout=30).json()["done"],
             timeout_s=180)
    return batch_id


def _reference_shown(page: Any, url: str, batch_id: int) -> str:
    page.goto(f"{url}/#/batches/{batch_id}")
    plot = page.locator("#study-plot")
    wait_for(lambda: plot.get_attribute("data-points") == "2", timeout_s=60)
    return str(plot.get_attribute("data-reference"))


def test_thesis_numbers_only_over_a_batch_on_the_thesis_planar_presets(
    service: str, page: Any
) -> None:
    planar, lab = _batch(service, "seed-cube"), _batch(service, "lab-8-cams")
    assert httpx.get(f"{service}/batches/{planar}", timeout=30).json()["thesis_reference"]
    assert not httpx.get(f"{service}/batches/{lab}", timeout=30).json()["thesis_reference"]
    assert _reference_shown(page, service, planar) == "table 3"
    assert "thesis' own numbers" in page.locator(".thesis-note").inner_text()
    assert _reference_shown(page, service, lab) == ""
    assert "thesis" not in page.locator(".thesis-note").inner_text()
