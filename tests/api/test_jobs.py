"""Every /jobs endpoint through HTTP on a real uvicorn server, on SQLite and PostgreSQL."""

from __future__ import annotations

import csv
import io
import math
from typing import Any

import httpx
import numpy as np

from engine import RunSpec, run
from engine.presets import PRESETS
from engine.spec import method_fields
from tests.service.fixtures import TINY_JOB, Backend, Processes, wait_status

PROBLEM = "application/problem+json"


def _submit(api: httpx.Client, body: dict[str, Any] | None = None, **kwargs: Any) -> int:
    response = api.post("/jobs", json=body or TINY_JOB, **kwargs)
    assert response.status_code == 202, response.text
    return int(response.json()["id"])


def _problem(response: httpx.Response, status: int) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body: dict[str, Any] = response.json()
    assert body["status"] == status and body["title"] and "type" in body
    assert "Traceback" not in response.text
    return body


def test_submit_answers_202_with_location_and_the_job_is_queued(api: httpx.Client) -> None:
    response = api.post("/jobs", json={**TINY_JOB, "name": "tiny"})
    assert response.status_code == 202
    body = response.json()
    assert body["status"] == "queued"
    assert response.headers["location"] == f"/jobs/{body['id']}"
    job = api.get(response.headers["location"]).json()
    assert job["status"] == "queued" and job["name"] == "tiny"
    assert job["attempts"] == 0 and job["progress"] == 0.0 and job["error"] is None
    assert job["created_at"].endswith("Z") or job["created_at"].endswith("+00:00")
    assert job["spec"]["scene"]["frames"] == 20 and len(job["spec"]["scene"]["cameras"]) == 5
    assert job["work_units"] == 200 * 8 * 5 * 20 + 8 * 5 * 3 * 20  # likelihood + occlusion
    for path in ("result", "errors", "occlusions", "trajectories", "ess"):
        assert "queued" in _problem(api.get(f"/jobs/{body['id']}/{path}"), 409)["detail"]


def test_a_job_runs_and_serves_its_result_and_series(
    api: httpx.Client, clean: Backend, procs: Processes
) -> None:
    job_id = _submit(api)
    procs.worker(clean)
    job = wait_status(api, job_id)
    assert job["status"] == "succeeded", job
    assert job["progress"] == 1.0 and job["attempts"] == 1 and job["finished_at"]

    clean_run = run(RunSpec.model_validate(TINY_JOB))
    result = api.get(f"/jobs/{job_id}/result").json()
    assert result["job_id"] == job_id
    assert len(result["markers"]) == 8
    for got, want in zip(result["markers"], clean_run.summary["markers"], strict=True):
        for key in ("mean_error_mm", "std_error_mm", "max_error_mm", "rmse_mm",
                    "p_within_100mm", "posterior_mass_within_100mm", "max_occluded_cameras"):
            assert got[key] == want[key], key
    assert result["hypothesis_holds"] == clean_run.summary["hypothesis_holds"]
    assert result["hypothesis_violations"] == clean_run.summary["hypothesis_violations"]
    assert result["runtime_s"] > 0

    errors = api.get(f"/jobs/{job_id}/errors").json()
    assert (errors["frame_count"], errors["marker_count"]) == (20, 8)
    want = clean_run.arrays["errors_mm"].astype(np.float32)
    got = np.array([m["errors_mm"] for m in errors["markers"]], dtype=np.float32).T
    np.testing.assert_array_equal(got, want)

    for request in (api.get(f"/jobs/{job_id}/errors?format=csv"),
                    api.get(f"/jobs/{job_id}/errors", headers={"Accept": "text/csv"})):
        assert request.headers["content-type"].startswith("text/csv")
        rows = list(csv.DictReader(io.StringIO(request.text)))
        assert len(rows) == 20 * 8
        assert rows[9] == {"frame": "1", "marker": "2", "error_mm": rows[9]["error_mm"]}
        assert math.isclose(float(rows[9]["error_mm"]), float(want[1, 1]), rel_tol=1e-6)

    occ = api.get(f"/jobs/{job_id}/occlusions").json()
    assert occ["camera_count"] == 5
    marker = occ["markers"][0]
    assert marker["cameras_not_seeing"] == clean_run.arrays["cameras_not_seeing"][:, 0].tolist()
    assert marker["visible"] == clean_run.arrays["visible"][:, 0, :].tolist()
    occ_csv = list(csv.DictReader(io.StringIO(
        api.get(f"/jobs/{job_id}/occlusions?format=csv").text)))
    assert occ_csv[0]["camera_1_visible"] in ("0", "1") and "camera_5_occluded" in occ_csv[0]

    traj = api.get(f"/jobs/{job_id}/trajectories").json()
    np.testing.assert_array_equal(
        np.array(traj["markers"][2]["estimates_m"], dtype=np.float32),
        clean_run.arrays["estimates_m"][:, 2, :].astype(np.float32))
    assert "truth_x_m" in api.get(f"/jobs/{job_id}/trajectories?format=csv").text.splitlines()[0]

    ess = api.get(f"/jobs/{job_id}/ess").json()
    assert len(ess["markers"][0]["ess"]) == 20
    assert isinstance(ess["markers"][0]["resampled"][0], bool)
    assert api.get(f"/jobs/{job_id}/ess?format=csv").text.startswith(
        "frame,marker,ess,resampled,degenerate\n")


