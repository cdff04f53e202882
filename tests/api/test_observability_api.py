"""The 2-camera checks through the service: a real uvicorn server, a real worker, SQLite and
PostgreSQL. The summary carries the thesis' count check and the geometric one, /occlusions
serves the per-frame ``observable`` (JSON and CSV), the spec field is validated."""

from __future__ import annotations

import csv
import io
from typing import Any

import httpx
import pytest

from engine import RunSpec, run
from tests.service.fixtures import Backend, Processes, wait_status

CO_LOCATED: dict[str, Any] = {
    "scene": {
        "preset": "seed-cube",
        "frames": 20,
        "obstacles": [],
        "cameras": [{"position_m": [0.0, -15.0]}] * 4 + [{"position_m": [15.0, 0.0]}],
    },
    "filter": {"particles": 100},
    "seed": 2,
    "min_crossing_angle_deg": 5,
}
"""Four cameras at one point and one at 90 degrees behind a short wall that hides some
markers from it: those are seen by the four co-located cameras only (counted, not observable),
the others by both directions."""
CO_LOCATED["scene"]["obstacles"] = [{"start_m": [13.0, 0.0], "end_m": [13.0, 2.0]}]


def test_summary_and_occlusions_carry_both_checks(
    api: httpx.Client, clean: Backend, procs: Processes
) -> None:
    local = run(RunSpec.model_validate(CO_LOCATED))
    violations = local.summary["observability_violations"]
    observable = local.arrays["observable"]
    assert local.summary["hypothesis_holds"] and violations  # the scene's premise
    assert 0 < observable.sum() < observable.size

    response = api.post("/jobs", json=CO_LOCATED)
    assert response.status_code == 202, response.text
    job_id = response.json()["id"]
    assert api.get(f"/jobs/{job_id}").json()["spec"]["min_crossing_angle_deg"] == 5.0
    procs.worker(clean)
    assert wait_status(api, job_id)["status"] == "succeeded"

    result = api.get(f"/jobs/{job_id}/result").json()
    assert result["hypothesis_holds"] is True and result["hypothesis_violations"] == []
    assert result["observable_holds"] is False
    assert result["observability_violations"] == violations
    assert result["min_crossing_angle_deg"] == 5.0
    assert [m["unobservable_frames"] for m in result["markers"]] == [
        m["unobservable_frames"] for m in local.summary["markers"]
    ]

    occlusions = api.get(f"/jobs/{job_id}/occlusions").json()
    for m, marker in enumerate(occlusions["markers"]):
        assert marker["observable"] == observable[:, m].tolist()
        assert "cameras_not_seeing" in marker and "visible" in marker
    text = api.get(f"/jobs/{job_id}/occlusions?format=csv").text
    rows = list(csv.DictReader(io.StringIO(text)))
    assert len(rows) == 20 * 8
    assert list(rows[0])[:4] == ["frame", "marker", "cameras_not_seeing", "observable"]
    got = {(int(r["frame"]), int(r["marker"])): r["observable"] for r in rows}
    assert got == {
        (k, m + 1): "1" if observable[k, m] else "0"
        for k in range(20)
        for m in range(8)
    }

    schema = api.get("/openapi.json").json()["components"]["schemas"]
    fields = schema["ResultOut"]["properties"]
    assert "count check" in fields["hypothesis_holds"]["description"]
    assert {"observable_holds", "observability_violations", "min_crossing_angle_deg"} <= set(
        fields
    )
    assert "unobservable_frames" in schema["MarkerStats"]["properties"]


@pytest.mark.parametrize("value", [0, 90.5, "5", True])
def test_min_crossing_angle_is_validated_at_submission(
    api: httpx.Client, value: Any
) -> None:
    response = api.post("/jobs", json={**CO_LOCATED, "min_crossing_angle_deg": value})
    assert response.status_code == 422, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    errors = response.json()["errors"]
    assert [e["field"] for e in errors] == ["min_crossing_angle_deg"]
    assert errors[0]["pointer"] == "#/min_crossing_angle_deg"
    assert errors[0]["rule"] and errors[0]["message"]
