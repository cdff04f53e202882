"""Rigid-body filter on motions it was not tuned for (issue 15): self-tuning motion noise,
the learned layout, the robustness study."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from engine import RunSpec, run
from engine.filters import FilterHooks, TrackingProblem
from engine.filters.layout import fit_pose, procrustes_layout
from engine.filters.particle import run_clouds
from engine.filters.rigid import rigid_clouds, start_pose
from engine.robustness import robustness_scenes
from engine.spec import FilterSpec

CAMERAS = np.array([[0.0, 8.0], [8.0, 0.0], [-6.0, -6.0], [6.0, -7.0]])
OFFSETS = np.array([[-0.5, -0.3], [0.5, -0.3], [0.4, 0.4], [-0.4, 0.4]])
DT = 1 / 200


def pose_model_scene(seed, frames, accel_m_s2, angular_accel_rad_s2, noise_rad=0.01):
    """Truth from the rigid filter's own pose model, and its bearings."""
    rng = np.random.default_rng(seed)
    pose = np.array([0.0, 0.0, 0.0, 2.0, -1.0, 0.5])
    truth = np.empty((frames, len(OFFSETS), 2))
    for k in range(frames):
        if k > 0:
            accel = rng.standard_normal(3) * [accel_m_s2, accel_m_s2, angular_accel_rad_s2]
            pose[:3] += DT * pose[3:] + DT * DT / 2 * accel
            pose[3:] += DT * accel
        c, s = np.cos(pose[2]), np.sin(pose[2])
        truth[k] = pose[:2] + OFFSETS @ np.array([[c, s], [-s, c]])
    d = truth[..., None, :] - CAMERAS
    bearings = np.arctan2(d[..., 1], d[..., 0])
    bearings = bearings + noise_rad * rng.standard_normal(bearings.shape)
    problem = TrackingProblem.of_bearings(
        bearings, CAMERAS, np.full(len(CAMERAS), noise_rad), truth[0], DT
    )
    return problem, truth


def test_adaptive_noise_learns_the_level_the_motion_has():
    """Bodies moving with 4x and 1/2 of the base accelerations: the posterior multiplier of the
    linear channel settles near that factor (its RMS over the cloud, floored at 1/2); the
    angular one, weakly observed on a 0.6 m body at 0.01 rad, still ranks the two motions (not
    by a fixed margin: over seeds 1-3 its ratio ranges 0.3-8x, before and after the fitted
    start of issue 15's second pass)."""
    spec = FilterSpec(method="rigid", particles=2000, rigid_noise="adaptive")
    learned = {}
    for factor in (4.0, 0.5):
        problem, _ = pose_model_scene(
            1, 200, factor * spec.accel_noise_m_s2, factor * spec.angular_accel_noise_rad_s2
        )
        clouds = rigid_clouds(problem, spec, np.random.default_rng(0))
        run_clouds(clouds, problem, FilterHooks())
        learned[factor] = np.median(clouds[0].noise_scales[100:], axis=0)
    assert 2.5 < learned[4.0][0] < 6.5, learned
    assert learned[0.5][0] < 1.0, learned
    assert learned[4.0][1] > learned[0.5][1], learned


@pytest.mark.parametrize(
    ("extra", "estimates_sum_m", "estimate_m", "smoothed_sum_m"),
    [
        ({}, -2318.3342287907817, -7.742440538948782, None),
        ({"smoother": "ffbsi"}, -2318.3342287907817, -7.742440538948782, -2319.941461225847),
        (
            {"layout_jitter_m": 0.002, "rigid_markers": [1, 2, 3, 4, 5, 6]},
            -2328.832981766437,
            -7.68447124502881,
            None,
        ),
    ],
)
def test_fixed_noise_is_the_filter_before_issue_15_bit_for_bit(
    extra, estimates_sum_m, estimate_m, smoothed_sum_m
):
    """rigid_noise 'fixed' (and the truth-given layout) reproduces the rigid filter of commit
    93dd866 exactly: the numbers below were printed by that commit on the same specs."""
    spec = {
        "scene": {"preset": "corridor-5-cams", "frames": 40},
        "filter": {"method": "rigid", "particles": 300, "rigid_noise": "fixed", **extra},
        "seed": 7,
    }
    result = run(RunSpec.model_validate(spec))
    estimates = result.arrays["estimates_m"]
    assert float(estimates.sum()) == estimates_sum_m
    assert float(estimates[-1, 3, 0]) == estimate_m
    if smoothed_sum_m is not None:
        assert float(result.arrays["smoothed_estimates_m"].sum()) == smoothed_sum_m


