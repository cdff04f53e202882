"""3D jobs whose method is no particle filter there, in the dashboard (issue 13, audit gaps 6
and 7), on a real server and worker with Chromium: the run table says what applied (no
particle count for the 3D rigid filter, the motion model triangulate does not have, the markers
of an explicit motion from the result), the summary table has one P(<= r) column per radius of
the job's radii_mm, the ESS card says there is none, and the study curve offers each radius."""

from __future__ import annotations

from typing import Any

import httpx
import numpy as np
import pytest

from tests.dashboard.browser import ARTIFACTS, finished_job, run_rows
from tests.service.fixtures import wait_for

TIMEOUT_MS = 90_000
FRAMES = 30
MARKERS = 3  # an explicit motion of 3 markers (the lab cluster has 8)
LAB = {"preset": "lab-8-cams", "frames": FRAMES}


def _explicit_positions() -> list[list[list[float]]]:
    k = np.arange(FRAMES)[:, None]
    i = np.arange(MARKERS)[None, :]
    xyz = np.stack([0.1 * np.cos(0.1 * k) + 0.2 * i, 0.1 * np.sin(0.1 * k) + 0 * i,
                    1.0 + 0.05 * i + 0 * k], axis=-1)
    return xyz.tolist()


@pytest.fixture(scope="module")
def service(module_service: str) -> str:
    return module_service


def _open(page: Any, url: str, job_id: int, markers: int) -> None:
    page.goto(f"{url}/#/jobs/{job_id}")
    page.locator("#summary-table tbody tr").nth(markers - 1).wait_for(timeout=TIMEOUT_MS)


def test_particle_fields_of_a_3d_rigid_job_are_a_422_naming_them(service: str) -> None:
    answer = httpx.post(f"{service}/jobs", json={
        "scene": LAB, "filter": {"method": "rigid", "particles": 123, "ess_threshold": 0.3}},
        timeout=30)
    assert answer.status_code == 422, answer.text
    errors = {(e["field"], e["rule"]) for e in answer.json()["errors"]}
    assert errors == {("filter.particles", "not_used_by_method"),
                      ("filter.ess_threshold", "not_used_by_method")}
    assert "3D scene" in answer.json()["detail"]


def test_a_triangulated_explicit_motion_shows_its_markers_and_no_motion_model(
    service: str, page: Any
) -> None:
    body = {"scene": {**LAB, "motion": {"kind": "explicit", "positions_m": _explicit_positions()}},
            "filter": {"method": "triangulate", "gap_fill": "spline"}}
    body["scene"].pop("frames")  # the data's length
    job_id = finished_job(service, body)
    result = httpx.get(f"{service}/jobs/{job_id}/result", timeout=30).json()
    assert result["marker_count"] == MARKERS and result["radii_mm"] == [5.0, 20.0, 100.0]
    assert result["particles"] is None and result["resampling"] is None
    assert all(m["mean_ess"] is None for m in result["markers"])
    _open(page, service, job_id, MARKERS)

    run = run_rows(page)
    assert "particles" not in run and "resampling" not in run
    assert run["motion model"] == "none (per-frame triangulation)"
    assert run["gap fill"] == "spline"
    assert f"{MARKERS} markers, {FRAMES} frames" in run["scene"]
    assert "undefined" not in " ".join(run.values())

    headers = page.locator("#summary-table thead th").all_inner_texts()
    assert [h for h in headers if h.startswith("P(")] == ["P(≤5 mm)", "P(≤20 mm)", "P(≤100 mm)"]
    rows = page.locator("#summary-table tbody tr")
    assert rows.count() == MARKERS
    for m, marker in enumerate(result["markers"]):
        cells = dict(zip(headers, rows.nth(m).locator("td").all_inner_texts(), strict=True))
        for radius in (5, 20, 100):
            value = marker[f"p_within_{radius}mm"]
            assert cells[f"P(≤{radius} mm)"] == f"{100 * value:.1f} %"
    ess = page.locator("#ess-plot")
    assert ess.get_attribute("data-ess") == "none"
    assert "No effective sample size" in ess.inner_text()
    page.screenshot(path=str(ARTIFACTS / "job-3d-triangulate.png"), full_page=True)


