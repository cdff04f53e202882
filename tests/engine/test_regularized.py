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
