"""One contract, every member of the FILTERS registry: shapes, finiteness, hooks, determinism."""

import numpy as np
import pytest

from engine import Cancelled, RunSpec, SpecError, run
from engine.filters import FILTERS, FilterHooks, TrackingProblem
from engine.measurement import simulate_capture
from engine.run import random_streams
from engine.scene import build_scene

T = 20


def _problem(preset="corridor-5-cams"):
    spec = RunSpec.model_validate({"scene": {"preset": preset, "frames": T}})
    scene = build_scene(spec.scene)
    capture = simulate_capture(scene, random_streams(1)[0])
    assert scene.truth_m is not None
    return TrackingProblem(
        capture.bearings_rad,
        scene.cameras_m,
        scene.noise_std_rad,
        scene.truth_m[0],
        scene.frame_period_s,
    )


def _run(method, hooks, seed=3):
    spec = RunSpec.model_validate(
        {"scene": {"preset": "seed-cube"}, "filter": {"method": method, "particles": 200}}
    ).filter
    return FILTERS[method](_problem(), spec, np.random.default_rng(seed), hooks)


@pytest.mark.parametrize("method", sorted(FILTERS))
def test_filter_contract(method):
    progress, frames_seen = [], []

    def observer(frame, positions, weights):
        assert positions.ndim == 3 and positions.shape[1:] == (8, 2)
        assert weights.shape == positions.shape[:2]
        np.testing.assert_allclose(weights.sum(axis=0), 1.0)
        frames_seen.append(frame)

    hooks = FilterHooks(progress=lambda d, t: progress.append((d, t)), observers=(observer,))
    try:
        out = _run(method, hooks)
    except SpecError as error:  # a method may reject a scene it does not model
        assert error.field == "filter.method" and method in error.message
        return
    assert out.estimates_m.shape == (T, 8, 2) and out.covariances_m2.shape == (T, 8, 2, 2)
    assert out.ess.shape == out.resampled.shape == out.degenerate.shape == (T, 8)
    for array in (out.estimates_m, out.covariances_m2, out.ess):
        assert np.isfinite(array).all()
    assert np.all(np.linalg.eigvalsh(out.covariances_m2) > -1e-12)  # covariances are PSD
    assert progress == [(k + 1, T) for k in range(T)]
    assert frames_seen == list(range(T))
    again = _run(method, FilterHooks())
    np.testing.assert_array_equal(out.estimates_m, again.estimates_m)


@pytest.mark.parametrize("method", sorted(FILTERS))
def test_filter_can_be_cancelled(method):
    hooks = FilterHooks(should_stop=lambda: True)
    try:
        with pytest.raises(Cancelled):
            _run(method, hooks)
    except SpecError:
        pass


@pytest.mark.parametrize("method", sorted(m for m in FILTERS if m != "grid"))
def test_end_to_end_run_has_no_nan(method):
    result = run(
        RunSpec.model_validate(
            {
                "scene": {"preset": "corridor-5-cams", "frames": 60},
                "filter": {"method": method, "particles": 300},
            }
        )
    )
    for row in result.summary["markers"]:
        assert all(v is None or np.isfinite(v) for v in row.values() if isinstance(v, float))
