"""The issue-13 audit's 3D spec defects at the API: a real uvicorn server on SQLite, and a real
worker for the stored spec that used to fail there (a motion with ``orientation``). Bad input
is a 422 at POST naming the field and the rule, never a 202 that fails in the worker."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.service.fixtures import Backend, Processes, module_server, reset_client, wait_status

PROBLEM = "application/problem+json"
BUDGET = 1_000_000_000
CAMERA = {"kind": "pinhole", "position_m": [4.5, 0, 2.6], "look_at_m": [0, 0, 0.9],
          "focal_px": 1400, "image_size_px": [2048, 1088]}
OTHER = {**CAMERA, "position_m": [-4.5, 0, 2.6]}


@pytest.fixture(scope="module")
def server_3d(sqlite_backend: Backend, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    yield from module_server(sqlite_backend, tmp_path_factory.mktemp("hardening-3d"),
                             MOCAP_MAX_WORK_UNITS=str(BUDGET))


@pytest.fixture
def client(sqlite_backend: Backend, server_3d: str) -> Iterator[httpx.Client]:
    yield from reset_client(sqlite_backend, server_3d)


def _error(response: httpx.Response, field: str) -> dict[str, Any]:
    """The 422 problem's error on ``field`` (named in the detail too); nothing was queued."""
    assert response.status_code == 422, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    problem: dict[str, Any] = response.json()
    named = {e["field"]: e for e in problem["errors"]}
    assert field in named, problem
    assert field in problem["detail"]
    return named[field]


def _nothing_queued(client: httpx.Client) -> None:
    assert client.get("/jobs").json()["items"] == []


def test_a_motion_with_an_orientation_runs_in_the_worker(
    client: httpx.Client, sqlite_backend: Backend, procs: Processes
) -> None:
    body = {"scene": {"preset": "lab-8-cams", "frames": 10, "motion": {
        "kind": "circle", "centre_m": [0, 0, 1], "radius_m": 1,
        "orientation": {"kind": "spin", "axis": [0, 0, 1], "rate_rad_s": 3}}},
        "filter": {"method": "ekf"}, "seed": 1}
    response = client.post("/jobs", json=body)
    assert response.status_code == 202, response.text
    stored = client.get(response.headers["location"]).json()["spec"]["scene"]["motion"]
    assert "rotation_rad" not in stored and stored["orientation"]["rate_rad_s"] == 3
    procs.worker(sqlite_backend)
    job = wait_status(client, response.json()["id"], timeout_s=180)
    assert job["status"] == "succeeded", job


def test_a_scene_noise_over_a_3d_preset_is_stored_for_its_cameras(client: httpx.Client) -> None:
    body = {"scene": {"preset": "lab-8-cams", "frames": 20, "noise_std_px": 1.0},
            "filter": {"method": "triangulate"}}
    response = client.post("/jobs", json=body)
    assert response.status_code == 202, response.text
    scene = client.get(response.headers["location"]).json()["spec"]["scene"]
    assert scene["noise_std_px"] == 1.0
    assert all(camera["noise_std_px"] is None for camera in scene["cameras"])


def test_a_scene_noise_no_camera_takes_is_a_422(client: httpx.Client) -> None:
    own = {**CAMERA, "noise_std_px": 0.5}
    body = {"scene": {"preset": "lab-8-cams", "frames": 20, "noise_std_px": 1.0,
                      "cameras": [own, {**OTHER, "noise_std_px": 0.5}]},
            "filter": {"method": "triangulate"}}
    error = _error(client.post("/jobs", json=body), "scene.noise_std_px")
    assert "every camera gives its own" in error["message"]
    _nothing_queued(client)


def test_a_near_zero_up_is_a_422_naming_it(client: httpx.Client) -> None:
    body = {"scene": {"preset": "lab-8-cams", "frames": 20,
                      "cameras": [{**CAMERA, "up": [0, 0, 1e-300]}, OTHER]},
            "filter": {"method": "triangulate"}}
    error = _error(client.post("/jobs", json=body), "scene.cameras[0].up")
    assert "length at least" in error["message"]
    _nothing_queued(client)


def test_an_explicit_marker_never_recorded_is_a_422_naming_the_prior(
    client: httpx.Client,
) -> None:
    positions = [[[0.1 * k, 0, 1], [None, None, None]] for k in range(10)]
    body = {"scene": {"cameras": [CAMERA, OTHER], "frame_period_s": 0.01,
                      "motion": {"kind": "explicit", "positions_m": positions}},
            "filter": {"method": "ekf"}}
    error = _error(client.post("/jobs", json=body), "filter.prior_mean_m")
    assert "marker(s) 2" in error["message"]
    _nothing_queued(client)
    body["filter"] = {"method": "triangulate"}  # needs no prior
    assert client.post("/jobs", json=body).status_code == 202


@pytest.mark.parametrize(
    ("centroid", "words"),
    [([956.29, None], "null (not seen) or two numbers"), ([-5000, 500], "outside camera 1")],
)
def test_a_half_null_or_outside_centroid_is_a_422_naming_it(
    client: httpx.Client, centroid: list[Any], words: str
) -> None:
    centroids = [[[[1000, 500], [1000, 500]]], [[[1001, 500], centroid]]]
    body = {"scene": {"cameras": [CAMERA, OTHER], "frame_period_s": 0.01,
                      "recording": {"centroids_px": centroids}},
            "filter": {"method": "triangulate"}}
    error = _error(client.post("/jobs", json=body), "scene.recording.centroids_px[1][0][1]")
    assert words in error["message"]
    _nothing_queued(client)
