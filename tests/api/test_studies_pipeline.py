"""One study, two ways: ``python -m engine study`` and the service (POST /studies/NAME/batches,
a real API server and worker on SQLite) give the same table, cell by cell.

Both build their runs with ``Study.as_sweep`` + ``engine.sweeps.expand`` and aggregate with
``engine.sweeps.mean_std`` (mean, sample std n - 1): the means and stds of every marker's ERM
and P(<= 100 mm) must be equal as floats, not merely close. Run times differ run to run and
are not compared."""

from __future__ import annotations

import csv
import io
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import pytest

from api.routers.studies import LISTING_BASE
from engine.studies import STUDIES, study_on_preset
from engine.sweeps import sweep_points
from engine.thesis_reference import THESIS_TABLES
from tests.service.fixtures import REPO, Backend, Processes, wait_for

PARTICLES, REPEATS = 100, 2
CELLS = ("mean_error_mm", "p_within_100mm")


@pytest.fixture
def service(sqlite_backend: Backend, procs: Processes) -> httpx.Client:
    sqlite_backend.reset()
    url = procs.server(sqlite_backend)
    procs.worker(sqlite_backend, concurrency=1)
    return httpx.Client(base_url=url, timeout=30)


def _cli_rows(name: str, tmp_path: Path) -> list[dict[str, Any]]:
    out = tmp_path / f"{name}.json"
    done = subprocess.run(
        [sys.executable, "-m", "engine", "study", name, "--repeats", str(REPEATS),
         "--particles", str(PARTICLES), "--seed", "0", "--json", str(out), "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr
    data = json.loads(out.read_text())
    assert data["study"] == name
    rows: list[dict[str, Any]] = data["rows"]
    return rows


def _service_table(client: httpx.Client, name: str) -> tuple[dict[str, Any], str]:
    body = {"base": {"scene": {"preset": "seed-cube"}, "filter": {"particles": PARTICLES},
                     "seed": 0}, "repeats": REPEATS}
    accepted = client.post(f"/studies/{name}/batches", json=body)
    assert accepted.status_code == 202, accepted.text
    batch_id = accepted.json()["id"]
    assert accepted.headers["location"] == f"/batches/{batch_id}"
    assert accepted.json()["job_count"] == REPEATS * len(STUDIES[name].points)
    batch = wait_for(lambda: (b := client.get(f"/batches/{batch_id}").json())["done"] and b,
                     timeout_s=300, every_s=0.5)
    assert batch["counts"] == {"succeeded": REPEATS * len(STUDIES[name].points)}
    csv_text = client.get(f"/batches/{batch_id}", params={"format": "csv"}).text
    return batch, csv_text


@pytest.mark.parametrize("name", ["noise", "obstacles"])
def test_a_study_gives_the_same_table_from_the_cli_and_the_service(
    name: str, service: httpx.Client, tmp_path: Path
) -> None:
    study = STUDIES[name]
    cli = _cli_rows(name, tmp_path)
    batch, csv_text = _service_table(service, name)
    sweep = study.as_sweep(LISTING_BASE)
    assert batch["sweep"] == sweep.sweep
    table = batch["table"]
    csv_rows = list(csv.DictReader(io.StringIO(csv_text)))
    assert len(cli) == len(table) == len(csv_rows) == len(study.points)
    compared = 0
    for i, (row, served, cells) in enumerate(zip(cli, table, csv_rows, strict=True)):
        assert row[study.parameter] == sweep.labels[i]  # the same point, in the same order
        assert served["params"] == sweep_points(sweep.sweep)[i]
        assert served["succeeded"] == row["repeats"] == REPEATS
        assert len(served["markers"]) == len(row["markers"]) == 8
        for mine, theirs in zip(row["markers"], served["markers"], strict=True):
            assert mine["marker"] == theirs["marker"]
            for cell in CELLS:
                for stat, key in (("mean", cell), ("std", f"{cell}_std")):
                    assert theirs[f"{cell}_{stat}"] == mine[key], (i, cell, stat)
                    in_csv = cells[f"marker_{mine['marker']}_{cell}_{stat}"]
                    assert float(in_csv) == mine[key], (i, cell, stat)
                    compared += 1
        assert all(m["mean_error_mm_std"] > 0 for m in row["markers"])  # n - 1 on 2 repeats
    assert compared == len(study.points) * 8 * len(CELLS) * 2
    # The points are the study's, at the values the engine defines (obstacles at pi/540).
    specs = [service.get(f"/jobs/{j['id']}").json()["spec"] for j in service.get(
        "/jobs", params={"batch": batch["id"], "limit": 100}).json()["items"]]
    if name == "obstacles":
        assert {s["scene"]["noise_std_rad"] for s in specs} == {math.pi / 540}
    assert sorted({s["seed"] for s in specs}) == list(range(REPEATS))


def test_get_studies_serves_the_engine_registry(service: httpx.Client) -> None:
    answer = service.get("/studies")
    assert answer.status_code == 200
    served = {s["name"]: s for s in answer.json()["studies"]}
    assert list(served) == list(STUDIES)
    for name, study in STUDIES.items():
        sweep = study.as_sweep(LISTING_BASE)
        entry = served[name]
        assert entry["sweep"] == sweep.sweep and entry["fixed"] == sweep.fixed
        assert entry["labels"] == sweep.labels and entry["parameter"] == study.parameter
        assert entry["description"] == study.description
        assert entry["sets"] == study.paths()
        assert entry["thesis_tables"] == [t.table for t in THESIS_TABLES if t.study == name]
    assert served["noise"]["thesis_tables"] == [2]
    assert served["particles"]["thesis_tables"] == [3, 4]
    assert served["obstacles"]["fixed"] == {"scene.noise_std_rad": math.pi / 540}
    assert served["beyond"]["sets"] == ["scene.preset", "scene.noise_std_rad", "filter.method",
                                        "filter.smoother", "filter.motion_model"]


def test_a_study_batch_refuses_bad_input_naming_the_field(service: httpx.Client) -> None:
    missing = service.post("/studies/nope/batches", json={})
    assert missing.status_code == 404
    assert missing.headers["content-type"].startswith("application/problem+json")
    assert "noise" in missing.json()["detail"]
    for body, field in (
        ({"repeats": 0}, "repeats"),
        ({"repeats": "2"}, "repeats"),
        ({"base": {"scene": {"preset": "seed-cube"}, "filter": {"particles": -1}}},
         "base.filter.particles"),
        ({"sweep": {"filter.particles": [1]}}, "sweep"),
    ):
        bad = service.post("/studies/noise/batches", json=body)
        assert bad.status_code == 422, (body, bad.text)
        assert bad.headers["content-type"].startswith("application/problem+json")
        fields = [e["field"] for e in bad.json()["errors"]]
        assert field in fields, (body, fields)
        assert all({"field", "pointer", "rule", "message"} <= set(e) for e in bad.json()["errors"])
    for name, preset in (("obstacles", "lab-8-cams"), ("cameras", "lab-8-cams"),
                         ("beyond", "corridor-5-cams"), ("noise", "no-such-preset")):
        # the studies sweeping presets of their own would silently replace the base's
        bad = service.post(f"/studies/{name}/batches", json={"base": {"scene": {
            "preset": preset}}})
        assert bad.status_code == 422, (name, bad.text)
        error = bad.json()["errors"][0]
        assert (error["field"], error["pointer"]) == ("base.scene.preset",
                                                      "#/base/scene/preset"), (name, error)
        assert error["rule"] in ("study_preset", "unknown_preset"), error
    not_json = service.post("/studies/noise/batches", content=b"repeats=2",
                            headers={"content-type": "text/plain"})
    assert not_json.status_code == 415 and "application/json" in not_json.json()["detail"]
    assert service.get("/jobs").json()["items"] == []  # nothing was queued


def test_a_compare_batch_runs_on_its_base_preset(service: httpx.Client) -> None:
    """compare on a lab-8-cams base runs on lab-8-cams (triangulate + spline first), as
    ``python -m engine study compare --preset lab-8-cams``, not on seed-cube and the corridors."""
    accepted = service.post("/studies/compare/batches", json={"base": {
        "scene": {"preset": "lab-8-cams", "frames": 10}, "seed": 0}})
    assert accepted.status_code == 202, accepted.text
    batch_id = accepted.json()["id"]
    expected = study_on_preset(STUDIES["compare"], "lab-8-cams")
    assert accepted.json()["job_count"] == len(expected.points)
    batch = service.get(f"/batches/{batch_id}").json()
    methods = [point["method"] for point in batch["sweep"]["filter"]]
    assert methods == ["triangulate", "ekf", "ukf", "bootstrap"], batch["sweep"]
    assert "scene.preset" not in batch["sweep"]
    jobs = service.get("/jobs", params={"limit": 50}).json()["items"]
    specs = [service.get(f"/jobs/{j['id']}").json()["spec"] for j in jobs]
    assert len(specs) == len(methods)
    assert all(len(spec["scene"]["cameras"]) == 8 for spec in specs)  # lab-8-cams, 3D
    assert all(spec["scene"]["cameras"][0]["kind"] == "pinhole" for spec in specs)
    service.post(f"/batches/{batch_id}/cancel")
