"""The dashboard's downsampled overview: bounded size, spikes and occlusions kept."""

from __future__ import annotations

import httpx
import numpy as np

from api.routers.dashboard import _binned_optional, bin_max, frame_bins
from tests.service.fixtures import Backend, Processes, wait_for


def test_frame_bins_cover_every_frame_once():
    assert frame_bins(50, 100).tolist() == list(range(50))
    starts = frame_bins(10_000, 2000)
    assert starts.size == 2000 and starts[0] == 0 and np.all(np.diff(starts) == 5)
    odd = frame_bins(1001, 100)
    assert odd.size == 100 and odd[0] == 0 and odd[-1] < 1001


def test_bin_max_keeps_spikes_and_nan():
    values = np.zeros((10, 2))
    values[7, 0] = 5.0
    values[:, 1] = np.nan
    pooled = bin_max(values, np.array([0, 5]))
    assert pooled[:, 0].tolist() == [0.0, 5.0]
    assert np.isnan(pooled[:, 1]).all()
    counts = np.array([[0], [3], [1], [0]])
    assert bin_max(counts, np.array([0, 2])).ravel().tolist() == [3, 1]


def test_optional_arrays_keep_unobservable_frames_and_missing_ones_are_null():
    observable = np.ones((10, 2), dtype=bool)
    observable[7, 1] = False
    binned = _binned_optional(observable, "observable", np.array([0, 5]))
    assert binned.tolist() == [[True, True], [True, False]]
    bound = np.arange(20, dtype=np.float32).reshape(10, 2)
    assert _binned_optional(bound, "pcrb_rmse_mm", np.array([0, 5]))[:, 0].tolist() == [8.0, 18.0]
    assert _binned_optional(None, "smoothed_errors_mm", np.array([0])) is None


def test_overview_endpoint_is_bounded(sqlite_backend: Backend, procs: Processes) -> None:
    url = procs.server(sqlite_backend)
    procs.worker(sqlite_backend)
    body = {
        "scene": {"preset": "seed-cube", "frames": 600},
        "filter": {"particles": 100},
        "seed": 2,
    }
    job = httpx.post(f"{url}/jobs", json=body, timeout=30).json()
    wait_for(
        lambda: httpx.get(f"{url}/jobs/{job['id']}", timeout=30).json()["status"] == "succeeded",
        timeout_s=120,
    )
    ov = httpx.get(
        f"{url}/jobs/{job['id']}/overview", params={"max_frames": 100}, timeout=30
    ).json()
    full = httpx.get(f"{url}/jobs/{job['id']}/errors", timeout=30).json()
    assert ov["frame_count"] == 600 and len(ov["frames"]) == 100
    assert np.array(ov["truth_m"]).shape == (100, 8, 2)
    assert np.array(ov["visible"]).shape == (100, 8, 5)
    errors = np.array([m["errors_mm"] for m in full["markers"]]).T  # (T, M)
    pooled = np.array(ov["errors_mm"])
    np.testing.assert_allclose(pooled[:, 0], errors.reshape(100, 6, 8).max(axis=1)[:, 0], rtol=1e-6)
    assert ov["summary"]["markers"][0]["marker"] == 1 and len(ov["cameras_m"]) == 5
    assert np.array(ov["pcrb_rmse_mm"], dtype=float).shape == (100, 8)
    assert np.array(ov["observable"]).shape == (100, 8) and np.array(ov["observable"]).all()
    assert ov["smoothed_errors_mm"] is None  # no smoother ran
    missing = httpx.get(f"{url}/jobs/999/overview", timeout=30)
    assert missing.status_code == 404
    assert missing.headers["content-type"].startswith("application/problem+json")
