"""The per-frame consistency test (engine.consistency): quiet when the filter's model is right,
loud when it has lost the target, for the rigid filter and for the others."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from engine import RunSpec, run
from engine.consistency import (
    CONSISTENCY_ALPHA,
    LOST_AFTER_FRAMES,
    ConsistencyTrace,
    bearing_nis,
    inconsistency_message,
)
from engine.filters import FilterHooks
from engine.filters.rigid import rigid
from engine.robustness import robustness_scenes
from engine.spec import FilterSpec
from tests.engine.test_rigid_robustness import pose_model_scene

ROOT = Path(__file__).resolve().parents[2]


def test_nis_of_a_linear_gaussian_prediction_is_chi_square():
    """Exact case: the prediction is the truth's own distribution and the noise tiny against
    the range, so NIS ~ chi2(C): mean C, and the 0.1 % tail holds 0.1 % of draws."""
    rng = np.random.default_rng(0)
    cameras = np.array([[0.0, 10.0], [10.0, 0.0], [-8.0, -8.0]])
    noise = np.array([0.01, 0.02, 0.015])
    cov = np.array([[[0.02**2, 0.0001], [0.0001, 0.03**2]]])
    mean = np.array([[0.5, -0.2]])
    values = []
    for _ in range(4000):
        x = mean[0] + np.linalg.cholesky(cov[0]) @ rng.standard_normal(2)
        z = np.arctan2(x[1] - cameras[:, 1], x[0] - cameras[:, 0]) + noise * rng.standard_normal(3)
        nis, dof = bearing_nis(mean, cov, z[None, :], cameras, noise)
        assert dof == 3
        values.append(nis)
    trace = ConsistencyTrace.from_nis(np.array(values), np.full(len(values), 3.0))
    assert 2.85 < np.mean(values) < 3.15
    assert trace.inconsistent.mean() < 4 * CONSISTENCY_ALPHA


def test_rigid_filter_is_consistent_on_its_own_model():
    """Data simulated from the rigid filter's pose model at its settings: false alarms near the
    nominal rate, NIS per bearing near 1."""
    spec = FilterSpec(
        method="rigid",
        rigid_noise="fixed",
        particles=3000,
        accel_noise_m_s2=20.0,
        angular_accel_noise_rad_s2=5.0,
        prior_std_m=0.001,
        prior_velocity_std_m_s=3.0,
        prior_angular_velocity_std_rad_s=1.0,
    )
    flagged, per_bearing = [], []
    for seed in range(4):
        problem, _ = pose_model_scene(seed, 150, 20.0, 5.0)
        out = rigid(problem, spec, np.random.default_rng(seed), FilterHooks())
        assert out.consistency is not None
        flagged.append(out.consistency.inconsistent.mean())
        per_bearing.append(np.mean(out.consistency.nis / out.consistency.dof))
    assert np.mean(flagged) < 0.01, flagged
    assert 0.8 < np.mean(per_bearing) < 1.25, per_bearing


def test_bootstrap_on_a_random_walk_truth_is_consistent():
    """The posterior-predictive test of the per-marker filters, where the truth follows their
    random walk exactly."""
    result = run(
        RunSpec.model_validate(
            {
                "scene": {
                    "preset": "seed-cube-7-cams",
                    "obstacles": [],
                    "motion": {"kind": "random_walk", "step_std_m": 0.02, "seed": 3},
                    "frames": 120,
                },
                "filter": {"method": "bootstrap", "particles": 2000, "process_noise_m": 0.02},
                "seed": 1,
            }
        )
    )
    assert result.summary["inconsistent_frame_count"] <= 2
    assert result.arrays["inconsistent"].shape == (120,)


def _spin_scene_file(tmp_path):
    scene = robustness_scenes(2, 1)[1]  # a 14 rad/s spin: the fixed filter cannot follow it
    path = tmp_path / "spin.json"
    path.write_text(
        json.dumps({"scene": scene.scene, "filter": {"method": "rigid", "rigid_noise": "fixed"}})
    )
    return scene, path


def test_lost_fixed_filter_is_flagged_and_the_cli_says_so(tmp_path):
    scene, path = _spin_scene_file(tmp_path)
    spec = {
        "scene": scene.scene,
        "filter": {"method": "rigid", "rigid_noise": "fixed", "particles": 1000},
        "seed": 0,
    }
    result = run(RunSpec.model_validate(spec))
    worst = float(np.nanmean(result.arrays["errors_mm"], axis=0).max())
    assert worst > 200  # lost
    assert result.summary["inconsistent_frame_count"] > 50
    assert result.summary["hypothesis_holds"]  # nothing else in the summary says so
    done = subprocess.run(
        [sys.executable, "-m", "engine", "run", "--spec", str(path), "--particles", "1000"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    assert "filter inconsistent in" in done.stdout
    assert "motion faster than the model?" in done.stdout


def test_presets_at_their_settings_flag_under_two_percent_of_frames():
    for preset in ("seed-cube", "corridor-5-cams"):
        for method in ("rigid", "bootstrap"):
            spec = {"scene": {"preset": preset}, "filter": {"method": method, "particles": 2000}}
            summary = run(RunSpec.model_validate(spec)).summary
            assert summary["consistency"]["inconsistent_fraction"] < 0.02, (preset, method)


def test_lost_adaptive_filter_reinitialises_from_triangulation_and_says_so():
    """The body jumps 0.94 m between frames 99 and 100 (no motion model follows that): the
    self-tuning filter is inconsistent for LOST_AFTER_FRAMES frames, re-initialises from the
    triangulated markers and tracks again; the fixed filter has no such recovery."""
    drawn = robustness_scenes(7, 1)[6]
    truth = drawn.truth_m.copy()
    truth[100:] += np.array([0.8, -0.5])
    scene = {**drawn.scene, "motion": {"kind": "explicit", "positions_m": truth.tolist()}}
    late = {}
    for mode in ("fixed", "adaptive"):
        spec = {
            "scene": scene,
            "filter": {"method": "rigid", "particles": 2000, "rigid_noise": mode},
            "seed": 0,
        }
        result = run(RunSpec.model_validate(spec))
        late[mode] = float(np.nanmean(result.arrays["errors_mm"][120:]))
        reinitialised = result.summary["rigid"]["reinitialised_frames"]
        if mode == "adaptive":
            assert len(reinitialised) == 1 and 100 <= reinitialised[0] <= 100 + LOST_AFTER_FRAMES
            assert result.summary["consistency"]["reinitialised_frames"] == reinitialised
            assert set(range(100, reinitialised[0])) <= set(result.summary["inconsistent_frames"])
        else:
            assert reinitialised == []
    assert late["adaptive"] < 40 and late["fixed"] > 2 * late["adaptive"], late


def test_the_cli_line_says_why_a_rigid_body_is_inconsistent():
    """The line names the rigid filter's own diagnosis (a body that is not one rigid body)
    where the summary has one, else the generic guess."""
    summary = {"inconsistent_frame_count": 448, "consistency": {"reinitialised_frames": []}}
    assert inconsistency_message(summary) == (
        "filter inconsistent in 448 frames: motion faster than the model?")
    note = "the markers do not move as one rigid body"
    line = inconsistency_message({**summary, "rigid": {"note": note}})
    assert line == f"filter inconsistent in 448 frames: {note}"
    assert inconsistency_message({**summary, "inconsistent_frame_count": 0}) is None
