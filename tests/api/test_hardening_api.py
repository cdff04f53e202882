"""The API's answers to the hostile requests of issue 11 (items 2, 9, 10, 11, 12, 18), each
sent as the issue sent it, to a real server on SQLite and PostgreSQL."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import pytest

from engine.spec import MAX_SEED
from tests.service.fixtures import (
    REPO,
    TINY_JOB,
    Backend,
    Processes,
    free_port,
    long_job,
    wait_for,
    wait_status,
)

PROBLEM = "application/problem+json"


def _problem(response: httpx.Response, status: int) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body: dict[str, Any] = response.json()
    assert body["status"] == status
    return body


def _fields(problem: dict[str, Any]) -> list[str]:
    return [e["field"] for e in problem["errors"]]


# Item 2: every job of a batch is validated, repeats included.

def test_a_batch_whose_last_repeat_overflows_the_seed_is_refused(api: httpx.Client) -> None:
    body = {"base": {**TINY_JOB, "seed": MAX_SEED}, "repeats": 2}
    problem = _problem(api.post("/batches", json=body), 422)
    assert _fields(problem) == ["repeats", "base.seed"]
    assert {e["rule"] for e in problem["errors"]} == {"seed_range"}
    assert str(MAX_SEED + 1) in problem["errors"][0]["message"]
    assert problem["errors"][1]["pointer"] == "#/base/seed"

    swept = {"base": TINY_JOB, "sweep": {"seed": [0, MAX_SEED - 1]}, "repeats": 3}
    problem = _problem(api.post("/batches", json=swept), 422)
    assert _fields(problem) == ["repeats", "sweep.seed[1]"]
    assert problem["errors"][1]["pointer"] == "#/sweep/seed/1"
    assert api.get("/jobs").json()["items"] == []

    # The largest seeds that fit are accepted, one per repeat.
    ok = api.post("/batches", json={"base": {**TINY_JOB, "seed": MAX_SEED - 1}, "repeats": 2})
    assert ok.status_code == 202, ok.text
    jobs = api.get("/jobs", params={"batch": ok.json()["id"]}).json()["items"]
    seeds = sorted(api.get(f"/jobs/{j['id']}").json()["spec"]["seed"] for j in jobs)
    assert seeds == [MAX_SEED - 1, MAX_SEED]


# Item 9: control characters in free text are refused at the schema, on both databases.

@pytest.mark.parametrize("name", ["a\u0000b", "line\nbreak", "bell\u0007", "del\u007f"])
def test_control_characters_in_names_are_422_naming_the_field(
    api: httpx.Client, name: str
) -> None:
    problem = _problem(api.post("/jobs", json={**TINY_JOB, "name": name}), 422)
    assert _fields(problem) == ["name"]
    assert problem["errors"][0]["rule"] == "control_characters"
    assert problem["detail"].startswith("name: control characters are not allowed")
    batch = {"base": {**TINY_JOB, "name": name}, "name": name, "repeats": 1}
    problem = _problem(api.post("/batches", json=batch), 422)
    assert sorted(_fields(problem)) == ["base.name", "name"]
    assert api.get("/jobs").json()["items"] == []
    # Printable text, non-ASCII included, is a name.
    accepted = api.post("/jobs", json={**TINY_JOB, "name": "Étude n°1 — caméras"})
    assert accepted.status_code == 202, accepted.text
    assert api.get(f"/jobs/{accepted.json()['id']}").json()["name"] == "Étude n°1 — caméras"


def test_control_characters_in_the_idempotency_key_are_422(api: httpx.Client) -> None:
    # HTTP carries a tab inside a header value; the key is free text like a name.
    response = api.post("/jobs", json=TINY_JOB, headers={"Idempotency-Key": "key\tone"})
    problem = _problem(response, 422)
    assert _fields(problem) == ["header.idempotency-key"]
    assert problem["errors"][0]["rule"] == "control_characters"
    assert api.get("/jobs").json()["items"] == []


# Item 10: bodies that are not JSON say why, with no field.

def _post_raw(api: httpx.Client, path: str, content: bytes,
              content_type: str | None = "application/json") -> httpx.Response:
    headers = {"content-type": content_type} if content_type else {}
    return api.post(path, content=content, headers=headers)


def test_bodies_that_are_not_json_say_why(api: httpx.Client) -> None:
    spec = json.dumps(TINY_JOB).encode()
    # The request: a truncated body (it answered 'field "[32]": JSON decode error').
    for path in ("/jobs", "/batches"):
        problem = _problem(_post_raw(api, path, b'{"scene": {"preset": "seed-cube"},\n "seed": }'),
                           400)
        assert problem["detail"] == ("request body is not valid JSON: Expecting value at line 2 "
                                     "column 10")
        assert "errors" not in problem

    problem = _problem(_post_raw(api, "/jobs", spec.replace(b"seed-cube", b"seed-\xffcube")), 400)
    assert problem["detail"].startswith("request body is not UTF-8: byte 0xff")
    assert "line 1 column" in problem["detail"] and "errors" not in problem

    for depth in (1000, 100_000):
        deep = b'{"scene": ' + b"[" * depth + b"]" * depth + b"}"
        problem = _problem(_post_raw(api, "/jobs", deep), 400)
        assert "nested too deeply" in problem["detail"], depth

    huge = _problem(_post_raw(api, "/jobs", spec.replace(b'"seed": 1', b'"seed": ' + b"9" * 5000)),
                    400)
    assert huge["detail"] == ("request body cannot be read as JSON: Exceeds the limit (4300 "
                              "digits) for integer string conversion")

    for content_type in ("text/plain", "application/x-www-form-urlencoded", None):
        problem = _problem(_post_raw(api, "/jobs", spec, content_type), 415)
        assert "Content-Type: application/json" in problem["detail"]
    problem = _problem(_post_raw(api, "/batches", spec, "text/plain"), 415)
    assert "'text/plain'" in problem["detail"]
    assert api.get("/jobs").json()["items"] == []

    # JSON under another JSON media type is JSON.
    accepted = _post_raw(api, "/jobs", spec, "application/merge-patch+json; charset=utf-8")
    assert accepted.status_code == 202, accepted.text


# Item 11 (sweep half): a bad sweep key or value names its real path.

def test_bad_sweep_keys_and_values_name_their_path(api: httpx.Client) -> None:
    def refused(sweep: dict[str, Any]) -> dict[str, Any]:
        return _problem(api.post("/batches", json={"base": TINY_JOB, "sweep": sweep}), 422)

    problem = refused({"": [1]})  # the request (it named base.body)
    assert _fields(problem) == ['sweep[""]'] and problem["errors"][0]["pointer"] == "#/sweep/"
    assert problem["errors"][0]["rule"] == "sweep_path"
    assert _fields(refused({"filter..particles": [1]})) == ['sweep["filter..particles"]']
    assert _fields(refused({"scene.": [1]})) == ['sweep["scene."]']
    # Reaching inside the seed would silently do nothing: the seed is set per repeat.
    assert _fields(refused({"seed.x": [1]})) == ['sweep["seed.x"]']
    overlap = refused({"scene": [{"preset": "seed-cube"}], "scene.frames": [10]})
    assert _fields(overlap) == ['sweep["scene.frames"]']
    assert overlap["errors"][0]["rule"] == "sweep_overlap"
    # Values: the key and the index of the bad value, even behind another key.
    problem = refused({"filter.particles": [100, 200], "scene.frames": [10, -1]})
    assert _fields(problem) == ["sweep.scene.frames[1]"]
    assert problem["errors"][0]["pointer"] == "#/sweep/scene.frames/1"
    # An error inside a swept object or list names the path inside the value.
    bodies = [{"kind": "cube", "edge_m": 2.0}, {"kind": "cube", "edge_m": -1.0}]
    problem = refused({"scene.body": bodies})
    assert _fields(problem) == ["sweep.scene.body[1].edge_m"]
    assert problem["errors"][0]["pointer"] == "#/sweep/scene.body/1/edge_m"
    problem = refused({"radii_mm": [[50], [50, -5]]})
    assert _fields(problem) == ["sweep.radii_mm[1][1]"]
    assert problem["errors"][0]["pointer"] == "#/sweep/radii_mm/1/1"
    # A key reaching inside a number names that key, not the base.
    assert _fields(refused({"filter.particles.x": [5]})) == ["sweep.filter.particles.x[0]"]
    assert _fields(refused({"filter.nonsense": [5]})) == ["sweep.filter.nonsense[0]"]
    assert api.get("/jobs").json()["items"] == []


# Item 12: an empty secret is a configuration error.

@pytest.mark.parametrize("variable", ["MOCAP_API_TOKEN", "MOCAP_READ_TOKEN"])
def test_an_empty_token_refuses_to_start_the_api(variable: str, tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO), variable: "",
           "MOCAP_DATABASE_URL": f"sqlite:///{tmp_path / 'never.db'}"}
    for command in (["-m", "api", "--port", str(free_port())],
                    ["-m", "uvicorn", "api.main:app", "--port", str(free_port())]):
        started = subprocess.run([sys.executable, *command], cwd=REPO, env=env,
                                 capture_output=True, text=True, timeout=120, check=False)
        assert started.returncode != 0, command
        lines = started.stderr.strip().splitlines()
        assert lines[-1] == (f"mocap-pf API: configuration error: {variable} is set but empty: "
                             "set it to a secret, or unset it to run without that token"), command
        assert "Traceback" not in started.stderr and "Uvicorn running" not in started.stderr
        if command[1] == "api":
            assert started.returncode == 2 and len(lines) == 1 and started.stdout == ""
    assert not (tmp_path / "never.db").exists()


# Item 18: a batch is cancelled in one request.

def test_a_batch_is_cancelled_at_once(
    api: httpx.Client, clean: Backend, procs: Processes
) -> None:
    body = {"base": long_job(frames=4000), "sweep": {"filter.particles": [1000, 1001]},
            "repeats": 3}
    batch_id = api.post("/batches", json=body).json()["id"]
    _problem(api.post("/batches/999/cancel"), 404)
    procs.worker(clean)
    jobs = api.get("/jobs", params={"batch": batch_id}).json()["items"]
    running = wait_for(lambda: [j["id"] for j in jobs
                                if api.get(f"/jobs/{j['id']}").json()["status"] == "running"])
    response = api.post(f"/batches/{batch_id}/cancel")
    assert response.status_code == 202, response.text
    assert response.json() == {"id": batch_id, "cancelled": 5, "stopping": 1,
                               "counts": {"cancelled": 5, "running": 1}}
    assert clean.rows("SELECT count(*) FROM jobs WHERE batch_id = :b AND status = 'queued'",
                      b=batch_id)[0][0] == 0
    stopped = wait_status(api, running[0], timeout_s=60)
    assert stopped["status"] == "cancelled"
    batch = api.get(f"/batches/{batch_id}").json()
    assert batch["counts"] == {"cancelled": 6} and batch["done"] is True
    again = api.post(f"/batches/{batch_id}/cancel")
    assert again.status_code == 200
    assert again.json() == {"id": batch_id, "cancelled": 0, "stopping": 0,
                            "counts": {"cancelled": 6}}


def test_cancelling_a_batch_leaves_finished_jobs_and_other_batches(
    api: httpx.Client, clean: Backend, procs: Processes
) -> None:
    first = api.post("/batches", json={"base": TINY_JOB, "repeats": 2}).json()["id"]
    procs.worker(clean)
    wait_for(lambda: api.get(f"/batches/{first}").json()["done"], 120)
    procs.stop_all()  # no worker: the next batch stays queued
    second = api.post("/batches", json={"base": TINY_JOB, "repeats": 3}).json()["id"]
    single = api.post("/jobs", json=TINY_JOB).json()["id"]
    done = api.post(f"/batches/{first}/cancel")
    assert done.status_code == 200
    assert done.json() == {"id": first, "cancelled": 0, "stopping": 0,
                           "counts": {"succeeded": 2}}
    assert api.get(f"/batches/{second}").json()["counts"] == {"queued": 3}
    response = api.post(f"/batches/{second}/cancel")
    assert response.status_code == 200 and response.json()["cancelled"] == 3
    assert api.get(f"/jobs/{single}").json()["status"] == "queued"
    assert api.get(f"/batches/{first}").json()["counts"] == {"succeeded": 2}
