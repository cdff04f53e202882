"""A recording as a job's 3D truth keeps its frame rate (SQLite, a real server and worker): a
50 Hz clip of Eb015pi on the 100 Hz lab-8-cams preset runs at frame_period_s 0.02, a given
frame_period_s that agrees is accepted, one that contradicts the recording is a 422 naming
scene.frame_period_s (as a contradicting scene.frames is). Its triangulation has no effective
sample size: GET /jobs/{id}/ess is null in every frame."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from engine.formats import MarkerRecording, read_markers
from tests.api.test_recordings import _problem, eb015pi, empty_recordings, upload_csv
from tests.service.fixtures import Backend, Processes, wait_status

__all__ = ["eb015pi"]  # the fixture, shared with test_recordings


def test_a_recordings_rate_sets_the_scenes_frame_period(
    sqlite_backend: Backend, procs: Processes, eb015pi: Path
) -> None:
    sqlite_backend.reset()
    empty_recordings(sqlite_backend)
    original = read_markers(eb015pi.read_bytes(), format="c3d")
    assert original.rate_hz == pytest.approx(50.0)
    clip = MarkerRecording(labels=original.labels, rate_hz=original.rate_hz,
                           positions_m=original.positions_m[35:55])
    url = procs.server(sqlite_backend)
    with httpx.Client(base_url=url, timeout=60) as api:
        clip_id = upload_csv(api, clip)
        assert api.get(f"/recordings/{clip_id}").json()["rate_hz"] == pytest.approx(50.0)
        scene = {"preset": "lab-8-cams", "recording_id": clip_id}  # the preset: 100 Hz
        job_filter = {"method": "triangulate", "gap_fill": "spline"}

        for given in (0.01, 0.021, "0.02"):  # the preset's 100 Hz, 5 % off, not a number
            problem = _problem(api.post("/jobs", json={
                "scene": {**scene, "frame_period_s": given}, "filter": job_filter,
                "seed": 0}), 422)
            error = problem["errors"][0]
            assert (error["field"], error["rule"]) == ("scene.frame_period_s",
                                                       "contradicts_recording"), problem
            assert "50 Hz" in error["message"] and f"recording {clip_id}" in error["message"]
        error = _problem(api.post("/jobs", json={"scene": {**scene, "frames": 30}}),
                         422)["errors"][0]
        assert error["field"] == "scene.frames", error  # the frames rule it mirrors

        ids = []
        for extra in ({}, {"frame_period_s": 0.02}):  # from the recording, or given and equal
            response = api.post("/jobs", json={"scene": {**scene, **extra},
                                               "filter": job_filter, "seed": 0})
            assert response.status_code == 202, response.text
            ids.append(response.json()["id"])
        procs.worker(sqlite_backend)
        for job_id in ids:
            job = wait_status(api, job_id, timeout_s=120)
            assert job["status"] == "succeeded", job
            assert job["spec"]["scene"]["frame_period_s"] == pytest.approx(0.02, rel=1e-12)
            assert job["spec"]["scene"]["frames"] == 20
        first, second = (api.get(f"/jobs/{i}/result").json() for i in ids)
        assert first["markers"] == second["markers"]  # the same run
        # triangulate ran no particles: no ESS (null every frame, not a made-up 1.0)
        assert first["particles"] is None and all(m["mean_ess"] is None
                                                  for m in first["markers"])
        series = api.get(f"/jobs/{ids[0]}/ess").json()["markers"]
        assert len(series) == len(clip.labels)
        assert all(m["ess"] == [None] * 20 and len(m["degenerate"]) == 20 for m in series)
        csv_text = api.get(f"/jobs/{ids[0]}/ess", params={"format": "csv"}).text
        header, row = csv_text.splitlines()[:2]
        assert row.split(",")[header.split(",").index("ess")] == ""
