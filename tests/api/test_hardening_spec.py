"""Issue 11, items 3-6 and the recording half of 11, at the API: the exact requests of the
issue against a real uvicorn server on SQLite (spec validation does not depend on the
database), and a real worker for the one case that runs."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from engine import RunSpec
from store import queue
from tests.service.fixtures import (
    TINY_JOB,
    Backend,
    Processes,
    module_server,
    reset_client,
    wait_status,
)

PROBLEM = "application/problem+json"
BUDGET = 1_000_000
HUGE = 1e300


@pytest.fixture(scope="module")
def hardening_server(
    sqlite_backend: Backend, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[str]:
    yield from module_server(sqlite_backend, tmp_path_factory.mktemp("hardening"),
                             MOCAP_MAX_WORK_UNITS=str(BUDGET))


@pytest.fixture
def client(sqlite_backend: Backend, hardening_server: str) -> Iterator[httpx.Client]:
    yield from reset_client(sqlite_backend, hardening_server)


def _problem(response: httpx.Response, status: int) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    assert "Traceback" not in response.text
    body: dict[str, Any] = response.json()
    assert body["status"] == status
    return body


def _error(response: httpx.Response, field: str, status: int = 422) -> dict[str, Any]:
    """The problem's error on ``field`` (it must be there, and named in the detail)."""
    problem = _problem(response, status)
    named = {e["field"]: e for e in problem["errors"]}
    assert field in named, problem
    assert field in problem["detail"]
    return named[field]


def _job(**parts: Any) -> dict[str, Any]:
    """TINY_JOB with ``scene`` / ``filter`` entries updated."""
    body: dict[str, Any] = {**TINY_JOB, "scene": dict(TINY_JOB["scene"]),
                            "filter": dict(TINY_JOB["filter"])}
    for part, fields in parts.items():
        if isinstance(fields, dict) and isinstance(body.get(part), dict):
            body[part].update(fields)
        else:
            body[part] = fields
    return body


def _data_job(scene: dict[str, Any], **filter_fields: Any) -> dict[str, Any]:
    """A seed-cube job whose scene carries data (a recording, explicit positions): no frames
    override, the data's length is the run's."""
    return {"scene": {"preset": "seed-cube", **scene},
            "filter": {"particles": 20, **filter_fields}, "seed": 1}


def _nothing_queued(client: httpx.Client) -> None:
    assert client.get("/jobs").json()["items"] == []


# Item 3: silent type coercion.


@pytest.mark.parametrize("particles", ["5000", True, 1000.0])
def test_particles_must_be_a_json_integer(client: httpx.Client, particles: Any) -> None:
    response = client.post("/jobs", json=_job(filter={"particles": particles}))
    error = _error(response, "filter.particles")
    assert error["message"].startswith("integer expected"), error
    assert error["pointer"] == "#/filter/particles"
    _nothing_queued(client)


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({**TINY_JOB, "seed": "1"}, "seed"),
        ({**TINY_JOB, "seed": True}, "seed"),
        ({**TINY_JOB, "cloud_particles": 10.0}, "cloud_particles"),
        (_job(scene={"frames": "20"}), "scene.frames"),
        (_job(filter={"smoother_lag_frames": 5.0, "smoother": "fixed_lag"}),
         "filter.smoother_lag_frames"),
        (_job(scene={"motion": {"kind": "random_walk", "seed": 2.0}}), "scene.motion.seed"),
    ],
)
def test_every_integer_is_strict(client: httpx.Client, body: dict[str, Any], field: str) -> None:
    assert _error(client.post("/jobs", json=body), field)["message"].startswith(
        "integer expected")
    _nothing_queued(client)


def test_sweeps_and_batches_are_strict_too(client: httpx.Client) -> None:
    swept = client.post("/batches", json={
        "base": TINY_JOB, "sweep": {"filter.particles": [100, "200"]}})
    assert _error(swept, "sweep.filter.particles[1]")["message"].startswith("integer expected")
    repeats = client.post("/batches", json={"base": TINY_JOB, "repeats": 2.0})
    assert _error(repeats, "repeats")["message"].startswith("integer expected")
    _nothing_queued(client)


def test_floats_still_accept_json_integers(client: httpx.Client) -> None:
    response = client.post("/jobs", json=_job(filter={"process_noise_m": 1},
                                              scene={"noise_std_rad": 1}))
    assert response.status_code == 202, response.text
    spec = client.get(response.headers["location"]).json()["spec"]
    assert spec["filter"]["process_noise_m"] == 1.0 and spec["scene"]["noise_std_rad"] == 1.0


# Item 4: numbers that overflow.

EXPLICIT_20 = [[[0.1 * k + m, 0.3 * m] for m in range(3)] for k in range(20)]


