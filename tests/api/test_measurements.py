"""A 3D job's outputs: trajectories with z columns, and GET /jobs/{id}/measurements serving the
measured centroids (3D) or bearings (planar) as JSON and CSV."""

from __future__ import annotations

import csv
import io
import math
from typing import Any

import httpx
import numpy as np
import orjson
import pytest

from api.formats import measurements_csv, measurements_json, series_csv
from engine import RunSpec, run
from tests.service.fixtures import TINY_JOB, Backend, Processes, wait_for

JOB_3D: dict[str, Any] = {
    "scene": {"preset": "lab-8-cams-occluded", "frames": 12}, "filter": {"method": "ekf"},
    "seed": 2,
}


def _rows(text: str) -> tuple[list[str], list[dict[str, str]]]:
    reader = csv.DictReader(io.StringIO(text))
    rows = list(reader)
    return list(reader.fieldnames or []), rows


def _cell(value: str) -> float:
    return math.nan if value == "" else float(value)


@pytest.fixture(scope="module")
def results() -> dict[str, Any]:
    planar = {**TINY_JOB, "scene": {"preset": "seed-cube", "frames": 6},
              "filter": {"method": "ekf"}}
    return {"3d": run(RunSpec.model_validate(JOB_3D)).arrays,
            "2d": run(RunSpec.model_validate(planar)).arrays}


def test_trajectories_csv_has_a_z_column_in_3d_only(results: dict[str, Any]) -> None:
    header, rows = _rows(series_csv("trajectories", results["3d"]))
    assert header == ["frame", "marker", "truth_x_m", "truth_y_m", "truth_z_m", "estimate_x_m",
                      "estimate_y_m", "estimate_z_m"]
    truth = results["3d"]["truth_m"]
    assert len(rows) == truth.shape[0] * truth.shape[1]
    row = rows[3 * 8 + 5]  # frame 3, marker 6
    assert (row["frame"], row["marker"]) == ("3", "6")
    assert float(row["truth_z_m"]) == truth[3, 5, 2]
    assert float(row["estimate_z_m"]) == results["3d"]["estimates_m"][3, 5, 2]
    header, _ = _rows(series_csv("trajectories", results["2d"]))
    assert header == ["frame", "marker", "truth_x_m", "truth_y_m", "estimate_x_m",
                      "estimate_y_m"]


def test_measurements_of_a_3d_job_are_its_centroids(results: dict[str, Any]) -> None:
    centroids = results["3d"]["centroids_px"]
    frames, markers, cameras, _ = centroids.shape
    assert np.isnan(centroids).any() and not np.isnan(centroids).all()  # occluded cameras
    body = orjson.loads(measurements_json(7, results["3d"]))
    assert (body["job_id"], body["measurement"]) == (7, "centroids_px")
    assert (body["frame_count"], body["marker_count"], body["camera_count"]) == (
        frames, markers, cameras)
    served = np.array([m["centroids_px"] for m in body["markers"]], dtype=float)
    np.testing.assert_array_equal(served.transpose(1, 0, 2, 3), centroids)  # null -> NaN
    header, rows = _rows(measurements_csv(results["3d"]))
    assert header == ["frame", "marker", "camera", "u_px", "v_px"]
    assert len(rows) == frames * markers * cameras
    for row in rows[:: 97]:
        k, m, c = int(row["frame"]), int(row["marker"]) - 1, int(row["camera"]) - 1
        np.testing.assert_array_equal([_cell(row["u_px"]), _cell(row["v_px"])],
                                      centroids[k, m, c])


def test_measurements_of_a_planar_job_are_its_bearings(results: dict[str, Any]) -> None:
    bearings = results["2d"]["bearings_rad"]
    body = orjson.loads(measurements_json(1, results["2d"]))
    assert body["measurement"] == "bearings_rad" and body["camera_count"] == 5
    served = np.array([m["bearings_rad"] for m in body["markers"]], dtype=float)
    np.testing.assert_array_equal(served.transpose(1, 0, 2), bearings)
    header, rows = _rows(measurements_csv(results["2d"]))
    assert header == ["frame", "marker", "camera", "bearing_rad"]
    values = np.array([_cell(r["bearing_rad"]) for r in rows]).reshape(bearings.shape)
    np.testing.assert_array_equal(values, bearings)


def test_a_3d_job_through_the_service(
    api: httpx.Client, clean: Backend, procs: Processes
) -> None:
    if clean.name != "sqlite":
        pytest.skip("the store is backend-agnostic (tests/store); one backend keeps this fast")
    job_id = api.post("/jobs", json=JOB_3D).json()["id"]
    procs.worker(clean)
    wait_for(lambda: api.get(f"/jobs/{job_id}").json()["status"] in ("succeeded", "failed"), 120)
    job = api.get(f"/jobs/{job_id}").json()
    assert job["status"] == "succeeded", job
    assert job["spec"]["radii_mm"] == [5.0, 20.0, 100.0]
    marker = api.get(f"/jobs/{job_id}/result").json()["markers"][0]
    assert {"p_within_5mm", "p_within_20mm", "p_within_100mm"} <= set(marker)
    served = api.get(f"/jobs/{job_id}/measurements").json()
    assert served["measurement"] == "centroids_px" and served["camera_count"] == 8
    assert np.array(served["markers"][0]["centroids_px"], dtype=float).shape == (12, 8, 2)
    text = api.get(f"/jobs/{job_id}/measurements", headers={"Accept": "text/csv"}).text
    assert text.splitlines()[0] == "frame,marker,camera,u_px,v_px"
    assert len(text.splitlines()) == 1 + 12 * 8 * 8
    header = api.get(f"/jobs/{job_id}/trajectories", params={"format": "csv"}).text
    assert "truth_z_m" in header.splitlines()[0]
    assert api.get(f"/jobs/{job_id}/occlusions").status_code == 200