def test_adaptive_noise_is_the_default_and_differs_from_fixed():
    base = {"scene": {"preset": "seed-cube", "frames": 30}, "seed": 4}
    runs = {
        mode: run(
            RunSpec.model_validate(
                {**base, "filter": {"method": "rigid", "particles": 300, **extra}}
            )
        )
        for mode, extra in [
            ("unset", {}),
            ("fixed", {"rigid_noise": "fixed"}),
            ("adaptive", {"rigid_noise": "adaptive"}),
        ]
    }
    unset, adaptive = runs["unset"].arrays["estimates_m"], runs["adaptive"].arrays["estimates_m"]
    np.testing.assert_array_equal(unset, adaptive)
    assert not np.array_equal(adaptive, runs["fixed"].arrays["estimates_m"])
    assert runs["unset"].summary["rigid"]["rigid_noise"] == "adaptive"


def test_adaptive_noise_follows_a_fast_figure_eight_that_breaks_the_fixed_filter():
    """Robustness scene 3 (a figure-eight at 291 m/s^2): the fixed default loses it."""
    scene = robustness_scenes(3, 1)[2]
    assert scene.peak_accel_m_s2 > 250
    worst = {}
    for mode in ("fixed", "adaptive"):
        result = run(
            RunSpec.model_validate(
                {
                    "scene": scene.scene,
                    "filter": {"method": "rigid", "particles": 2000, "rigid_noise": mode},
                    "seed": 0,
                }
            )
        )
        worst[mode] = float(np.nanmean(result.arrays["errors_mm"], axis=0).max())
    assert worst["adaptive"] < 60 < 2 * 60 < worst["fixed"], worst


def _bearings_only(scene, seed=0, hide=None, noise_std_rad=None):
    """The scene's bearings as a recording without truth (the layout must be learnt);
    ``hide`` = (marker, frames) no camera sees."""
    spec = dict(scene.scene)
    if noise_std_rad is not None:
        spec["noise_std_rad"] = noise_std_rad
    sim = run(RunSpec.model_validate({"scene": spec, "filter": {"particles": 10}, "seed": seed}))
    bearings = sim.arrays["bearings_rad"].copy()
    if hide is not None:
        bearings[hide[1], hide[0], :] = np.nan
    recording = {
        "cameras": spec["cameras"],
        "frame_period_s": spec["frame_period_s"],
        "noise_std_rad": spec["noise_std_rad"],
        "recording": {
            "bearings_rad": np.where(np.isnan(bearings), None, bearings.astype(object)).tolist()
        },
    }
    return recording


def _worst_erm_mm(result, truth_m):
    errors = np.linalg.norm(result.arrays["estimates_m"] - truth_m, axis=-1) * 1000
    return float(np.nanmean(errors, axis=0).max()), np.nanmean(errors, axis=0)


def test_learned_layout_converges_to_the_true_layout_on_a_low_noise_scene():
    """Bearings-only, noise 3e-3 rad: the learnt body-frame offsets match the true layout up to
    a rigid motion (the body frame is a convention) within 3 mm; 'auto' learnt it."""
    scene = robustness_scenes(7, 1)[6]  # figure-eight, 8 markers
    recording = _bearings_only(scene, noise_std_rad=3e-3)
    result = run(
        RunSpec.model_validate(
            {"scene": recording, "filter": {"method": "rigid", "particles": 1000}, "seed": 0}
        )
    )
    rigid_info = result.summary["rigid"]
    assert rigid_info["rigid_layout"] == "learned"
    learned = np.array([row["offset_m"] for row in rigid_info["layout"]])
    true_layout = scene.truth_m[0] - scene.truth_m[0].mean(axis=0)
    _, _, residual_m = fit_pose(learned, true_layout)
    assert residual_m < 0.003, residual_m
    assert all(row["std_mm"] is not None and row["std_mm"] < 3 for row in rigid_info["layout"])