@pytest.mark.parametrize(
    ("body", "field"),
    [
        (_job(filter={"process_noise_m": HUGE}), "filter.process_noise_m"),
        (_job(filter={"prior_std_m": HUGE}), "filter.prior_std_m"),
        (_job(filter={"motion_model": "constant_velocity"}, scene={"frame_period_s": HUGE}),
         "scene.frame_period_s"),
        (_job(scene={"body": {"kind": "cube", "edge_m": HUGE}}), "scene.body.edge_m"),
        (_job(scene={"motion": {"kind": "circle", "radius_m": HUGE}}), "scene.motion.radius_m"),
        (_data_job({"motion": {
            "kind": "explicit", "positions_m": [[[HUGE, 0.0]] * 3, *EXPLICIT_20[1:]]}}),
         "scene.motion.positions_m[0][0][0]"),
        (_job(scene={"noise_std_rad": HUGE}), "scene.noise_std_rad"),
        (_job(filter={"accel_noise_m_s2": HUGE}), "filter.accel_noise_m_s2"),
        (_job(scene={"cameras": [{"position_m": [HUGE, 0.0]}]}), "scene.cameras[0].position_m[0]"),
        ({**TINY_JOB, "radii_mm": [HUGE]}, "radii_mm[0]"),
    ],
)
def test_magnitudes_that_overflow_are_422_naming_the_field(
    client: httpx.Client, body: dict[str, Any], field: str
) -> None:
    error = _error(client.post("/jobs", json=body), field)
    assert error["rule"] == "less_than_equal", error
    _nothing_queued(client)


def test_a_stored_spec_beyond_the_limits_fails_its_job_never_succeeds_with_null_metrics(
    client: httpx.Client, sqlite_backend: Backend, procs: Processes
) -> None:
    """A job stored before the limits (the 1e300 cube that used to succeed with every ERM
    null): the worker fails it with a message naming the field."""
    spec = RunSpec.model_validate(TINY_JOB).model_dump(mode="json")
    spec["scene"]["body"]["edge_m"] = HUGE
    job_id, _ = queue.submit(sqlite_backend.db, queue.NewJob(spec=spec, work_units=1),
                             max_attempts=1)
    procs.worker(sqlite_backend)
    job = wait_status(client, job_id, timeout_s=120)
    assert job["status"] == "failed", job
    assert "edge_m" in job["error"] and "less than or equal to 100000" in job["error"]
    _problem(client.get(f"/jobs/{job_id}/result"), 409)


# Item 5: the work budget counts the real work; list sizes are bounded.


def test_the_budget_counts_cameras(client: httpx.Client) -> None:
    # 200 x 8 x 200 x 20 = 6.4e6 likelihood terms > 1e6 (particles x markers x frames was 32 000)
    cameras = [{"position_m": [float(i) - 100.0, 20.0]} for i in range(200)]
    error = _error(client.post("/jobs", json=_job(scene={"cameras": cameras})),
                   "filter.particles", 413)
    assert error["rule"] == "work_budget" and "x 200 x 20" in error["message"]
    _nothing_queued(client)


def test_the_budget_counts_obstacles(client: httpx.Client) -> None:
    # occlusion: 8 markers x 5 cameras x 1000 obstacles x 50 frames = 2e6 > 1e6
    walls = [{"start_m": [0.01 * i, 30.0], "end_m": [0.01 * i, 31.0]} for i in range(1000)]
    body = _job(scene={"frames": 50, "obstacles": walls})
    error = _error(client.post("/jobs", json=body), "scene.obstacles", 413)
    assert error["rule"] == "work_budget" and "x 1000 x 50" in error["message"]
    _nothing_queued(client)


def test_accepted_jobs_carry_the_real_work_units(client: httpx.Client) -> None:
    response = client.post("/jobs", json=TINY_JOB)
    assert response.status_code == 202
    job = client.get(response.headers["location"]).json()
    assert job["work_units"] == 200 * 8 * 5 * 20 + 8 * 5 * 3 * 20


@pytest.mark.parametrize(
    ("body", "field"),
    [
        (_job(scene={"cameras": [{"position_m": [float(i), 20.0]} for i in range(2000)]}),
         "scene.cameras"),
        (_job(scene={"obstacles": [{"start_m": [float(i), 1.0], "end_m": [float(i), 2.0]}
                                   for i in range(20000)]}), "scene.obstacles"),
        ({**TINY_JOB, "radii_mm": [float(r) for r in range(1, 20001)]}, "radii_mm"),
        (_job(scene={"body": {"kind": "markers",
                              "offsets_m": [[0.001 * i, 0.0] for i in range(2000)]}}),
         "scene.body.offsets_m"),
    ],
)
def test_list_sizes_over_the_limits_are_422(
    client: httpx.Client, body: dict[str, Any], field: str
) -> None:
    assert _error(client.post("/jobs", json=body), field)["rule"] == "too_long"
    _nothing_queued(client)


# Item 6: fields silently ignored.


