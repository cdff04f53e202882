"""The compiled bootstrap filter against the plain-numpy reference step, end to end.

``engine.filters.reference`` is the thesis' algorithm as it reads; it draws from the Generator
what the compiled path draws, in the same order, so both follow the same particles through a
whole seed-cube run (occlusions included) and differ only by rounding. The tolerances, and
what the runs below measure (400 particles; 5000 give the same):

- the compiled arctangent is 2e-13 rad from numpy's (``test_compiled.py``). A log-weight
  -1/2 (e / sigma)^2 moves by |e| / sigma^2 * 2e-13, at most about 5 / sigma * 2e-13 = 6e-11
  for sigma = pi/180 and |e| <= 5 sigma, so the normalised weights agree to about 1e-10
  relative. The ESS then agrees to that (measured 2e-11; tolerance 1e-9 relative), the
  posterior mean to that times the cloud's spread (measured 7e-12 of a 6 cm spread, 1e-12 m;
  tolerance 1e-9 of the spread), and the covariance to that of its size (measured 4e-10 of
  its largest entry; tolerance 1e-8: the compiled path forms it as E[x x^T] - mu mu^T from
  one pass, the reference from centred particles, and small off-diagonal entries lose more
  relative precision than the matrix as a whole);
- the particles agree to a few ulps (a fused multiply-add in the propagation, the order of
  the sums), far below all of that;
- resampling picks the same ancestors unless a sorted uniform falls within about 1e-11 of a
  cumulative weight, a chance of about N * 1e-11 per draw: about 0.003 expected flips in a
  run here (201 frames x 8 markers x 400 draws), none in these seeded ones. A flip would show
  as a jump of a whole particle's share of the mean (spread / N, 1e-4 m), which no tolerance
  above admits.
"""

import numpy as np
import pytest

from engine.filters import FILTERS, FilterHooks, TrackingProblem
from engine.filters.reference import bootstrap_step, reference_bootstrap
from engine.measurement import simulate_capture
from engine.run import build_problem, random_streams
from engine.scene import build_scene
from engine.spec import RunSpec

PARTICLES = 400


def _problem(preset: str, seed: int) -> tuple[TrackingProblem, RunSpec, np.random.Generator]:
    """The run's problem and filter Generator, built as ``engine.run`` builds them."""
    spec = RunSpec.model_validate(
        {"scene": {"preset": preset}, "filter": {"particles": PARTICLES}, "seed": seed}
    )
    measurement_rng, filter_rng = random_streams(spec.seed)
    scene = build_scene(spec.scene)
    capture = simulate_capture(scene, measurement_rng)
    return build_problem(scene, capture, spec.filter), spec, filter_rng


@pytest.mark.parametrize(("preset", "seed"), [("seed-cube", 1), ("seed-cube-2-obstacles", 7)])
def test_compiled_bootstrap_follows_the_reference_step(preset, seed):
    problem, spec, rng = _problem(preset, seed)
    assert np.isnan(problem.measured).any()  # occluded cameras are part of the test
    reference_rng = np.random.Generator(type(rng.bit_generator)())
    reference_rng.bit_generator.state = rng.bit_generator.state
    compiled = FILTERS["bootstrap"](problem, spec.filter, rng, FilterHooks())
    reference = reference_bootstrap(problem, spec.filter, reference_rng)

    spread_m = np.sqrt(np.trace(reference.covariances_m2, axis1=-2, axis2=-1))  # (T, M)
    assert spread_m.min() > 1e-3  # a live cloud: the comparison is not of collapsed points
    mean_error_m = np.linalg.norm(compiled.estimates_m - reference.estimates_m, axis=-1)
    assert (mean_error_m / spread_m).max() < 1e-9
    cov_error_m2 = np.abs(compiled.covariances_m2 - reference.covariances_m2).max(axis=(2, 3))
    assert (cov_error_m2 / np.abs(reference.covariances_m2).max(axis=(2, 3))).max() < 1e-8
    np.testing.assert_allclose(compiled.ess, reference.ess, rtol=1e-9)
    assert compiled.resampled.all() and not compiled.degenerate.any()
    assert np.array_equal(compiled.degenerate, reference.degenerate)
    # Both consumed the same draws: the Generators end in the same state.
    assert rng.bit_generator.state == reference_rng.bit_generator.state


def test_reference_step_is_the_thesis_algorithm_on_one_marker():
    """One frame on a hand-checked case: one camera at the origin, one particle on its line of
    sight and one off it: the weights are 1 and exp(-1/2 (e / sigma)^2) before normalising."""
    sigma = 0.1
    problem = TrackingProblem.of_bearings(
        bearings_rad=np.zeros((1, 1, 1)),
        cameras_m=np.zeros((1, 2)),
        noise_std_rad=np.array([sigma]),
        prior_mean_m=np.zeros((1, 2)),
        frame_period_s=0.01,
    )
    off_rad = 0.1
    particles = np.array([[[1.0, 0.0]], [[np.cos(off_rad), np.sin(off_rad)]]])
    _, frame = bootstrap_step(
        particles, problem.measured[0], problem, 0.1, np.random.default_rng(0), False
    )
    w_off = np.exp(-0.5 * (off_rad / sigma) ** 2)
    w = np.array([1.0, w_off]) / (1.0 + w_off)
    np.testing.assert_allclose(frame.mean_m[0], w @ particles[:, 0], rtol=1e-12)
    np.testing.assert_allclose(frame.ess, [1.0 / (w @ w)], rtol=1e-12)


def test_reference_refuses_what_it_does_not_implement():
    problem, spec, rng = _problem("seed-cube", 1)
    other = spec.filter.model_copy(update={"resampling": "systematic"})
    with pytest.raises(ValueError, match="multinomial"):
        reference_bootstrap(problem, other, rng)