def test_nan_is_null_in_json_and_empty_in_csv(
    api: httpx.Client, clean: Backend, procs: Processes
) -> None:
    """A recording with truth missing on some frames: no error there."""
    spec = RunSpec.model_validate(TINY_JOB)
    truth = run(spec).arrays["truth_m"]
    from engine.measurement import simulate_capture  # noqa: F401  (the engine makes bearings)

    bearings = run(spec).arrays["bearings_rad"]
    truth_list: list[Any] = truth.tolist()
    truth_list[3] = [[None, None]] * truth.shape[1]
    body = {
        "scene": {"cameras": RunSpec.model_validate(TINY_JOB).scene.model_dump()["cameras"],
                  "recording": {"bearings_rad": np.where(np.isnan(bearings), None, bearings)
                                .tolist(), "truth_m": truth_list}},
        "filter": {"particles": 100}, "seed": 2,
    }
    job_id = _submit(api, body)
    procs.worker(clean)
    assert wait_status(api, job_id)["status"] == "succeeded"
    errors = api.get(f"/jobs/{job_id}/errors").json()
    assert errors["markers"][0]["errors_mm"][3] is None
    assert errors["markers"][0]["errors_mm"][2] is not None
    lines = api.get(f"/jobs/{job_id}/errors?format=csv").text.splitlines()
    assert lines[1 + 3 * 8] == "3,1,"


def test_invalid_specs_are_422_problems_naming_the_field(api: httpx.Client) -> None:
    cases = [
        ({**TINY_JOB, "filter": {"particles": 0}}, "filter.particles", "greater_than"),
        ({**TINY_JOB, "scene": {"preset": "seed-cube", "frames": 1}}, "scene.frames",
         "greater_than_equal"),
        ({**TINY_JOB, "scene": {"preset": "nope"}}, "scene.preset", "value_error"),
        ({**TINY_JOB, "filter": {"method": "magic"}}, "filter.method", "literal_error"),
        ({**TINY_JOB, "scene": {"preset": "seed-cube", "body": {"kind": "cube", "edge_m": -1}}},
         "scene.body.edge_m", "greater_than"),
        ({**TINY_JOB, "seed": -1}, "seed", "greater_than_equal"),
        ({**TINY_JOB, "bogus": 1}, "bogus", "extra_forbidden"),
        ({"filter": {}}, "scene", "missing"),
        ({**TINY_JOB, "radii_mm": [100, -5]}, "radii_mm[1]", "greater_than"),
    ]
    for body, field, rule in cases:
        problem = _problem(api.post("/jobs", json=body), 422)
        fields = {(e["field"], e["rule"]) for e in problem["errors"]}
        assert (field, rule) in fields, (body, problem)
        assert field in problem["detail"]
    problem = _problem(api.post("/jobs", content=b"{not json",
                                headers={"content-type": "application/json"}), 400)
    assert problem["detail"].startswith("request body is not valid JSON")
    assert api.get("/jobs").json()["items"] == []


def test_not_found_and_bad_ids(api: httpx.Client) -> None:
    for path in ("/jobs/999", "/jobs/999/result", "/jobs/999/errors", "/batches/999"):
        assert "999" in _problem(api.get(path), 404)["detail"]
    _problem(api.post("/jobs/999/cancel"), 404)
    assert _problem(api.get("/jobs/abc"), 422)["errors"][0]["field"] == "path.job_id"
    _problem(api.get("/nowhere"), 404)
    _problem(api.get(f"/jobs/{2**31 - 1}"), 404)  # ids are 32-bit on PostgreSQL
    _problem(api.get(f"/jobs/{2**31}"), 422)
    assert api.get("/jobs", params={"cursor": "9999999999"}).json()["items"] == []
    _problem(api.delete("/jobs/1"), 405)


def test_cancel_a_queued_job_at_once_and_a_finished_one_is_409(
    api: httpx.Client, clean: Backend, procs: Processes
) -> None:
    queued = _submit(api)
    response = api.post(f"/jobs/{queued}/cancel")
    assert response.status_code == 200 and response.json()["status"] == "cancelled"
    assert api.post(f"/jobs/{queued}/cancel").status_code == 200  # idempotent
    done = _submit(api)
    procs.worker(clean)
    assert wait_status(api, done)["status"] == "succeeded"
    assert api.get(f"/jobs/{queued}").json()["status"] == "cancelled"  # never ran
    assert clean.rows("SELECT count(*) FROM job_runs WHERE job_id = :j", j=queued) == [(0,)]
    _problem(api.post(f"/jobs/{done}/cancel"), 409)
    _problem(api.get(f"/jobs/{queued}/result"), 409)


