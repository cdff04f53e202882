"""Repair jobs end to end (SQLite): an upload over the server's limit (413), upload Eb015pi.c3d,
validation of ``POST /jobs {repair}``, a delete refused while a repair job is queued, the real
worker process running the smoother, the typed summary, and the repaired file in three formats:
the C3D read back with ezc3d (filled samples have residual 0, measured ones keep their
coordinates), the CSV's ``filled`` and ``std_mm`` columns, the TRC through engine.formats.
Then a clip of it as a job's 3D truth (``"scene": {"recording_id": ...}``): the job's truth is
the recording, null where it has none."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import ezc3d
import httpx
import numpy as np

from engine.formats import MarkerRecording, read_markers
from tests.api.test_recordings import _problem, eb015pi, empty_recordings, upload, upload_csv
from tests.service.fixtures import Backend, Processes, wait_status

__all__ = ["eb015pi"]  # the fixture, shared with test_recordings


def test_a_repair_job_runs_in_the_worker_and_serves_repaired_files(
    sqlite_backend: Backend, procs: Processes, eb015pi: Path, tmp_path: Path
) -> None:
    sqlite_backend.reset()
    empty_recordings(sqlite_backend)
    limit = 200_000  # the upload limit of this server: Eb015pi.c3d (156,672 bytes) is under it
    url = procs.server(sqlite_backend, MOCAP_MAX_RECORDING_BYTES=str(limit))
    with httpx.Client(base_url=url, timeout=60) as api:
        data = eb015pi.read_bytes()
        assert len(data) < limit < len(data) + 100_000
        padded = data + bytes(100_000)
        body = _problem(api.post("/recordings?format=c3d", content=padded, headers={
            "content-type": "application/octet-stream"}), 413)
        assert "MOCAP_MAX_RECORDING_BYTES" in body["detail"] and str(limit) in body["detail"]
        _problem(api.post("/recordings", files={"file": ("e.c3d", padded)}), 413)
        recording = upload(api, eb015pi)
        labels = recording["labels"]
        rid = recording["id"]

        # validation names the field
        for body, field, rule in [
            ({"repair": {"recording_id": rid + 1000}}, "repair.recording_id", "unknown_recording"),
            ({"repair": {"recording_id": rid, "clusters": [[labels[0], "NOPE"]]}},
             "repair.clusters[0][1]", "unknown_label"),
            ({"repair": {"recording_id": rid, "method": "magic"}}, "repair.method",
             "unknown_method"),
            ({"repair": {"recording_id": rid, "max_fill_std_mm": 0}}, "repair.max_fill_std_mm",
             "greater_than"),
            ({"repair": {"recording_id": rid}, "scene": {"preset": "seed-cube"}}, "scene",
             "not_used_by_repair"),
        ]:
            error = _problem(api.post("/jobs", json=body), 422)["errors"][0]
            assert (error["field"], error["rule"]) == (field, rule), error

        response = api.post("/jobs", json={"name": "repair", "repair": {
            "recording_id": rid, "method": "smoother", "clusters": "auto",
            "max_fill_std_mm": 10, "max_gap_frames": 10}})  # the short gaps: a fast test
        assert response.status_code == 202, response.text
        job_id = response.json()["id"]
        assert response.headers["location"] == f"/jobs/{job_id}"
        in_use = _problem(api.delete(recording["url"]), 409)
        assert str(job_id) in in_use["detail"]
        _problem(api.get(f"/jobs/{job_id}/repaired.c3d"), 409)

        procs.worker(sqlite_backend)
        job = wait_status(api, job_id, timeout_s=120)
        assert job["status"] == "succeeded", job
        assert job["spec"] == {"repair": {"recording_id": rid, "method": "smoother",
                                          "clusters": "auto", "max_fill_std_mm": 10.0,
                                          "max_gap_frames": 10}}
        summary = api.get(f"/jobs/{job_id}/result").json()
        assert summary["kind"] == "repair" and summary["job_id"] == job_id
        model = api.get("/openapi.json").json()["components"]["schemas"]["RepairResultOut"]
        assert set(model["properties"]) == set(summary) and not model["additionalProperties"]
        assert summary["labels"] == labels and summary["rate_hz"] == 50.0
        missing = sum(round(m["missing_fraction"] * recording["frame_count"])
                      for m in recording["markers"])
        assert summary["missing"] == missing > 0
        still = summary["still_missing"]
        assert summary["filled"] + sum(still.values()) == missing
        assert summary["filled"] > 0 and still["not_fillable"] > 0  # the gaps over 10 frames
        per_marker = summary["markers"]
        assert [m["label"] for m in per_marker] == labels
        assert sum(m["filled"] for m in per_marker) == summary["filled"]
        for m in per_marker:
            assert m["filled"] + sum(m["still_missing"].values()) == m["missing"]
            if m["filled"]:
                assert 0 < m["fill_std_mm_median"] <= m["fill_std_mm_max"] <= 10.0
                assert m["model"]

        # CSV: filled and std_mm columns
        response = api.get(f"/jobs/{job_id}/repaired.csv")
        assert response.status_code == 200
        assert f'filename="job-{job_id}-repaired.csv"' in response.headers["content-disposition"]
        repaired = read_markers(response.content, format="csv")
        assert repaired.filled is not None and repaired.std_m is not None
        assert int(repaired.filled.sum()) == summary["filled"]
        header = next(csv.reader(io.StringIO(response.text)))
        assert "filled" in header and "std_mm" in header
        std_mm = repaired.std_m[repaired.filled] * 1000
        assert np.all(np.isfinite(std_mm)) and std_mm.max() <= 10.0 + 1e-9

        # C3D, read with ezc3d: the standard residual byte is 0 for a filled sample ("computed")
        # and 1 for a measured one (which ezc3d <= 1.7 reports as camera-mask bit 0, see
        # engine.formats.c3d), the word negative for a sample still missing
        response = api.get(f"/jobs/{job_id}/repaired.c3d")
        assert response.status_code == 200
        path = tmp_path / "repaired.c3d"
        path.write_bytes(response.content)
        c3d = ezc3d.c3d(str(path))
        residuals = c3d["data"]["meta_points"]["residuals"][0].T  # (T, M)
        measured_byte = c3d["data"]["meta_points"]["camera_masks"][0].T
        original = read_markers(eb015pi)
        measured = ~original.missing
        np.testing.assert_array_equal(residuals < 0, repaired.missing)
        np.testing.assert_array_equal(measured_byte & (residuals >= 0), measured)
        np.testing.assert_array_equal(~measured_byte & (residuals == 0), repaired.filled)
        assert int((residuals < 0).sum()) == sum(still.values())
        points_m = c3d["data"]["points"][:3].transpose(2, 1, 0) / 1000  # (T, M, 3)
        np.testing.assert_allclose(points_m[measured], original.positions_m[measured], atol=1e-6)
        np.testing.assert_allclose(points_m[repaired.filled],
                                   repaired.positions_m[repaired.filled], atol=1e-6)
        back = read_markers(response.content, format="c3d")
        assert back.filled is not None and back.std_m is not None
        np.testing.assert_array_equal(back.filled, repaired.filled)
        np.testing.assert_allclose(back.std_m[back.filled], repaired.std_m[repaired.filled],
                                   rtol=1e-5)

        response = api.get(f"/jobs/{job_id}/repaired.trc")
        assert response.status_code == 200
        trc = read_markers(response.content, format="trc")
        np.testing.assert_array_equal(trc.missing, repaired.missing)

        # a recording as a scene's 3D truth: 25 frames of it (two markers missing at first)
        clip = MarkerRecording(labels=original.labels, rate_hz=original.rate_hz,
                               positions_m=original.positions_m[35:60])
        assert clip.missing[0].sum() == 2 and not clip.missing[-1].any()
        clip_id = upload_csv(api, clip)
        for scene, field, rule in [
            ({"preset": "lab-8-cams", "recording_id": clip_id + 1000}, "scene.recording_id",
             "unknown_recording"),
            ({"preset": "lab-8-cams", "recording_id": clip_id, "motion": {"kind": "line"}},
             "scene.motion", "not_with_recording"),
        ]:
            error = _problem(api.post("/jobs", json={"scene": scene}), 422)["errors"][0]
            assert (error["field"], error["rule"]) == (field, rule), error
        response = api.post("/jobs", json={"scene": {"preset": "lab-8-cams",
                                                     "recording_id": clip_id},
                                           "filter": {"method": "ekf"}, "seed": 1})
        assert response.status_code == 202, response.text
        scene_job = wait_status(api, response.json()["id"], timeout_s=120)
        assert scene_job["status"] == "succeeded", scene_job
        assert scene_job["spec"]["scene"]["frames"] == 25
        truth = [np.array([[np.nan] * 3 if p is None else p for p in m["truth_m"]], dtype=float)
                 for m in api.get(f"/jobs/{scene_job['id']}/trajectories").json()["markers"]]
        np.testing.assert_allclose(np.stack(truth, axis=1), clip.positions_m, atol=1e-6)

        # the job is done: the recording can go, the repaired files stay
        assert api.delete(recording["url"]).status_code == 204
        assert api.get(f"/jobs/{job_id}/repaired.c3d").status_code == 200
        _problem(api.post("/jobs", json={"repair": {"recording_id": rid}}), 422)
