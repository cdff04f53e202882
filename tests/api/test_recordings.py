"""/recordings through HTTP on a real uvicorn server, on SQLite and PostgreSQL: upload a real C3D
(../shared/realdata/Eb015pi.c3d), its gaps against ezc3d's own reading, paging, downloads in the
three formats read back with engine.formats, delete, and the errors (corrupt file 422, an unknown
content type 415, a download a C3D cannot hold 409; the 413 over the upload limit is in
test_repair_jobs, whose server has a small one)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import ezc3d
import httpx
import numpy as np
import pytest

from engine.formats import MarkerRecording, markers_bytes, read_markers
from engine.formats.recording import runs_of
from tests.service.fixtures import Backend

PROBLEM = "application/problem+json"


@pytest.fixture(scope="session")
def eb015pi(shared_dir: Path) -> Path:
    """The real gait capture (26 markers, 50 Hz, real gaps)."""
    path = shared_dir / "realdata" / "Eb015pi.c3d"
    if not path.is_file():
        pytest.skip(f"no {path}")
    return path


def empty_recordings(backend: Backend) -> None:
    """Delete every recording (the service fixtures' reset leaves this table alone)."""
    with backend.db.writing() as connection:
        connection.exec_driver_sql("DELETE FROM recording_arrays")
        connection.exec_driver_sql("DELETE FROM recordings")


def upload_csv(api: httpx.Client, recording: MarkerRecording, name: str = "clip") -> int:
    """POST ``recording`` as the long marker CSV; its id (201 asserted)."""
    response = api.post(f"/recordings?name={name}", content=markers_bytes(recording, "csv"),
                        headers={"content-type": "text/csv"})
    assert response.status_code == 201, response.text
    recording_id: int = response.json()["id"]
    return recording_id


@pytest.fixture
def fresh(clean: Backend) -> Backend:
    """The backend, emptied, recordings included."""
    empty_recordings(clean)
    return clean


def _problem(response: httpx.Response, status: int) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body: dict[str, Any] = response.json()
    assert body["status"] == status and body["title"] and "Traceback" not in response.text
    return body


def upload(api: httpx.Client, path: Path) -> dict[str, Any]:
    """POST the file as multipart (field ``file``); the 201's body."""
    response = api.post("/recordings", files={"file": (path.name, path.read_bytes(),
                                                       "application/octet-stream")})
    assert response.status_code == 201, response.text
    body: dict[str, Any] = response.json()
    assert response.headers["location"] == f"/recordings/{body['id']}"
    return body


def _ezc3d_missing(path: Path) -> tuple[list[str], np.ndarray, float]:
    """Labels, the (T, M) missing mask (negative residual or all-zero point) and the rate, as
    ezc3d reads the file: the oracle."""
    c3d = ezc3d.c3d(str(path))
    points = c3d["data"]["points"][:3]  # (3, M, T)
    labels = [str(label).strip()
              for label in c3d["parameters"]["POINT"]["LABELS"]["value"][: points.shape[1]]]
    residuals = c3d["data"]["meta_points"]["residuals"][0]  # (M, T)
    missing = (residuals < 0) | np.all(points == 0, axis=0) | ~np.isfinite(points).all(axis=0)
    rate = float(c3d["parameters"]["POINT"]["RATE"]["value"][0])
    return labels, missing.T, rate


def test_upload_get_list_download_delete(api: httpx.Client, fresh: Backend,
                                         eb015pi: Path) -> None:
    created = upload(api, eb015pi)
    labels, missing, rate = _ezc3d_missing(eb015pi)
    assert created["format"] == "c3d" and created["name"] == "Eb015pi.c3d"
    assert created["labels"] == labels and created["marker_count"] == len(labels) == 26
    assert created["frame_count"] == missing.shape[0] and created["rate_hz"] == rate == 50.0
    assert created["size_bytes"] == eb015pi.stat().st_size
    assert missing.any()  # the file has real gaps
    got = api.get(created["url"]).json()
    assert got == created
    fractions = [marker["missing_fraction"] for marker in got["markers"]]
    np.testing.assert_allclose(fractions, missing.mean(axis=0))
    assert got["missing_fraction"] == pytest.approx(missing.mean())
    expected = [{"marker": labels[g.marker], "start": g.start, "length": g.length}
                for g in runs_of(missing)]
    assert got["gaps"] == expected
    longest = [max([g.length for g in runs_of(missing) if labels[g.marker] == label], default=0)
               for label in labels]
    assert [marker["longest_gap_frames"] for marker in got["markers"]] == longest

    # the raw body form, then paging newest first
    raw = api.post("/recordings?format=c3d&name=raw", content=eb015pi.read_bytes(),
                   headers={"content-type": "application/octet-stream"})
    assert raw.status_code == 201, raw.text
    second = raw.json()
    assert second["name"] == "raw" and second["gaps"] == created["gaps"]
    first_page = api.get("/recordings", params={"limit": 1}).json()
    assert [r["id"] for r in first_page["items"]] == [second["id"]]
    assert first_page["next_cursor"] == str(second["id"])
    last_page = api.get("/recordings", params={"limit": 1,
                                               "cursor": first_page["next_cursor"]}).json()
    assert [r["id"] for r in last_page["items"]] == [created["id"]]
    assert last_page["next_cursor"] is None

    original = read_markers(eb015pi)
    for fmt in ("c3d", "trc", "csv"):
        response = api.get(f"{created['url']}/markers", params={"format": fmt})
        assert response.status_code == 200, response.text
        disposition = response.headers["content-disposition"]
        assert f'filename="recording-{created["id"]}.{fmt}"' in disposition
        assert response.headers["content-type"].split(";")[0] == {
            "c3d": "application/octet-stream", "trc": "text/plain", "csv": "text/csv"}[fmt]
        back = read_markers(response.content, format=fmt)
        assert back.labels == original.labels and back.rate_hz == original.rate_hz
        np.testing.assert_array_equal(back.missing, missing)
        np.testing.assert_allclose(back.positions_m, original.positions_m, atol=1e-6)

    # a queued repair job (no worker here) holds the recording; cancelled, it lets it go
    job = api.post("/jobs", json={"repair": {"recording_id": created["id"]}})
    assert job.status_code == 202, job.text
    job_id = job.json()["id"]
    assert api.get(created["url"]).json()["repairs"] == [
        {"id": job_id, "status": "queued", "url": f"/jobs/{job_id}"}]
    assert api.get(second["url"]).json()["repairs"] == []
    assert str(job_id) in _problem(api.delete(created["url"]), 409)["detail"]
    assert api.post(f"/jobs/{job_id}/cancel").status_code == 200
    assert api.get(created["url"]).json()["repairs"][0]["status"] == "cancelled"
    assert api.delete(created["url"]).status_code == 204
    _problem(api.get(created["url"]), 404)
    _problem(api.delete(created["url"]), 404)
    assert [r["id"] for r in api.get("/recordings").json()["items"]] == [second["id"]]
    assert api.delete(second["url"]).status_code == 204


def test_unreadable_uploads_are_422_saying_why(api: httpx.Client, fresh: Backend,
                                               eb015pi: Path) -> None:
    data = eb015pi.read_bytes()
    octet = {"content-type": "application/octet-stream"}
    cases = [
        api.post("/recordings?format=c3d", content=data[:700], headers=octet),  # truncated
        api.post("/recordings", content=b"\x00" * 64, headers=octet),  # not any format
        api.post("/recordings", files={"file": ("x.c3d", b"not a c3d at all", "text/plain")}),
        api.post("/recordings", content=b"frame,marker\n1,2,3\n", headers={
            "content-type": "text/csv"}),
        api.post("/recordings?format=c3d", content=b"", headers=octet),
    ]
    for response in cases:
        body = _problem(response, 422)
        assert body["errors"][0]["field"] == "file" and body["detail"].startswith("file: ")
    assert "empty" in cases[-1].json()["detail"]
    missing_part = api.post("/recordings", files={"other": ("x.c3d", data, "text/plain")})
    assert _problem(missing_part, 422)["errors"][0]["rule"] == "missing"
    _problem(api.post("/recordings", json={"file": "x"}), 415)
    assert api.get("/recordings").json()["items"] == []


def test_a_recording_a_c3d_cannot_hold_is_a_409_not_a_500(api: httpx.Client,
                                                          fresh: Backend) -> None:
    frames = 30_000  # more posterior stds than a C3D parameter section holds (~28,000)
    positions = np.zeros((frames, 1, 3))
    positions[:, 0, 0] = np.arange(frames) * 1e-3
    filled = np.ones((frames, 1), dtype=bool)
    big = MarkerRecording(labels=("M1",), rate_hz=100.0, positions_m=positions, filled=filled,
                          std_m=np.full((frames, 1), 0.002))
    response = api.post("/recordings", content=markers_bytes(big, "csv"),
                        headers={"content-type": "text/csv"})
    assert response.status_code == 201, response.text
    url = response.json()["url"]
    body = _problem(api.get(f"{url}/markers", params={"format": "c3d"}), 409)
    assert "C3D" in body["detail"] and "CSV" in body["detail"]
    back = read_markers(api.get(f"{url}/markers", params={"format": "csv"}).content, "csv")
    assert back.std_m is not None and big.std_m is not None
    np.testing.assert_allclose(back.std_m, np.full((frames, 1), 0.002))