def test_idempotency_key_returns_the_same_job(api: httpx.Client) -> None:
    key = {"Idempotency-Key": "abc-123"}
    first = api.post("/jobs", json=TINY_JOB, headers=key)
    again = api.post("/jobs", json=TINY_JOB, headers=key)
    assert first.status_code == again.status_code == 202
    assert first.json()["id"] == again.json()["id"]
    assert again.headers["idempotent-replayed"] == "true"
    problem = _problem(api.post("/jobs", json={**TINY_JOB, "seed": 2}, headers=key), 409)
    assert "Idempotency-Key" in problem["detail"]
    other = api.post("/jobs", json=TINY_JOB, headers={"Idempotency-Key": "other"})
    assert other.json()["id"] != first.json()["id"]
    assert len(api.get("/jobs").json()["items"]) == 2


def test_list_newest_first_with_cursor_pagination_and_filters(api: httpx.Client) -> None:
    ids = [_submit(api, {**TINY_JOB, "seed": s}) for s in range(7)]
    api.post(f"/jobs/{ids[2]}/cancel")
    seen: list[int] = []
    cursor = None
    while True:
        params: dict[str, Any] = {"limit": 3}
        if cursor:
            params["cursor"] = cursor
        page = api.get("/jobs", params=params).json()
        seen += [item["id"] for item in page["items"]]
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert seen == sorted(ids, reverse=True)
    cancelled = api.get("/jobs", params={"status": "cancelled"}).json()["items"]
    assert [j["id"] for j in cancelled] == [ids[2]]
    assert len(api.get("/jobs", params={"status": "queued"}).json()["items"]) == 6
    _problem(api.get("/jobs", params={"status": "weird"}), 422)
    _problem(api.get("/jobs", params={"limit": 0}), 422)
    _problem(api.get("/jobs", params={"cursor": "x"}), 422)


def test_presets_health_and_openapi(api: httpx.Client) -> None:
    presets = api.get("/presets").json()["presets"]
    names = [p["name"] for p in presets]
    assert "seed-cube" in names
    assert next(p for p in presets if p["name"] == "seed-cube")["scene"]["frames"] == 201
    # each with the description `python -m engine presets` prints (one source)
    assert {p["name"]: p["description"] for p in presets} == {
        name: PRESETS[name] for name in names}
    occluded = next(p for p in presets if p["name"] == "lab-8-cams-occluded")["description"]
    assert "seen by exactly one camera" in occluded
    _submit(api)
    health = api.get("/health").json()
    assert health["status"] == "ok" and health["database"] is True
    assert health["queue_depth"] == 1 and health["workers_seen_last_minute"] == 0
    schema = api.get("/openapi.json").json()
    responses = schema["paths"]["/jobs"]["post"]["responses"]
    for code in ("401", "409", "413", "422"):
        assert PROBLEM in responses[code]["content"]
    assert "Problem" in schema["components"]["schemas"]
    assert api.get("/docs").status_code == 200


def test_specs_that_cannot_run_are_422_at_submission(api: httpx.Client) -> None:
    """Fields that validate one by one but do not fit together never reach a worker."""
    cases = [
        ({"method": "ekf", "smoother": "ffbsi"}, "filter.smoother"),
        ({"method": "bootstrap", "smoother": "rts"}, "filter.smoother"),
        ({"method": "rigid", "rigid_markers": [1, 99]}, "filter.rigid_markers"),
        ({"method": "rigid", "rigid_markers": []}, "filter.rigid_markers"),
        ({"prior_mean_m": [[0.0, 0.0]]}, "filter.prior_mean_m"),
        ({"method": "grid"}, "filter.method"),
    ]
    before = api.get("/jobs", params={"limit": 100}).json()["items"]
    for fields, field in cases:
        # each method gets the shared particle count only if it takes one
        filt = method_fields({"particles": 50, **fields})
        response = api.post("/jobs", json={**TINY_JOB, "filter": filt})
        assert response.status_code == 422, (fields, response.text)
        problem = response.json()
        assert response.headers["content-type"].startswith("application/problem+json")
        assert any(e["field"] == field for e in problem["errors"]), (fields, problem)
    assert api.get("/jobs", params={"limit": 100}).json()["items"] == before  # none queued


def test_seeds_beyond_63_bits_are_422(api: httpx.Client) -> None:
    response = api.post("/jobs", json={**TINY_JOB, "seed": 2**70},
                        headers={"Idempotency-Key": "big-seed"})
    assert response.status_code == 422
    assert response.json()["errors"][0]["field"] == "seed"
