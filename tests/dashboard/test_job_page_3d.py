"""A 3D job in the dashboard (issues 13 and 16): every figure endpoint returns an image (the
camera view too), the JSON endpoints serve the room and the camera views (the served centroids
are the job's measurements), and the job page renders the room (the WebGL canvas, or the
fallback), the orthographic views, and a camera view that shows the centroids, all following
the frame slider."""

from __future__ import annotations

import io
from typing import Any

import httpx
import numpy as np
import pytest
from matplotlib.image import imread

from tests.dashboard.browser import ARTIFACTS
from tests.service.fixtures import wait_for

TIMEOUT_MS = 60_000
FRAMES = 100  # frames 91-99: some markers are seen by one camera only
JOB_3D: dict[str, Any] = {
    "scene": {"preset": "lab-8-cams-occluded", "frames": FRAMES},
    "filter": {"method": "bootstrap", "particles": 200},
    "seed": 2,
}


@pytest.fixture(scope="module")
def job(module_service: str) -> tuple[str, int]:
    url = module_service
    job_id = int(httpx.post(f"{url}/jobs", json=JOB_3D, timeout=30).json()["id"])
    wait_for(lambda: httpx.get(f"{url}/jobs/{job_id}", timeout=30).json()["status"]
             in {"succeeded", "failed"}, timeout_s=120)
    assert httpx.get(f"{url}/jobs/{job_id}", timeout=30).json()["status"] == "succeeded"
    return url, job_id


def _drawn(png: bytes) -> float:
    """Spread of the pixel values: 0 for a blank image."""
    return float(imread(io.BytesIO(png), format="png")[..., :3].std())


def test_figures_and_json_endpoints_of_a_3d_job(job: tuple[str, int]) -> None:
    url, job_id = job
    for name in ("scene", "trajectories", "errors", "chronogram", "ess"):
        png = httpx.get(f"{url}/jobs/{job_id}/figures/{name}.png", timeout=60)
        assert png.status_code == 200 and png.headers["content-type"] == "image/png", name
        assert _drawn(png.content) > 0.05, name
    svg = httpx.get(f"{url}/jobs/{job_id}/figures/scene.svg", timeout=60)
    assert svg.status_code == 200 and "front view" in svg.text and "3D view" in svg.text
    camera = httpx.get(f"{url}/jobs/{job_id}/figures/camera.png",
                       params={"camera": 3, "frame": 20}, timeout=60)
    assert camera.status_code == 200 and _drawn(camera.content) > 0.05
    for params, field in (({"camera": 8}, "camera"), ({"frame": FRAMES}, "frame")):
        wrong = httpx.get(f"{url}/jobs/{job_id}/figures/camera.png", params=params, timeout=30)
        assert wrong.status_code == 422 and field in wrong.json()["detail"]

    scene = httpx.get(f"{url}/jobs/{job_id}/scene", timeout=30).json()
    assert scene["dimension"] == 3 and np.shape(scene["cameras_m"]) == (8, 3)
    assert np.shape(scene["room"]["cameras"]["frustum_m"]) == (8, 4, 3)
    assert len(scene["room"]["occluders"]["polygons_m"]) == 3
    overview = httpx.get(f"{url}/jobs/{job_id}/overview", timeout=30).json()
    assert np.shape(overview["truth_m"]) == (FRAMES, 8, 3) and overview["room"] == scene["room"]
    cloud = httpx.get(f"{url}/jobs/{job_id}/cloud", params={"frame": 20}, timeout=30).json()
    assert np.shape(cloud["particles_m"])[1:] == (8, 3)

    measured = httpx.get(f"{url}/jobs/{job_id}/measurements", timeout=30).json()
    centroids = np.array([m["centroids_px"] for m in measured["markers"]], dtype=float)
    for c in (0, 3):
        answer = httpx.get(f"{url}/jobs/{job_id}/camera_view", params={"camera": c, "frame": 30},
                           timeout=30)
        assert answer.status_code == 200, answer.text
        view = answer.json()
        served = np.array(view["measured_px"], dtype=float)
        np.testing.assert_array_equal(served, centroids[:, 30, c])  # (M, 2), NaN = unseen
        assert view["seen"] == np.isfinite(served[:, 0]).tolist()
        assert np.all(np.array(view["truth_px"], dtype=float) >= 0)
        assert view["occluded"] == [not seen for seen in view["seen"]]  # all in view
    assert 0 < sum(view["seen"]) < 8  # at frame 30 the panels hide some markers from C4


def test_job_page_draws_the_room_and_the_camera_views(job: tuple[str, int], page: Any) -> None:
    url, job_id = job
    overview = httpx.get(f"{url}/jobs/{job_id}/overview", timeout=30).json()
    visible = overview["visible"]
    single = int((np.array(overview["cameras_not_seeing"]) == 8 - 1).sum())
    page.goto(f"{url}/#/jobs/{job_id}")
    page.locator("#summary-table tbody tr").nth(7).wait_for(timeout=TIMEOUT_MS)
    room = page.locator("#room-view")
    wait_for(lambda: room.get_attribute("data-renderer") is not None, timeout_s=60)
    camera = page.locator("#camera-canvas")
    wait_for(lambda: camera.get_attribute("data-frame") == "0", timeout_s=30)
    renderer = room.get_attribute("data-renderer")
    assert renderer in {"webgl", "fallback"}
    if renderer == "webgl":
        canvas = page.locator("#room-canvas")
        before = canvas.screenshot()
        assert _drawn(before) > 0.02
        assert canvas.get_attribute("data-seen") == str(sum(visible[0][0]))  # lines of sight
        marker = canvas.get_attribute("data-marker")
    chronogram = page.locator("#chronogram-canvas")
    assert chronogram.get_attribute("data-single-camera-cells") == str(single) != "0"
    # the orthographic views (the fallback, always there): top, then front
    scene = page.locator("#scene-canvas")
    top = scene.screenshot()
    page.select_option("#projection-select", "0,2")
    assert scene.screenshot() != top and _drawn(scene.screenshot()) > 0.02

    # C1, behind the panels, sees no marker: all 8 greyed as occluded
    assert camera.get_attribute("data-centroids") == "0"
    assert camera.get_attribute("data-occluded") == "8"
    slider = page.locator("#frame-slider")
    slider.fill("30")  # a frame where the panels hide markers from C4
    wait_for(lambda: camera.get_attribute("data-frame") == "30", timeout_s=30)
    page.select_option("#camera-select", "3")
    wait_for(lambda: camera.get_attribute("data-camera") == "3", timeout_s=30)
    view = httpx.get(f"{url}/jobs/{job_id}/camera_view", params={"camera": 3, "frame": 30},
                     timeout=30).json()
    assert camera.get_attribute("data-centroids") == str(sum(view["seen"])) != "0"
    assert camera.get_attribute("data-occluded") == str(sum(view["occluded"]))
    assert _drawn(camera.screenshot()) > 0.02
    whole = camera.screenshot()
    page.check("#camera-zoom")
    wait_for(lambda: camera.get_attribute("data-zoom") == "true", timeout_s=30)
    assert camera.screenshot() != whole
    assert camera.get_attribute("data-centroids") == str(sum(view["seen"]))
    if renderer == "webgl":
        assert canvas.get_attribute("data-frame-bin") == "30"
        assert canvas.get_attribute("data-marker") != marker  # the markers moved
        assert canvas.screenshot() != before
    page.screenshot(path=str(ARTIFACTS / "job-3d.png"), full_page=True)
