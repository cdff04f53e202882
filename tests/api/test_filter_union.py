"""The API's filter is the union of one schema per method (issue 12, point 3): /openapi.json
shows which fields each method takes, a field given to a method that does not take it is a 422
naming it, and a batch sweeping the method over a shared base filter is accepted."""

from __future__ import annotations

from typing import Any

import httpx

from engine.spec import DEFAULT_METHOD, METHOD_FIELDS, METHODS
from tests.service.fixtures import TINY_JOB

PROBLEM = "application/problem+json"


def _problem(response: httpx.Response) -> dict[str, Any]:
    assert response.status_code == 422, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    assert "Traceback" not in response.text
    body: dict[str, Any] = response.json()
    return body


def test_openapi_shows_one_filter_schema_per_method(api: httpx.Client) -> None:
    doc = api.get("/openapi.json").json()
    schemas = doc["components"]["schemas"]
    union = schemas["JobBody"]["properties"]["filter"]  # also a batch's base (a JobBody)
    assert union["discriminator"]["propertyName"] == "method"
    mapping = union["discriminator"]["mapping"]
    assert set(mapping) == set(METHODS)
    assert sorted(m["$ref"] for m in union["oneOf"]) == sorted(mapping.values())
    for method, ref in mapping.items():
        member = schemas[ref.rsplit("/", 1)[1]]
        assert set(member["properties"]) == METHOD_FIELDS[method], method
        assert member["additionalProperties"] is False
        assert ("method" in member.get("required", [])) == (method != DEFAULT_METHOD)
    ekf = schemas["EkfFilterSpec"]["properties"]
    assert "particles" not in ekf and ekf["smoother"]["enum"] == ["none", "rts"]
    assert {"particles", "resampling"} <= set(schemas["BootstrapFilterSpec"]["properties"])
    assert "ukf_alpha" in schemas["UkfFilterSpec"]["properties"]


def test_a_field_the_method_does_not_take_is_a_422_naming_it(api: httpx.Client) -> None:
    cases: list[tuple[dict[str, Any], str, str]] = [
        ({"method": "ekf", "particles": 500}, "filter.particles", "#/filter/particles"),
        ({"method": "bootstrap", "ukf_alpha": 0.5}, "filter.ukf_alpha", "#/filter/ukf_alpha"),
        ({"ukf_alpha": 0.5}, "filter.ukf_alpha", "#/filter/ukf_alpha"),  # default: bootstrap
        ({"method": "kf", "rigid_noise": "fixed"}, "filter.rigid_noise", "#/filter/rigid_noise"),
    ]
    for filt, field, pointer in cases:
        problem = _problem(api.post("/jobs", json={**TINY_JOB, "filter": filt}))
        errors = [(e["field"], e["pointer"], e["rule"]) for e in problem["errors"]]
        assert errors == [(field, pointer, "not_used_by_method")], problem
        method = filt.get("method", DEFAULT_METHOD)
        assert f"not used by method '{method}'" in problem["errors"][0]["message"]
        assert field in problem["detail"]
    problem = _problem(api.post("/jobs", json={**TINY_JOB, "filter": {
        "method": "ekf", "smoother": "ffbsi"}}))
    assert [(e["field"], e["rule"]) for e in problem["errors"]] == [
        ("filter.smoother", "literal_error")]
    assert "does not work with method 'ekf'" in problem["errors"][0]["message"]
    assert api.get("/jobs").json()["items"] == []  # nothing was queued


def test_a_job_stores_its_methods_fields_only(api: httpx.Client) -> None:
    accepted = api.post("/jobs", json={**TINY_JOB, "filter": {"method": "ukf", "ukf_alpha": 0.5}})
    assert accepted.status_code == 202, accepted.text
    spec = api.get(f"/jobs/{accepted.json()['id']}").json()["spec"]
    assert set(spec["filter"]) == METHOD_FIELDS["ukf"]
    assert spec["filter"]["ukf_alpha"] == 0.5


def test_a_batch_sweeping_the_method_sends_each_method_its_fields(api: httpx.Client) -> None:
    body = {"base": {**TINY_JOB, "filter": {"particles": 150}},
            "sweep": {"filter.method": ["bootstrap", "ekf"]}}
    accepted = api.post("/batches", json=body)
    assert accepted.status_code == 202, accepted.text
    batch = accepted.json()["id"]
    jobs = api.get("/jobs", params={"batch": batch}).json()["items"]
    filters = {f["method"]: f for f in
               (api.get(f"/jobs/{j['id']}").json()["spec"]["filter"] for j in jobs)}
    assert filters["bootstrap"]["particles"] == 150
    assert "particles" not in filters["ekf"]
    # a field the sweep itself gives a method that does not take it is named
    body = {"base": TINY_JOB, "sweep": {"filter.method": ["ekf"], "filter.particles": [10]}}
    problem = _problem(api.post("/batches", json=body))
    assert any(e["rule"] == "not_used_by_method" and "particles" in e["field"]
               for e in problem["errors"]), problem
