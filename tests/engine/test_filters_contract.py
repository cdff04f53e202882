"""One contract, every member of the FILTERS registry: shapes, finiteness, hooks, determinism;
each record builds the filter it runs, and the motion models and smoothers it declares work while
the others are refused."""

import numpy as np
import pytest

from engine import Cancelled, RunSpec, SpecError, run
from engine.filters import FILTERS, FilterHooks, FilterMethod, TrackingProblem
from engine.filters.collectors import OutputBuffers
from engine.filters.gaussian import run_gaussian_filter
from engine.filters.particle import run_clouds
from engine.measurement import simulate_capture
from engine.methods import CAPABILITIES, MOTION_MODEL_NAMES, SMOOTHER_NAMES
from engine.presets import preset_scene
from engine.run import random_streams
from engine.scene import build_scene
from engine.spec import FilterSpec, method_fields

T = 20


def _problem(preset="corridor-5-cams"):
    spec = RunSpec.model_validate({"scene": {"preset": preset, "frames": T}})
    scene = build_scene(spec.scene)
    capture = simulate_capture(scene, random_streams(1)[0])
    assert scene.truth_m is not None
    return TrackingProblem(scene.sensor, capture.measured, scene.truth_m[0], scene.frame_period_s)


def _run(method, hooks, seed=3):
    spec = RunSpec.model_validate(
        {"scene": {"preset": "seed-cube"},
         "filter": method_fields({"method": method, "particles": 200})}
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
                "filter": method_fields({"method": method, "particles": 300}),
            }
        )
    )
    for row in result.summary["markers"]:
        assert all(v is None or np.isfinite(v) for v in row.values() if isinstance(v, float))


THREE_D_PRESETS = ("lab-8-cams", "lab-8-cams-occluded", "seed-cube-3d", "gait-lab")


@pytest.mark.parametrize("preset", THREE_D_PRESETS)
@pytest.mark.parametrize("method", sorted(m for m in FILTERS if m != "grid"))
def test_every_method_runs_on_every_3d_preset(method, preset):
    """A few frames of each 3D preset (gait-lab: 5 of its recorded frames): positions
    (T, M, 3), finite estimates where the truth is known, finite metrics (the metrics' own
    finiteness checks run in engine.run)."""
    scene: dict = {"preset": preset, "frames": 5}
    if preset == "gait-lab":  # a recording's length is its own: 5 frames from the first
        scene = preset_scene(preset)  # with every marker's truth (the prior's mean)
        positions = scene["motion"]["positions_m"]
        start = next(k for k, frame in enumerate(positions)
                     if all(None not in point for point in frame))
        scene["motion"]["positions_m"] = positions[start : start + 5]
        scene.pop("frames", None)
    result = run(
        RunSpec.model_validate(
            {
                "scene": scene,
                "filter": method_fields({"method": method, "particles": 50}, dimension=3),
            }
        )
    )
    estimates, truth = result.arrays["estimates_m"], result.arrays["truth_m"]
    assert estimates.shape[-1] == truth.shape[-1] == 3
    assert np.isfinite(estimates[~np.isnan(truth).any(axis=-1)]).all()
    assert "centroids_px" in result.arrays and result.arrays["centroids_px"].shape[-1] == 2


# ---------------------------------------------------------------------------------------------
# The records: each builds its filter, declares its motion models and smoothers, and those work.

TINY_FRAMES = 6


def _tiny_spec(record: FilterMethod, taken_only: bool = False, **fields):
    """A 6-frame seed-cube run of the record's method; ``taken_only`` drops the fields the
    method's spec does not take (the grid's default motion model)."""
    filt = {"method": record.name, **fields}
    if record.clouds is not None:
        filt["particles"] = 60
    if taken_only:
        filt = method_fields(filt)
    return RunSpec.model_validate(
        {"scene": {"preset": "seed-cube", "frames": TINY_FRAMES}, "filter": filt, "seed": 2}
    )


def test_every_method_has_one_record_with_its_capabilities():
    assert set(FILTERS) == set(CAPABILITIES)
    for name, record in FILTERS.items():
        assert isinstance(record, FilterMethod) and record.name == name
        assert record.capabilities is CAPABILITIES[name]
        assert set(record.motion_models) <= set(MOTION_MODEL_NAMES)
        assert set(record.smoothers) <= set(SMOOTHER_NAMES) - {"none"}
        kind = record.capabilities.kind
        assert (record.clouds is not None) == (kind == "particle")
        assert (record.update is not None) == (kind == "gaussian")


