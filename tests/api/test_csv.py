"""Every CSV endpoint round-trips through ``csv.DictReader`` with a constant column count,
including batch tables whose swept values are lists and objects (issue 11, item 1)."""

from __future__ import annotations

import csv
import io
import json
from typing import Any

import httpx

from tests.service.fixtures import TINY_JOB, Backend, Processes, wait_for

SERIES = ("errors", "occlusions", "trajectories", "ess")
BODIES: list[dict[str, Any]] = [
    {"kind": "cube", "edge_m": 2.1},
    {"kind": "markers", "offsets_m": [[0.0, 0.0], [0.5, 0.0], [0.0, 0.5]]},
]


def _rows(text: str) -> tuple[list[str], list[dict[str, str]]]:
    """Parse a CSV; every row has exactly the header's columns (no extra, none missing)."""
    reader = csv.DictReader(io.StringIO(text))
    rows = list(reader)
    header = list(reader.fieldnames or [])
    assert len(set(header)) == len(header), header
    for row in rows:
        assert None not in row, ("extra cells", row)
        assert None not in row.values(), ("missing cells", row)
        assert len(row) == len(header)
    raw = list(csv.reader(io.StringIO(text)))
    assert {len(r) for r in raw} == {len(header)}
    return header, rows


def _batch_table(api: httpx.Client, sweep: dict[str, list[Any]]) -> tuple[list[str],
                                                                            list[dict[str, str]]]:
    response = api.post("/batches", json={"base": TINY_JOB, "sweep": sweep, "repeats": 1})
    assert response.status_code == 202, response.text
    batch_id = response.json()["id"]
    wait_for(lambda: api.get(f"/batches/{batch_id}").json()["done"], 180)
    assert api.get(f"/batches/{batch_id}").json()["counts"] == {"succeeded": len(
        next(iter(sweep.values())))}
    csv_response = api.get(f"/batches/{batch_id}", params={"format": "csv"})
    assert csv_response.headers["content-type"].startswith("text/csv")
    assert api.get(f"/batches/{batch_id}", headers={"Accept": "text/csv"}).text == \
        csv_response.text
    return _rows(csv_response.text)


def test_every_csv_endpoint_round_trips(
    api: httpx.Client, clean: Backend, procs: Processes
) -> None:
    job_id = api.post("/jobs", json=TINY_JOB).json()["id"]
    procs.worker(clean)
    wait_for(lambda: api.get(f"/jobs/{job_id}").json()["status"] == "succeeded", 120)
    for kind in SERIES:
        text = api.get(f"/jobs/{job_id}/{kind}", params={"format": "csv"}).text
        header, rows = _rows(text)
        assert header[:2] == ["frame", "marker"] and len(rows) == 20 * 8, kind
        assert api.get(f"/jobs/{job_id}/{kind}", headers={"Accept": "text/csv"}).text == text

    header, rows = _batch_table(api, {"radii_mm": [[50], [50, 100, 200]]})
    assert [json.loads(r["radii_mm"]) for r in rows] == [[50], [50, 100, 200]]
    assert "marker_8_p_within_200mm_mean" in header
    assert rows[0]["marker_8_p_within_200mm_mean"] == ""  # not measured at that point
    assert 0 <= float(rows[1]["marker_8_p_within_200mm_mean"]) <= 1

    header, rows = _batch_table(api, {"scene.body": BODIES})
    assert [json.loads(r["scene.body"]) for r in rows] == BODIES
    assert rows[0]["marker_8_mean_error_mm_mean"] != ""
    assert rows[1]["marker_3_mean_error_mm_mean"] != ""
    assert rows[1]["marker_8_mean_error_mm_mean"] == ""  # a 3-marker body
