"""A real gait capture (26 markers, 450 frames, its own gaps) as the truth of a scene."""

import numpy as np
import pytest

from engine import RunSpec, run
from engine.presets import ring_cameras
from engine.recordings import explicit_motion, load_marker_csv, planar_truth_m


@pytest.fixture(scope="module")
def recording(shared_dir):
    return load_marker_csv(shared_dir / "realdata" / "Eb015pi_markers.csv")


def test_loader_reads_the_recording(recording):
    assert len(recording.marker_names) == 26
    assert recording.positions_mm.shape == (450, 26, 3)
    assert recording.time_s[1] == pytest.approx(0.02)  # 50 Hz
    assert recording.missing_fraction == pytest.approx(0.0193, abs=5e-4)  # the README's 1.93 %


def test_real_trajectory_with_gaps_runs_and_skips_missing_truth(recording):
    truth = planar_truth_m(recording)  # sagittal plane, metres
    centre = np.nanmean(truth, axis=(0, 1))
    cameras = [
        {"position_m": [c["position_m"][0] + centre[0], c["position_m"][1] + centre[1]]}
        for c in ring_cameras(6, radius_m=4.0)
    ]
    spec = RunSpec.model_validate(
        {
            "scene": {
                "cameras": cameras,
                "motion": explicit_motion(truth),
                "frame_period_s": 0.02,
                "noise_std_rad": float(np.pi / 540),
            },
            "filter": {"particles": 500, "process_noise_m": 0.02},
            "seed": 4,
        }
    )
    result = run(spec)
    missing = np.isnan(truth[..., 0])
    errors = result.arrays["errors_mm"]
    assert np.array_equal(np.isnan(errors), missing)  # no error where the recording has no sample
    assert not result.arrays["visible"][missing].any()  # and no simulated measurement there
    assert np.isfinite(result.arrays["estimates_m"]).all()
    for m, row in enumerate(result.summary["markers"]):
        assert row["frames_evaluated"] == int((~missing[:, m]).sum())
    gappy = [m for m in range(26) if missing[:, m].any()]
    assert len(gappy) == 10
    # Six cameras, fine noise: a marker's track is good to a few centimetres on average.
    assert max(r["mean_error_mm"] for r in result.summary["markers"]) < 60
