"""/batches: sweeps as jobs and the aggregated table, on SQLite and PostgreSQL."""

from __future__ import annotations

import csv
import io

import httpx

from tests.service.fixtures import TINY_JOB, Backend, Processes, wait_for

SWEEP = {
    "base": {**TINY_JOB, "seed": 10},
    "sweep": {"filter.particles": [100, 200], "scene.noise_std_rad": [0.01, 0.02, 0.03]},
    "repeats": 2,
    "name": "study",
}


def test_a_batch_runs_every_point_and_aggregates(
    api: httpx.Client, clean: Backend, procs: Processes
) -> None:
    response = api.post("/batches", json=SWEEP)
    assert response.status_code == 202, response.text
    batch_id, count = response.json()["id"], response.json()["job_count"]
    assert count == 2 * 3 * 2
    assert response.headers["location"] == f"/batches/{batch_id}"
    pending = api.get(f"/batches/{batch_id}").json()
    assert pending["counts"] == {"queued": 12} and pending["done"] is False
    assert pending["table"] is None
    assert api.get(f"/batches/{batch_id}?format=csv").status_code == 409

    jobs = api.get("/jobs", params={"batch": batch_id, "limit": 100}).json()["items"]
    assert len(jobs) == 12
    specs = [api.get(f"/jobs/{j['id']}").json()["spec"] for j in jobs]
    assert {(s["filter"]["particles"], s["scene"]["noise_std_rad"], s["seed"]) for s in specs} == {
        (p, n, 10 + r) for p in (100, 200) for n in (0.01, 0.02, 0.03) for r in (0, 1)
    }

    procs.worker(clean, concurrency=2)
    done = wait_for(lambda: (b := api.get(f"/batches/{batch_id}").json())["done"] and b, 120)
    assert done["counts"] == {"succeeded": 12}
    table = done["table"]
    assert len(table) == 6
    assert table[0]["params"] == {"filter.particles": 100, "scene.noise_std_rad": 0.01}
    assert table[0]["jobs"] == table[0]["succeeded"] == 2
    marker = table[0]["markers"][0]
    assert marker["mean_error_mm_mean"] > 0 and marker["mean_error_mm_std"] >= 0
    assert 0 <= marker["p_within_100mm_mean"] <= 1
    assert table[0]["runtime_s_mean"] > 0

    text = api.get(f"/batches/{batch_id}", headers={"Accept": "text/csv"}).text
    rows = list(csv.DictReader(io.StringIO(text)))
    assert len(rows) == 6
    assert rows[5]["filter.particles"] == "200" and rows[5]["scene.noise_std_rad"] == "0.03"
    assert float(rows[0]["marker_1_mean_error_mm_mean"]) == marker["mean_error_mm_mean"]


def test_invalid_batches_are_422_naming_the_sweep_value(api: httpx.Client) -> None:
    bad = api.post("/batches", json={**SWEEP, "sweep": {"filter.particles": [100, -1]}})
    assert bad.status_code == 422
    assert bad.json()["errors"][0]["field"] == "sweep.filter.particles[1]"
    base = api.post("/batches", json={**SWEEP, "base": {**TINY_JOB, "seed": -3}})
    assert base.status_code == 422
    assert base.json()["errors"][0]["field"] == "base.seed"
    empty = api.post("/batches", json={**SWEEP, "sweep": {"filter.particles": []}})
    assert empty.status_code == 422
    assert api.post("/batches", json={**SWEEP, "repeats": 0}).status_code == 422
    assert api.get("/jobs").json()["items"] == []


def test_the_table_fills_in_while_the_batch_runs(
    api: httpx.Client, clean: Backend, procs: Processes
) -> None:
    body = {
        "base": {"scene": {"preset": "seed-cube", "frames": 20}, "filter": {"particles": 50}},
        "sweep": {"filter.particles": [50, 60]},
        "repeats": 1,
    }
    batch_id = api.post("/batches", json=body).json()["id"]
    first = api.get("/jobs", params={"batch": batch_id, "limit": 10}).json()["items"][-1]["id"]
    # Cancel one job: the batch has a finished job while the other is still queued.
    assert api.post(f"/jobs/{first}/cancel").status_code == 200
    partial = api.get(f"/batches/{batch_id}").json()
    assert partial["done"] is False and partial["counts"] == {"cancelled": 1, "queued": 1}
    assert [row["succeeded"] for row in partial["table"]] == [0, 0]
    assert [row["jobs"] for row in partial["table"]] == [1, 1]
    procs.worker(clean)
    done = wait_for(lambda: (b := api.get(f"/batches/{batch_id}").json())["done"] and b, 120)
    assert sorted(row["succeeded"] for row in done["table"]) == [0, 1]


def test_the_thesis_reference_applies_only_on_its_planar_presets() -> None:
    from api.services import on_thesis_presets

    assert on_thesis_presets({"scene": {"preset": "seed-cube"}}, {"filter.particles": [100]})
    assert on_thesis_presets({"scene": {"preset": "seed-cube"}},
                             {"scene.preset": ["corridor-5-cams", "corridor-7-cams"]})
    assert not on_thesis_presets({"scene": {"preset": "lab-8-cams"}}, {"filter.particles": [100]})
    assert not on_thesis_presets({"scene": {"preset": "seed-cube"}},
                                 {"scene.preset": ["corridor-5-cams", "seed-cube-3d"]})
    assert not on_thesis_presets({"scene": {"preset": "seed-cube"}},
                                 {"scene": [{"preset": "gait-lab"}]})
    assert not on_thesis_presets({"scene": {"preset": "seed-cube", "cameras": [
        {"kind": "pinhole"}]}}, {})
    assert not on_thesis_presets({"scene": {"cameras": [{"position_m": [0, 0]}]}}, {})