def test_adaptive_noise_with_the_smoothers():
    """The smoothers on the self-tuning filter (FFBSi's backward density at the levels the
    filter used): smoothing lowers every marker's RMSE through corridor-5-cams."""
    for smoother in ("ffbsi", "fixed_lag"):
        spec = {
            "scene": {"preset": "corridor-5-cams", "frames": 120},
            "filter": {"method": "rigid", "particles": 3000, "smoother": smoother},
            "seed": 0,
            "cloud_particles": 0,
        }
        result = run(RunSpec.model_validate(spec))
        assert result.summary["rigid"]["rigid_noise"] == "adaptive"
        rows = result.summary["markers"]
        assert all(m["smoothed"]["rmse_mm"] < m["rmse_mm"] for m in rows)
        assert min(m["smoothed"]["p_within_100mm"] for m in rows) >= 0.9


def test_bearings_only_learned_layout_nears_the_true_layout_run():
    """The issue's case: no truth, layout learnt, against the same bearings given the true
    layout (prior_mean_m), and against the layout frozen at the first triangulated frame."""
    scene = robustness_scenes(5, 1)[4]  # figure-eight, 14 markers, 91 m/s^2
    recording = _bearings_only(scene)
    base = {"method": "rigid", "particles": 2000, "rigid_noise": "adaptive"}
    worst = {}
    for name, extra in [
        ("learned", {}),
        ("frozen", {"rigid_layout": "fixed"}),
        ("true", {"prior_mean_m": scene.truth_m[0].tolist()}),
    ]:
        spec = {"scene": recording, "filter": {**base, **extra}, "seed": 0}
        worst[name], _ = _worst_erm_mm(run(RunSpec.model_validate(spec)), scene.truth_m)
    assert worst["learned"] < 1.3 * worst["true"], worst
    assert worst["frozen"] > 3 * worst["learned"], worst


def test_a_marker_first_seen_late_gets_its_offset_then():
    """Marker 2 hidden from every camera for the first 60 frames: its prior offset comes from
    a later frame's triangulation (wrong body pose); the learnt layout replaces it when it is
    first seen, and it ends as well placed as the others."""
    scene = robustness_scenes(7, 1)[6]
    hidden = 1
    recording = _bearings_only(scene, hide=(hidden, slice(0, 60)))
    spec = {"scene": recording, "filter": {"method": "rigid", "particles": 2000}, "seed": 0}
    result = run(RunSpec.model_validate(spec))
    errors = np.linalg.norm(result.arrays["estimates_m"] - scene.truth_m, axis=-1) * 1000
    late = errors[100:].mean(axis=0)
    others = np.delete(late, hidden)
    assert late[hidden] < 1.5 * np.median(others), late
    rows = result.summary["rigid"]["layout"]
    assert rows[hidden]["samples"] < min(r["samples"] for i, r in enumerate(rows) if i != hidden)


def test_auto_layout_is_fixed_when_the_truth_gives_it():
    """A simulated scene (truth at frame 0): 'auto' is the frozen layout, bit for bit."""
    base = {"scene": {"preset": "seed-cube", "frames": 30}, "seed": 2}
    a, b = (
        run(
            RunSpec.model_validate(
                {**base, "filter": {"method": "rigid", "particles": 300, **extra}}
            )
        )
        for extra in ({}, {"rigid_layout": "fixed"})
    )
    np.testing.assert_array_equal(a.arrays["estimates_m"], b.arrays["estimates_m"])
    assert a.summary["rigid"]["rigid_layout"] == "fixed"


