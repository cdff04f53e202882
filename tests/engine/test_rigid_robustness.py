"""Rigid-body filter on motions it was not tuned for (issue 15): self-tuning motion noise."""

import numpy as np

from engine import RunSpec, run
from engine.filters import FilterHooks, TrackingProblem
from engine.filters.particle import run_clouds
from engine.filters.rigid import rigid_clouds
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
    problem = TrackingProblem(bearings, CAMERAS, np.full(len(CAMERAS), noise_rad), truth[0], DT)
    return problem, truth


def test_adaptive_noise_learns_the_level_the_motion_has():
    """Bodies moving with 4x and 1/4 of the base accelerations: the posterior multiplier of the
    linear channel settles near that factor (its RMS over the cloud, floored at 1/4); the
    angular one, weakly observed on a 0.6 m body, still ranks the two motions."""
    spec = FilterSpec(method="rigid", particles=2000, rigid_noise="adaptive")
    learned = {}
    for factor in (4.0, 0.25):
        problem, _ = pose_model_scene(
            1, 200, factor * spec.accel_noise_m_s2, factor * spec.angular_accel_noise_rad_s2
        )
        clouds = rigid_clouds(problem, spec, np.random.default_rng(0))
        run_clouds(clouds, problem, FilterHooks())
        learned[factor] = np.median(clouds[0].noise_scales[100:], axis=0)
    assert 2.5 < learned[4.0][0] < 6.5, learned
    assert learned[0.25][0] < 0.8, learned
    assert learned[4.0][1] > 2 * learned[0.25][1], learned


def test_fixed_noise_is_the_default_and_draws_nothing_more():
    """'fixed' stays the old filter: the same estimates as a spec that does not name it, and a
    different run from 'adaptive'."""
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
    unset, fixed = runs["unset"].arrays["estimates_m"], runs["fixed"].arrays["estimates_m"]
    np.testing.assert_array_equal(unset, fixed)
    assert not np.array_equal(fixed, runs["adaptive"].arrays["estimates_m"])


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