def _recording(frames: int, markers: int = 2, cameras: int = 5) -> dict[str, Any]:
    return {"bearings_rad": [[[0.1 * c for c in range(cameras)]] * markers] * frames}


def test_frames_beside_a_recording_is_an_error_naming_both(client: httpx.Client) -> None:
    body = _data_job({"recording": _recording(5), "frames": 500},
                     prior_mean_m=[[0.0, 0.0], [1.0, 0.0]])
    error = _error(client.post("/jobs", json=body), "scene.frames")
    assert "scene.recording.bearings_rad" in error["message"] and "5 frames" in error["message"]
    _nothing_queued(client)


def test_frames_beside_explicit_positions_is_an_error_naming_both(client: httpx.Client) -> None:
    positions = [[[0.01 * k + m, 0.5 * m] for m in range(8)] for k in range(580)]
    body = _data_job({"motion": {"kind": "explicit", "positions_m": positions}, "frames": 50})
    error = _error(client.post("/jobs", json=body), "scene.frames")
    assert "scene.motion.positions_m" in error["message"] and "580" in error["message"]
    _nothing_queued(client)
    # Without frames the positions' length is the run's, and the stored spec says so.
    del body["scene"]["frames"]
    response = client.post("/jobs", json=body)
    assert response.status_code == 202, response.text
    scene = client.get(response.headers["location"]).json()["spec"]["scene"]
    assert scene["frames"] == 580 and scene["body"] is None


def test_a_body_beside_explicit_positions_is_an_error(client: httpx.Client) -> None:
    positions = [[[0.01 * k + m, 0.5 * m] for m in range(8)] for k in range(20)]
    body = _data_job({"motion": {"kind": "explicit", "positions_m": positions},
                      "body": {"kind": "markers", "offsets_m": [[0, 0], [1, 0], [0, 1]]}})
    error = _error(client.post("/jobs", json=body), "scene.body")
    assert "scene.motion.positions_m" in error["message"]
    _nothing_queued(client)


def test_simulation_fields_beside_a_recording_are_errors(client: httpx.Client) -> None:
    cameras = RunSpec.model_validate(TINY_JOB).scene.model_dump(mode="json")["cameras"]
    scene = {"cameras": cameras, "recording": _recording(4), "body": {"kind": "cube"}}
    body = {"scene": scene, "filter": {"particles": 50}}
    assert "recording" in _error(client.post("/jobs", json=body), "scene.body")["message"]
    scene = {"cameras": cameras, "recording": _recording(4), "dropout_p": 0.2}
    _error(client.post("/jobs", json={**body, "scene": scene}), "scene.dropout_p")
    _nothing_queued(client)


def test_a_preset_with_a_frames_override_keeps_working(client: httpx.Client) -> None:
    response = client.post("/jobs", json=TINY_JOB)  # {"preset": "seed-cube", "frames": 20}
    assert response.status_code == 202, response.text
    assert client.get(response.headers["location"]).json()["spec"]["scene"]["frames"] == 20


# Item 11, the recording half: name the real path.


def test_a_recording_with_the_wrong_number_of_cameras_names_the_row(
    client: httpx.Client,
) -> None:
    recording = _recording(6)
    recording["bearings_rad"][3] = [[0.1, 0.2, 0.3, 0.4]] * 2  # 4 bearings, 5 cameras
    body = _data_job({"recording": recording}, prior_mean_m=[[0, 0], [1, 0]])
    error = _error(client.post("/jobs", json=body), "scene.recording.bearings_rad[3][0]")
    assert error["pointer"] == "#/scene/recording/bearings_rad/3/0"
    assert "4 bearings for 5 cameras" in error["message"]


def test_ragged_recording_rows_name_the_frame(client: httpx.Client) -> None:
    recording = _recording(6)
    recording["bearings_rad"][3] = recording["bearings_rad"][3][:1]
    body = _data_job({"recording": recording}, prior_mean_m=[[0, 0], [1, 0]])
    error = _error(client.post("/jobs", json=body), "scene.recording.bearings_rad[3]")
    assert error["pointer"] == "#/scene/recording/bearings_rad/3"
    assert "frame 3 has 1 markers" in error["message"]


def test_a_truth_of_the_wrong_shape_names_the_truth(client: httpx.Client) -> None:
    recording = {**_recording(6), "truth_m": [[[0.0, 0.0], [1.0, 0.0]]] * 5}
    body = _data_job({"recording": recording})
    error = _error(client.post("/jobs", json=body), "scene.recording.truth_m")
    assert "(T, M, 2) = (6, 2, 2)" in error["message"]
    recording["truth_m"] = [[[0.0, 0.0], [1.0, 0.0]]] * 2 + [[[0.0, 0.0]]] * 4
    error = _error(client.post("/jobs", json=body), "scene.recording.truth_m[2]")
    assert "frame 2 has 1 markers" in error["message"]
    _nothing_queued(client)