def test_study_robustness_prints_the_issue_targets(tmp_path):
    out = tmp_path / "robustness.json"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "engine",
            "study",
            "robustness",
            "--repeats",
            "1",
            "--particles",
            "300",
            "--quiet",
            "--json",
            str(out),
        ],
        cwd=Path(__file__).resolve().parents[2],
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    )
    for target in (
        "default / tuned:",
        "default / bootstrap:",
        "learned / true layout:",
        "flagged inconsistent:",
        "wall time default / fixed rigid:",
    ):
        assert target in done.stdout
    (row,) = json.loads(out.read_text())["rows"]
    assert row["tuned_mm"] <= row["fixed_default_mm"]  # the grid holds the default setting
    assert row["diverged_flagged"] <= row["diverged_fixed_runs"]


def _rotation(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def test_procrustes_layout_averages_the_triangulation_noise_out():
    """A 6-marker body in 300 random poses, its triangulated markers with 50 mm of noise and 20 %
    missing (marker 6 not at frame 0): the learnt layout is within a few times the standard
    error of a mean of the noise (50 / sqrt(240) = 3 mm) of the truth, up to a rigid motion,
    where the frame-0 layout is off by the noise itself; it keeps frame 0's body frame, the
    reported standard errors are the noise's over the frames, and the per-frame poses fit the
    truth's."""
    rng = np.random.default_rng(5)
    layout = rng.uniform(-0.3, 0.3, (6, 2))
    layout -= layout.mean(axis=0)
    frames, noise_m = 300, 0.05
    theta = rng.uniform(0, 2 * np.pi, frames)
    centre = rng.uniform(-2, 2, (frames, 2))
    truth = centre[:, None] + np.einsum("tij,mj->tmi", _rotation(theta), layout)
    points = truth + noise_m * rng.standard_normal(truth.shape)
    points[rng.uniform(size=(frames, 6)) < 0.2] = np.nan
    points[0, :5] = truth[0, :5] + noise_m * rng.standard_normal((5, 2))
    points[0, 5] = np.nan
    anchors = ~np.isnan(points[0, :, 0])
    initial = np.where(anchors[:, None], points[0], 0.0)
    initial -= initial[anchors].mean(axis=0)
    valid = ~np.isnan(points[..., 0])
    covariances = np.broadcast_to(noise_m**2 * np.eye(2), (frames, 6, 2, 2))
    estimate, poses = procrustes_layout(
        np.nan_to_num(points), covariances, valid, initial, anchors
    )
    _, _, residual_m = fit_pose(estimate.offsets_m, layout)
    _, _, frame0_m = fit_pose(initial[anchors], layout[anchors])
    assert residual_m < 4 * noise_m / np.sqrt(0.8 * frames), residual_m
    assert frame0_m > 5 * residual_m
    _, _, gauge_m = fit_pose(estimate.offsets_m[anchors], initial[anchors])  # same frame
    moved = np.linalg.norm(estimate.offsets_m[anchors] - initial[anchors], axis=1).mean()
    assert moved < 2 * gauge_m + 0.01
    # The reported standard errors: the fixes' precision over the frames, per axis
    expected = np.broadcast_to(noise_m / np.sqrt(estimate.count)[:, None], (6, 2))
    np.testing.assert_allclose(estimate.std_m, expected)
    # a frame with a single fix has no pose
    assert np.all((estimate.count <= valid.sum(axis=0)) & (estimate.count >= valid.sum(0) - 3))
    # Poses: the truth's pose in the learnt frame, up to the one rigid motion between frames
    _, t0, _ = fit_pose(estimate.offsets_m, layout)
    angle_error = np.angle(np.exp(1j * (poses[:, 2] - (theta + t0))))
    assert np.nanmedian(np.abs(angle_error)) < 0.1


def test_start_pose_recovers_a_quadratic_motion_and_widens_with_noise():
    """Poses on an exact quadratic path: the fit returns its position and velocity at frame 0
    (up to the floors in the covariance); with noise, the std of the fitted spin rate grows
    as the noise does, and the truth stays inside 3 of them."""
    dt, frames = 1 / 200, 12
    t = np.arange(frames) * dt
    x0 = np.array([0.3, -1.2, 2.0])
    v = np.array([2.0, -1.0, 14.0])
    a = np.array([300.0, -50.0, 0.0])
    poses = x0 + t[:, None] * v + t[:, None] ** 2 / 2 * a
    poses[:, 2] = np.angle(np.exp(1j * poses[:, 2]))  # wrapped, as fit_pose returns it
    mean, covariance = start_pose(poses, dt, 0.3)
    np.testing.assert_allclose(mean, np.concatenate([x0, v]), atol=1e-6)
    rng = np.random.default_rng(0)
    spreads = []
    for noise in (0.01, 0.04):
        noisy = poses + noise * rng.standard_normal(poses.shape)
        mean, covariance = start_pose(noisy, dt, 0.3)
        std = np.sqrt(np.diag(covariance))
        assert abs(mean[5] - v[2]) < 3 * std[5]
        spreads.append(std[5])
    assert spreads[1] > 2.5 * spreads[0]
    poses[0] = np.nan
    assert start_pose(poses, dt, 0.3) is None


def test_fitted_start_is_the_mixture_prior_given_the_fit():
    """The cloud's frame-0 spin: each particle's scale-mixture prior component times the fit's
    Gaussian, weighted by the component's evidence (``PoseCloud.start_from_fit``), against
    importance sampling of the same posterior (prior draws weighted by the fit's likelihood)."""
    from engine.filters.adaptive_noise import prior_spread_multipliers
    from engine.filters.rigid import LayoutStart, PoseCloud

    problem, _ = pose_model_scene(1, 5, 10.0, 2.0)
    spec = FilterSpec(method="rigid", particles=20_000, rigid_noise="adaptive")
    fit_mean = np.array([0.0, 0.0, 0.0, 1.0, -2.0, 9.0])
    fit_cov = np.diag([1e-4, 1e-4, 1e-4, 4.0, 4.0, 3.0**2])
    cloud = PoseCloud(
        problem, spec, np.random.default_rng(0), np.arange(4), LayoutStart(None, fit_mean, fit_cov)
    )
    w = np.exp(cloud.log_weights)
    spin = cloud.poses[:, 5]
    rng = np.random.default_rng(1)
    n = 200_000
    prior = spec.prior_angular_velocity_std_rad_s * prior_spread_multipliers(n, rng)
    draws = prior * rng.standard_normal(n)
    iw = np.exp(-0.5 * (draws - 9.0) ** 2 / 9.0)
    iw /= iw.sum()
    oracle_mean, oracle_sd = iw @ draws, np.sqrt(iw @ draws**2 - (iw @ draws) ** 2)
    assert abs(w @ spin - oracle_mean) < 0.05 * oracle_sd + 0.03, (w @ spin, oracle_mean)
    assert abs(np.sqrt(w @ spin**2 - (w @ spin) ** 2) - oracle_sd) < 0.05 * oracle_sd
    # the linear velocity: one Gaussian prior (std 10 m/s) times the fit
    v_mean = 100.0 / (100.0 + 4.0) * 1.0
    assert abs(w @ cloud.poses[:, 3] - v_mean) < 0.05


def test_fitted_start_follows_a_fast_spin_from_the_first_frames():
    """Development scene 30 (a 14-marker body spinning at 9.2 rad/s): the default filter,
    which found the spin only among the few particles its mixture prior put there (99 mm
    before the fitted start), is within 1.3x of the best hand-tuned fixed-noise filter."""
    drawn = robustness_scenes(30, 1)[29]
    assert drawn.spin_rad_s > 9
    worst = {}
    for name, extra in [
        ("default", {}),
        ("tuned", {"rigid_noise": "fixed", "accel_noise_m_s2": 50.0,
                   "angular_accel_noise_rad_s2": 60.0, "prior_angular_velocity_std_rad_s": 16.0}),
    ]:
        spec = {"scene": drawn.scene, "filter": {"method": "rigid", "particles": 2000, **extra},
                "seed": 0}
        worst[name], _ = _worst_erm_mm(run(RunSpec.model_validate(spec)), drawn.truth_m)
    assert worst["default"] < 1.3 * worst["tuned"], worst