@pytest.mark.parametrize("method", sorted(m for m in FILTERS if FILTERS[m].clouds is not None))
def test_particle_record_builds_the_clouds_its_filter_runs(method):
    record = FILTERS[method]
    assert record.clouds is not None
    problem = _problem("seed-cube")
    spec = _tiny_spec(record).filter
    # The record's filter is its clouds run frame by frame (and finished), bit for bit.
    direct = record(problem, spec, np.random.default_rng(5), FilterHooks())
    clouds = record.clouds(problem, spec, np.random.default_rng(5))
    rebuilt = record.finish(run_clouds(clouds, problem, FilterHooks()), clouds)
    np.testing.assert_array_equal(direct.estimates_m, rebuilt.estimates_m)
    np.testing.assert_array_equal(direct.covariances_m2, rebuilt.covariances_m2)
    # What the smoothers need of a cloud, asked without knowing its class.
    clouds = record.clouds(problem, spec, np.random.default_rng(5))
    covered = np.sort(np.concatenate([cloud.markers for cloud in clouds]))
    np.testing.assert_array_equal(covered, np.arange(8))
    frames = problem.shape[0]
    histories = [cloud.record_history(frames) for cloud in clouds]
    out = OutputBuffers.allocate(frames, 8, 2)
    for k in range(frames):
        for cloud, history in zip(clouds, histories, strict=True):
            positions, _ = cloud.step(k, out)
            recorded = cloud.positions_of_states(history.states[k].astype(float))
            assert recorded.shape == positions.shape == (spec.particles, cloud.markers.size, 2)
            np.testing.assert_allclose(recorded, positions, atol=1e-5)  # float32 history
    for cloud, history in zip(clouds, histories, strict=True):
        F, Q = cloud.backward_kernel()
        d = history.states.shape[-1]
        assert F.shape == Q.shape == (d, d)
        assert np.all(np.linalg.eigvalsh(Q) > 0)  # a density: Q_b positive definite


@pytest.mark.parametrize("method", sorted(m for m in FILTERS if FILTERS[m].update is not None))
def test_gaussian_record_builds_the_update_its_filter_runs(method):
    record = FILTERS[method]
    assert record.update is not None
    problem = _problem("seed-cube")
    spec = _tiny_spec(record).filter
    direct = record(problem, spec, np.random.default_rng(5), FilterHooks())
    rebuilt = run_gaussian_filter(
        problem, spec, np.random.default_rng(5), FilterHooks(), record.update(problem, spec)
    )
    np.testing.assert_array_equal(direct.estimates_m, rebuilt.estimates_m)
    np.testing.assert_array_equal(direct.covariances_m2, rebuilt.covariances_m2)


def _declared(record: FilterMethod) -> list[tuple[str, str]]:
    return [(m, s) for m in record.motion_models for s in ("none", *record.smoothers)]


@pytest.mark.parametrize(
    ("method", "motion_model", "smoother"),
    [(name, m, s) for name, record in sorted(FILTERS.items()) for m, s in _declared(record)],
)
def test_declared_motion_models_and_smoothers_run(method, motion_model, smoother):
    record = FILTERS[method]
    spec = _tiny_spec(record, taken_only=True, motion_model=motion_model, smoother=smoother)
    try:
        result = run(spec)
    except SpecError as error:  # the method does not model this scene (grid): says so
        assert error.field == "filter.method" and method in error.message
        with pytest.raises(SpecError):
            record.check_scene(spec.filter, 8)
        return
    summary = result.run_summary
    assert summary.method == method and summary.frames == TINY_FRAMES
    assert np.isfinite(result.arrays["estimates_m"]).all()
    if smoother == "none":
        assert "smoothed_estimates_m" not in result.arrays
    else:
        assert summary.smoother == smoother
        assert np.isfinite(result.arrays["smoothed_estimates_m"]).all()
        assert result.arrays["smoothed_estimates_m"].shape == (TINY_FRAMES, 8, 2)


def _undeclared(record: FilterMethod) -> list[tuple[str, str]]:
    motion = [("motion_model", m) for m in MOTION_MODEL_NAMES if m not in record.motion_models]
    smoothers = [
        ("smoother", s) for s in SMOOTHER_NAMES if s != "none" and s not in record.smoothers
    ]
    return motion + smoothers


@pytest.mark.parametrize(
    ("method", "field", "value"),
    [(name, f, v) for name, record in sorted(FILTERS.items()) for f, v in _undeclared(record)],
)
def test_undeclared_motion_models_and_smoothers_are_refused(method, field, value):
    record = FILTERS[method]
    # The record itself refuses it, naming the field and what the method supports.
    with pytest.raises(SpecError) as caught:
        record.check_spec(FilterSpec.model_construct(method=method, **{field: value}))
    assert caught.value.field == f"filter.{field}"
    assert value in caught.value.message and method in caught.value.message
    # So does a run (at validation, where the spec's Literals know it, or before simulating).
    try:
        spec = _tiny_spec(record, **{field: value})
    except ValueError as error:
        assert field in str(error)
        return
    with pytest.raises(SpecError) as caught:
        run(spec)
    assert caught.value.field == f"filter.{field}"
