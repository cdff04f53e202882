"""Regularised particle filter against sample impoverishment."""

import numpy as np

from engine import RunSpec
from engine.filters import FILTERS, FilterHooks, TrackingProblem
from engine.filters.particle import kernel_bandwidth
from engine.measurement import simulate_capture
from engine.run import random_streams
from engine.scene import build_scene


def _distinct_particles(method):
    """Mean over markers of distinct particle positions (at 0.1 mm) in the last frame."""
    spec = RunSpec.model_validate(
        {
            # A body at rest: with a tiny process noise the random walk barely moves its particles.
            "scene": {
                "preset": "seed-cube-7-cams",
                "frames": 60,
                "obstacles": [],
                "motion": {"kind": "line", "start_m": [1.0, 2.0], "end_m": [1.0, 2.0]},
            },
            "filter": {"method": method, "particles": 2000, "process_noise_m": 1e-5},
            "seed": 4,
        }
    )
    scene = build_scene(spec.scene)
    measurement_rng, filter_rng = random_streams(spec.seed)
    capture = simulate_capture(scene, measurement_rng)
    assert scene.truth_m is not None
    problem = TrackingProblem(
        scene.sensor,
        capture.measured,
        scene.truth_m[0],
        scene.frame_period_s,
    )
    distinct: list[float] = []

    def count(frame, positions, weights):
        if frame == 59:
            rounded = np.round(positions[..., 0] / 1e-4)
            distinct.append(np.mean([np.unique(rounded[:, m]).size for m in range(8)]))

    out = FILTERS[method](problem, spec.filter, filter_rng, FilterHooks(observers=(count,)))
    assert np.abs(out.estimates_m[-1] - scene.truth_m[-1]).max() < 0.1  # on target
    return distinct[0]


def test_keeps_more_unique_particles_than_bootstrap_at_tiny_process_noise():
    bootstrap_distinct = _distinct_particles("bootstrap")
    regularized_distinct = _distinct_particles("regularized")
    assert regularized_distinct > 5 * bootstrap_distinct, (regularized_distinct, bootstrap_distinct)


def test_optimal_bandwidth():
    # h = (4 / (N (d + 2)))^(1 / (d + 4)); d = 2: N^(-1/6).
    assert kernel_bandwidth(5000, 2) == 5000 ** (-1 / 6)
    assert kernel_bandwidth(100, 4) == (4 / 600) ** (1 / 8)


def test_liu_west_shrinkage_keeps_the_clouds_mean_and_covariance():
    """x' = a x + (1 - a) mean + h A eps (a = sqrt(1 - h^2)): over many draws the jittered cloud
    has the source cloud's weighted mean and covariance; Musso's kernel inflates it by 1 + h^2."""
    from engine.filters.particle import regularise

    rng = np.random.default_rng(3)
    n, d = 4000, 3
    states = rng.standard_normal((n, 1, d)) @ np.diag([1.0, 0.3, 2.0]) + np.array([1.0, -2.0, 5.0])
    weights = np.full((n, 1), 1.0 / n)
    columns = np.array([True])
    h = kernel_bandwidth(n, d)
    source_cov = np.cov(states[:, 0].T, bias=True)
    for shrink, factor in ((True, 1.0), (False, 1.0 + h * h)):
        out = regularise(states, states, weights, columns, 1.0, np.random.default_rng(5),
                         shrink=shrink)
        assert np.allclose(out[:, 0].mean(axis=0), states[:, 0].mean(axis=0), atol=0.05)
        cov = np.cov(out[:, 0].T, bias=True)
        assert np.allclose(np.diag(cov), factor * np.diag(source_cov), rtol=0.06)


def test_a_3d_marker_seen_by_no_camera_does_not_blow_up():
    """In 3D ('auto' = Liu-West) the cloud of a marker no camera sees grows like the random
    walk (sqrt(T) q), not geometrically by (1 + h^2) per frame."""
    from engine.run import build_problem

    spec = RunSpec.model_validate({
        "scene": {"preset": "lab-8-cams", "frames": 150},
        "filter": {"method": "regularized", "particles": 300}, "seed": 2})
    scene = build_scene(spec.scene)
    measurement_rng, filter_rng = random_streams(spec.seed)
    capture = simulate_capture(scene, measurement_rng)
    problem = build_problem(scene, capture, spec.filter)
    blind = np.array(problem.measured)
    blind[10:, 0] = np.nan  # marker 1 unseen from frame 10 on
    problem = TrackingProblem(problem.sensor, blind, problem.prior_mean_m,
                              problem.frame_period_s)
    output = FILTERS["regularized"](problem, spec.filter, filter_rng, FilterHooks())
    spread_m = np.sqrt(np.trace(output.covariances_m2[-1, 0]))
    walk_m = spec.filter.process_noise_m * np.sqrt(3 * 140)
    assert spread_m < 3 * walk_m