def test_a_3d_rigid_job_shows_the_body_noise_not_particles(service: str, page: Any) -> None:
    job_id = finished_job(service, {"scene": LAB, "filter": {"method": "rigid", "smoother": "rts"}})
    spec = httpx.get(f"{service}/jobs/{job_id}", timeout=30).json()["spec"]
    assert not {"particles", "resampling", "ess_threshold"} & set(spec["filter"])
    _open(page, service, job_id, 8)
    run = run_rows(page)
    assert "particles" not in run and "resampling" not in run
    assert run["motion model"].startswith("rigid body, constant velocity (accel 150")
    assert "random_walk" not in run["motion model"]
    assert "8 markers" in run["scene"]
    headers = page.locator("#summary-table thead th").all_inner_texts()
    assert "P(≤5 mm) smoothed" in headers and "P(≤100 mm) smoothed" in headers
    assert page.locator("#ess-plot").get_attribute("data-ess") == "none"


def test_a_3d_ekf_job_shows_the_motion_model_the_data_chose(service: str, page: Any) -> None:
    # ekf's 3D default is motion_noise 'selected' (engine.spec.SELECTED_3D_METHODS)
    job_id = finished_job(service, {"scene": LAB, "filter": {"method": "ekf"}})
    result = httpx.get(f"{service}/jobs/{job_id}/result", timeout=30).json()
    chosen = result["motion_selection"]
    assert chosen is not None and result["markers"][0]["mean_ess"] is None
    _open(page, service, job_id, 8)
    motion = page.locator('.run-table tr[data-field="motion model"] td').nth(1)
    wait_for(lambda: "chosen by the data" in motion.inner_text()
             and motion.inner_text().startswith(chosen["motion_model"]), timeout_s=30)
    assert chosen["level_field"] in motion.inner_text()
    # iekf: the fixed random walk is its 3D default
    fixed = finished_job(service, {"scene": LAB, "filter": {"method": "iekf"}})
    _open(page, service, fixed, 8)
    spec = httpx.get(f"{service}/jobs/{fixed}", timeout=30).json()["spec"]["filter"]
    assert run_rows(page)["motion model"] == f"random_walk (step {spec['process_noise_m']} m)"
    ou = finished_job(service, {"scene": LAB, "filter": {
        "method": "ukf", "motion_model": "ornstein_uhlenbeck", "velocity_std_m_s": 0.5,
        "velocity_time_constant_s": 2.0}})
    _open(page, service, ou, 8)
    assert run_rows(page)["motion model"] == (
        "ornstein_uhlenbeck (velocity std 0.5 m/s, time constant 2 s)")


def test_a_3d_study_curve_offers_every_radius(service: str, page: Any) -> None:
    body = {"name": "3d particles", "base": {"scene": {"preset": "lab-8-cams", "frames": 10},
                                             "filter": {"particles": 20}},
            "sweep": {"filter.particles": [20, 40]}, "repeats": 1}
    batch = httpx.post(f"{service}/batches", json=body, timeout=30).json()
    page.goto(f"{service}/#/batches/{batch['id']}")
    counts = page.locator(".counts")
    wait_for(lambda: "2 succeeded" in counts.inner_text(), timeout_s=180)
    metric = page.locator("#study-metric")
    wait_for(lambda: metric.locator("option").count() == 5, timeout_s=30)
    assert metric.locator("option").all_inner_texts() == [
        "ERM (mm)", "P(error ≤ 5 mm)", "P(error ≤ 20 mm)", "P(error ≤ 100 mm)", "run time (s)"]
    page.select_option("#study-metric", "p5")
    plot = page.locator("#study-plot")
    wait_for(lambda: plot.get_attribute("data-markers") == "8", timeout_s=30)
    assert page.locator(".png-link").get_attribute("href").endswith("metric=p5")
    for metric_name, status in (("p5", 200), ("p20", 200), ("p100", 200), ("p7", 422),
                                ("q5", 422)):
        figure = httpx.get(f"{service}/batches/{batch['id']}/figures/study.png",
                           params={"metric": metric_name}, timeout=60)
        assert figure.status_code == status, (metric_name, figure.text[:200])


def test_a_3d_rigid_spec_stored_with_its_particle_count_still_reads() -> None:
    """Figures re-validate a job's stored spec: one stored before the 3D rigid filter stopped
    taking particle fields (it carried particles, resampling, ess_threshold) reads without
    them."""
    from engine.spec import RunSpec, stored_run_spec

    now = RunSpec.model_validate({"scene": LAB, "filter": {"method": "rigid"}})
    old = now.model_dump(mode="json")
    old["filter"] |= {"particles": 5000, "resampling": "multinomial", "ess_threshold": 0.5}
    assert stored_run_spec(old) == now
