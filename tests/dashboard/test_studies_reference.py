"""GET /studies/reference serves engine.thesis_reference as it is (no second copy)."""

from __future__ import annotations

import httpx

from engine.thesis_reference import SOURCE, THESIS_TABLES
from tests.service.fixtures import Backend, Processes


def test_reference_endpoint_serves_the_thesis_tables(
    sqlite_backend: Backend, session_procs: Processes
) -> None:
    url = session_procs.server(sqlite_backend)
    answer = httpx.get(f"{url}/studies/reference", timeout=30)
    assert answer.status_code == 200
    body = answer.json()
    assert body["source"] == SOURCE
    assert [t["table"] for t in body["tables"]] == [2, 3, 4, 5]
    for served, table in zip(body["tables"], THESIS_TABLES, strict=True):
        assert served["parameter"] == table.parameter and served["metrics"] == list(table.metrics)
        for point, expected in zip(served["points"], table.points, strict=True):
            assert point["value"] == expected.value and point["label"] == expected.label
            for metric in table.metrics:
                assert point[metric] == (list(n) if isinstance(n := expected.number(metric),
                                                              tuple) else n)
    noise = body["tables"][0]["points"][1]
    assert noise["label"] == "pi/180" and noise["p_within_100mm"][0] == 0.3121
    assert body["tables"][2]["points"][3] == {
        "value": 5000, "label": "5000", "mean_error_mm": None, "std_error_mm": None,
        "p_within_100mm": None, "runtime_s": 44.62,
    }
    schema = httpx.get(f"{url}/openapi.json", timeout=30).json()
    assert "/studies/reference" in schema["paths"]
