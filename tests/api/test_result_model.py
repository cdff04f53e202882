"""GET /jobs/{id}/result through a real uvicorn server on SQLite and PostgreSQL (issue 12
item 4): its OpenAPI schema is the engine's ``RunSummary``, a smoothed result carries the
nested ``smoothed`` object, and a summary stored before the typed model (flat ``smoothed_*``
keys, none of the later fields) is still served, in the current form, by the result, the
dashboard overview and the figures."""

from __future__ import annotations

import json
from typing import Any

import httpx

from engine import RunSpec, run
from engine.summary import RunSummary
from store import queue
from store.arrays import encode_all
from tests.engine.test_summary import legacy
from tests.service.fixtures import Backend, Processes, wait_status

SMOOTHED_JOB: dict[str, Any] = {
    "scene": {"preset": "seed-cube", "frames": 15},
    "filter": {"particles": 100, "smoother": "ffbsi", "smoother_trajectories": 10},
    "seed": 4,
    "cloud_particles": 0,
}
RUNTIMES = ("simulation_runtime_s", "filter_runtime_s", "runtime_s", "smoother_runtime_s")


def _resolve(schema: dict[str, Any], node: dict[str, Any]) -> dict[str, Any]:
    ref = node.get("$ref")
    return node if ref is None else schema["components"]["schemas"][ref.rsplit("/", 1)[1]]


def test_the_result_schema_is_the_engine_model(api: httpx.Client) -> None:
    schema = api.get("/openapi.json").json()
    ok = schema["paths"]["/jobs/{job_id}/result"]["get"]["responses"]["200"]
    content = ok["content"]["application/json"]["schema"]  # a run's, or a repair job's
    branches = [_resolve(schema, s) for s in content.get("anyOf", [content])]
    assert {b["title"] for b in branches} == {"ResultOut", "RepairResultOut"}
    result = next(b for b in branches if b["title"] == "ResultOut")
    engine = RunSummary.model_json_schema(mode="serialization")
    assert set(result["properties"]) == set(engine["properties"]) | {"job_id"}
    assert result["additionalProperties"] is False  # not extra="allow": every field named
    markers = _resolve(schema, result["properties"]["markers"]["items"])
    assert set(markers["properties"]) == set(engine["$defs"]["MarkerStats"]["properties"])
    assert markers["patternProperties"] == engine["$defs"]["MarkerStats"]["patternProperties"]
    smoothed = markers["properties"]["smoothed"]["anyOf"]
    nested = _resolve(schema, next(s for s in smoothed if "$ref" in s))
    assert {"mean_error_mm", "rmse_mm"} <= set(nested["properties"])
    assert "^p_within_[0-9.eE+-]+mm$" in nested["patternProperties"]


def test_a_smoothed_result_has_the_nested_object(
    api: httpx.Client, clean: Backend, procs: Processes
) -> None:
    local = run(RunSpec.model_validate(SMOOTHED_JOB)).summary
    job_id = api.post("/jobs", json=SMOOTHED_JOB).json()["id"]
    procs.worker(clean)
    assert wait_status(api, job_id)["status"] == "succeeded"
    served = api.get(f"/jobs/{job_id}/result").json()
    assert served.pop("job_id") == job_id
    for key in RUNTIMES:
        served.pop(key), local.pop(key)
    assert served == local  # the worker's run is the local one, through the typed model
    row = served["markers"][0]
    assert set(row["smoothed"]) == {"mean_error_mm", "std_error_mm", "max_error_mm", "rmse_mm",
                                    "p_within_100mm"}
    assert "p_within_100mm" in row and "smoothed_mean_error_mm" not in row


def test_a_summary_stored_before_the_model_is_still_served(
    api: httpx.Client, clean: Backend
) -> None:
    result = run(RunSpec.model_validate(SMOOTHED_JOB))
    job_id = api.post("/jobs", json=SMOOTHED_JOB).json()["id"]
    lease = queue.claim(clean.db, "old-worker", lease_s=30)
    assert lease is not None and lease.job_id == job_id
    old = json.loads(json.dumps(legacy(result.summary)))
    assert queue.complete(clean.db, lease, old, encode_all(result.arrays))

    served = api.get(f"/jobs/{job_id}/result")
    assert served.status_code == 200, served.text
    body = served.json()
    now = result.summary
    assert body["markers"][0]["smoothed"] == now["markers"][0]["smoothed"]
    assert "smoothed_mean_error_mm" not in body["markers"][0]
    assert body["markers"][0]["p_within_100mm"] == now["markers"][0]["p_within_100mm"]
    assert body["observable_holds"] is None and body["consistency"] is None  # not stored then
    overview = api.get(f"/jobs/{job_id}/overview").json()["summary"]
    assert overview["markers"][0]["smoothed"] == now["markers"][0]["smoothed"]
    figure = api.get(f"/jobs/{job_id}/figures/errors.png")
    assert figure.status_code == 200 and figure.content.startswith(b"\x89PNG")
