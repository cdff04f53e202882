"""One run, end to end: spec -> scene -> capture -> filter -> estimates -> metrics -> result."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from engine.consistency import ConsistencyTrace, posterior_predictive_consistency
from engine.errors import NonFiniteResult, SpecError
from engine.filters import FILTERS, FilterHooks, TrackingProblem
from engine.filters.rigid import resolve_layout
from engine.geometry import FloatArray
from engine.limits import DEFAULT_MAX_WORK_UNITS, WORK_UNITS_FORMULA
from engine.measurement import Capture, recorded_capture, simulate_capture
from engine.methods import CAPABILITIES
from engine.metrics import (
    CloudSampler,
    PosteriorMass,
    cameras_not_seeing,
    error_series_mm,
    hypothesis_violations,
    marker_statistics,
    observability_violations,
    observable_markers,
)
from engine.motion_models import motion_model_of
from engine.motion_selection import select_motion
from engine.pcrb import rmse_bound_mm, sensor_pcrb_series_mm
from engine.result import RunResult, finite_or_none
from engine.scene import Scene, build_scene
from engine.smoothing import (
    MAX_HISTORY_BYTES,
    SmoothedOutput,
    check_smoother,
    filter_and_smooth,
    history_bytes,
)
from engine.spec import FilterSpec, RunSpec, method_fields_in
from engine.summary import ErrorStats, MarkerStats, RunSummary, normal_radius

MEASUREMENT_STREAM, FILTER_STREAM = 0, 1


def random_streams(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent Generators for the measurements and the filter, both from ``seed``.

    Changing the filter (its method, particle count...) never changes the measurements.
    """
    measurement, filtering = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(measurement), np.random.default_rng(filtering)


def scene_size(spec: RunSpec) -> tuple[int, int]:
    """(T, M) of the spec's scene, without simulating it."""
    scene = spec.scene
    if scene.recording is not None:
        rows = scene.recording.measurements
        return len(rows), len(rows[0])
    motion = scene.motion
    if motion is not None and motion.kind == "explicit":
        return len(motion.positions_m), len(motion.positions_m[0])
    body = scene.body
    markers = 8 if body is None or body.kind == "cube" else len(body.offsets_m)
    return scene.frames, markers


def work_terms(spec: RunSpec) -> tuple[int, int]:
    """(likelihood, occlusion) work of a run: particles x markers x cameras x frames, and
    markers x cameras x obstacles x frames (0 for a recording: nothing is simulated)."""
    frames, markers = scene_size(spec)
    cameras = len(spec.scene.cameras)
    obstacles = (
        0 if spec.scene.recording is not None
        else len(spec.scene.obstacles) + len(spec.scene.occluders)
    )
    likelihood = particles_of(spec) * markers * cameras * frames
    return likelihood, markers * cameras * obstacles * frames


def particles_of(spec: RunSpec) -> int:
    """The likelihood evaluations per marker, camera and frame that the budget counts:
    ``filter.particles`` for a method that is a particle filter in the scene's dimension,
    1 for the others (one Gaussian, or one fix, per marker; the spec's unused particle
    default must not make a long Kalman run look like a 5000-particle one)."""
    capabilities = FILTERS[spec.filter.method].capabilities
    if capabilities.kind_in(spec.scene.dimension) == "particle":
        return spec.filter.particles
    return 1


def work_units(spec: RunSpec) -> int:
    """The quantity the work budget bounds (``engine.limits.WORK_UNITS_FORMULA``)."""
    return sum(work_terms(spec))


def check_budget(spec: RunSpec, max_work_units: int) -> int:
    """The run's work units; SpecError when they exceed ``max_work_units``, naming
    ``filter.particles`` (or ``scene.obstacles`` when occlusion is the larger term)."""
    likelihood, occlusion = work_terms(spec)
    units = likelihood + occlusion
    if units > max_work_units:
        frames, markers = scene_size(spec)
        cameras = len(spec.scene.cameras)
        obstacles = (
            0 if spec.scene.recording is not None
            else len(spec.scene.obstacles) + len(spec.scene.occluders)
        )
        raise SpecError(
            "filter.particles" if likelihood >= occlusion else "scene.obstacles",
            f"{WORK_UNITS_FORMULA} = {particles_of(spec)} x {markers} x {cameras} x "
            f"{frames} + {markers} x {cameras} x {obstacles} x {frames} = {units} exceeds the "
            f"work budget of {max_work_units}",
        )
    return units


def check_smoother_spec(spec: RunSpec) -> None:
    """SpecError for a smoother the method does not support, or whose recorded particle
    history would exceed ``MAX_HISTORY_BYTES``."""
    filt = spec.filter
    if filt.smoother == "none":
        return
    check_smoother(filt, spec.scene.dimension)
    if FILTERS[filt.method].clouds is not None:  # a particle method records its clouds
        frames, markers = scene_size(spec)
        needed = history_bytes(
            filt, frames, markers, spec.scene.frame_period_s, spec.scene.dimension
        )
        if needed > MAX_HISTORY_BYTES:
            raise SpecError(
                "filter.smoother",
                f"the smoother would record {needed / 1e9:.1f} GB of particle history "
                f"(T N M (4 D + 8) bytes), above the limit of {MAX_HISTORY_BYTES / 1e9:.0f} GB",
            )


def check_runnable(spec: RunSpec) -> None:
    """SpecError for a spec that validates field by field but cannot run: a smoother its
    method does not support (or too much history), rigid markers or prior means that do not
    fit the scene's markers, a method that does not model the scene. Cheap (no simulation):
    the API calls it, after ``check_budget``, before accepting a job."""
    check_smoother_spec(spec)
    filt = spec.filter
    _, markers = scene_size(spec)
    if filt.prior_mean_m is not None and len(filt.prior_mean_m) != markers:
        raise SpecError(
            "filter.prior_mean_m",
            f"expected one (x, y) per marker: {markers}, got {len(filt.prior_mean_m)}",
        )
    FILTERS[filt.method].check(filt, markers, spec.scene.dimension)  # motion, smoother, scene


def prior_mean(scene: Scene, capture: Capture, spec: FilterSpec) -> FloatArray:
    """Prior mean ``(M, D)``: the truth at frame 0 plus ``prior_offset_m``; else the spec's
    ``prior_mean_m``; else the first triangulated position of the marker
    (``scene.sensor.triangulate``). A marker with none of those: a SpecError naming
    ``filter.prior_mean_m``, except for a method that needs no prior (``triangulate``: its row
    is NaN: the method holds such a marker elsewhere, ``engine.filters.triangulation``) while
    some marker has one."""
    markers = scene.markers
    if spec.prior_mean_m is not None:
        if len(spec.prior_mean_m) != markers:
            raise SpecError(
                "filter.prior_mean_m",
                f"expected one (x, y) per marker: {markers}, got {len(spec.prior_mean_m)}",
            )
        fallback = np.asarray(spec.prior_mean_m, dtype=float)
    else:
        points = scene.sensor.triangulate(capture.measured)
        fallback = np.full((markers, scene.dimension), np.nan)
        for m in range(markers):
            found = np.flatnonzero(~np.isnan(points[:, m, 0]))
            if found.size:
                fallback[m] = points[found[0], m]
    mean = fallback
    if scene.truth_m is not None:
        truth0 = scene.truth_m[0] + np.asarray(spec.prior_offset_m)
        mean = np.where(np.isnan(truth0), fallback, truth0)
    missing = np.flatnonzero(np.isnan(mean).any(axis=1))
    if not CAPABILITIES[spec.method].needs_prior and missing.size < markers:
        missing = missing[:0]
    if missing.size:
        raise SpecError(
            "filter.prior_mean_m",
            f"no prior for marker(s) {[int(m) + 1 for m in missing]}: no truth at frame 0 and "
            "never seen by two cameras at once; give filter.prior_mean_m",
        )
    return mean


def build_problem(scene: Scene, capture: Capture, spec: FilterSpec) -> TrackingProblem:
    """What the filter is given: the scene's sensor, the captured measurements, the prior mean
    (``prior_mean``) and the frame period."""
    return TrackingProblem(
        sensor=scene.sensor,
        measured=capture.measured,
        prior_mean_m=prior_mean(scene, capture, spec),
        frame_period_s=scene.frame_period_s,
    )


def run(
    spec: RunSpec,
    *,
    progress: Callable[[int, int], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    max_work_units: int = DEFAULT_MAX_WORK_UNITS,
) -> RunResult:
    """Simulate (or take the recorded) capture, run the filter, and measure the result.

    ``progress(frames_done, frames)`` is called after every frame; ``should_stop()`` is
    checked between frames and raises ``engine.Cancelled`` when true. Raises ``SpecError``
    for a spec that validates field by field but cannot run (``check_budget``,
    ``check_runnable``, or a prior that cannot be triangulated), ``NonFiniteResult`` when an
    estimate, an error or a metric goes non-finite where the truth is known
    (``require_finite``, ``require_finite_metrics``).
    """
    check_budget(spec, max_work_units)
    check_runnable(spec)
    measurement_rng, filter_rng = random_streams(spec.seed)

    started = time.perf_counter()
    scene = build_scene(spec.scene)
    capture = (
        recorded_capture(scene)
        if scene.recorded is not None
        else simulate_capture(scene, measurement_rng)
    )
    simulation_runtime_s = time.perf_counter() - started

    problem = build_problem(scene, capture, spec.filter)
    observers: list[Any] = []
    mass = None
    if scene.truth_m is not None:
        mass = PosteriorMass(scene.truth_m, spec.radii_mm)
        observers.append(mass)
    cloud = CloudSampler(scene.frames, spec.cloud_every_frames, spec.cloud_particles)
    observers.append(cloud)
    hooks = FilterHooks(progress=progress, should_stop=should_stop, observers=tuple(observers))
    filter_spec = resolve_layout(spec.filter, scene.truth_m)  # 'auto' layout -> fixed/learned
    selection = None
    if filter_spec.motion_noise == "selected":  # the data choose the motion model and noise
        selection = select_motion(problem, filter_spec, should_stop=should_stop)
        filter_spec = selection.spec
        spec = spec.model_copy(update={"filter": selection.spec})  # the bound's, the test's

    smoothed: SmoothedOutput | None = None
    smoother_runtime_s: float | None = None
    if spec.filter.smoother == "none":
        started = time.perf_counter()
        output = FILTERS[spec.filter.method](problem, filter_spec, filter_rng, hooks)
        filter_runtime_s = time.perf_counter() - started
    else:
        output, smoothed, filter_runtime_s, smoother_runtime_s = filter_and_smooth(
            problem, filter_spec, filter_rng, hooks
        )
    if selection is not None:
        filter_runtime_s += selection.runtime_s
    require_finite(scene, output.estimates_m, f"filter.method '{spec.filter.method}'")
    if smoothed is not None:
        require_finite(scene, smoothed.estimates_m, f"filter.smoother '{spec.filter.smoother}'")
    result = assemble_result(
        spec,
        scene,
        capture,
        output,
        mass,
        cloud,
        simulation_runtime_s,
        filter_runtime_s,
        smoothed,
        smoother_runtime_s,
        None if selection is None else selection.info(),
    )
    if scene.truth_m is not None:
        require_finite_metrics(result.run_summary)
    return result


def require_finite(scene: Scene, estimates_m: FloatArray, source: str) -> None:
    """``NonFiniteResult`` naming the first marker and frame where ``source``'s estimate, or
    its error against the truth, is not finite although the marker has a truth there (the
    marker's metrics would be null): a run with truth never "succeeds" with null metrics."""
    if scene.truth_m is None:
        return
    known = ~np.isnan(scene.truth_m).any(axis=-1)  # (T, M)
    with np.errstate(over="ignore", invalid="ignore"):
        errors = error_series_mm(estimates_m, scene.truth_m)
    bad = known & ~(np.isfinite(errors) & np.isfinite(estimates_m).all(axis=-1))
    if bad.any():
        frame, marker = (int(i) for i in np.argwhere(bad)[0])
        estimate = tuple(float(v) for v in estimates_m[frame, marker])
        truth = tuple(float(v) for v in scene.truth_m[frame, marker])
        what = "estimate" if not np.isfinite(estimate).all() else "error against the truth"
        raise NonFiniteResult(
            f"the {what} of {source} is not finite: marker {marker + 1} at frame {frame} "
            f"(estimate {estimate}, truth {truth}), and {int(bad.sum())} (frame, marker) cells "
            "with a truth in all; the scene's magnitudes overflow, no metric can be computed"
        )


FINITE_METRICS = ("mean_error_mm", "std_error_mm", "max_error_mm", "rmse_mm")
"""Per-marker metrics that a marker with evaluated frames must have as finite numbers."""


def require_finite_metrics(summary: RunSummary) -> None:
    """``NonFiniteResult`` naming the marker and metric that is not a finite number although
    the marker was evaluated (its squares or sums overflowed)."""
    for row in summary.markers:
        if not row.frames_evaluated:
            continue
        for key in FINITE_METRICS:
            value = getattr(row, key)
            if value is None or not math.isfinite(value):
                raise NonFiniteResult(
                    f"{key} of marker {row.marker} is {value} over its "
                    f"{row.frames_evaluated} evaluated frames: the errors overflow double "
                    "precision, no metric can be computed"
                )


WARM_UP_SPEC: dict[str, Any] = {
    "scene": {"preset": "seed-cube", "frames": 3},
    "filter": {"particles": 16},
    "seed": 0,
}


def warm_up() -> None:
    """Run a 3-frame, 16-particle job so that the default filter's compiled kernels are loaded
    (or, on a fresh install, compiled and cached) before a long-lived process's first job."""
    run(RunSpec.model_validate(WARM_UP_SPEC))


def consistency_of(
    spec: RunSpec, scene: Scene, capture: Capture, output: Any
) -> ConsistencyTrace:
    """The filter's own consistency test (the rigid filter's, from its predicted cloud), else
    the posterior-predictive one (``engine.consistency``)."""
    own = getattr(output, "consistency", None)
    if isinstance(own, ConsistencyTrace):
        return own
    filt = spec.filter
    model = motion_model_of(filt, scene.frame_period_s, scene.dimension)
    d = scene.dimension
    return posterior_predictive_consistency(
        output.estimates_m,
        output.covariances_m2,
        capture.measured,
        scene.sensor,
        prior_mean(scene, capture, filt),
        filt.prior_std_m,
        np.asarray(model.process_covariance(), dtype=float)[:d, :d],
        model.state_dim > d,  # a state beyond the position: a velocity
    )


def assemble_result(
    spec: RunSpec,
    scene: Scene,
    capture: Capture,
    output: Any,
    mass: PosteriorMass | None,
    cloud: CloudSampler,
    simulation_runtime_s: float,
    filter_runtime_s: float,
    smoothed: SmoothedOutput | None = None,
    smoother_runtime_s: float | None = None,
    motion_selection: dict[str, Any] | None = None,
) -> RunResult:
    """Metrics and arrays of a finished run (filtered, and smoothed when a smoother ran;
    ``motion_selection``: ``MotionSelection.info()`` when the data chose the motion model)."""
    frames, markers = scene.frames, scene.markers
    d = scene.dimension
    # A 3D result carries a cloud's fields (particles, resampling, ESS) only where the method
    # ran one (not the 3D rigid filter, a Kalman filter there; planar results: as ever).
    ran_cloud = d != 3 or "particles" in method_fields_in(spec.filter.method, d)
    truth = scene.truth_m if scene.truth_m is not None else np.full((frames, markers, d), np.nan)
    errors = error_series_mm(output.estimates_m, truth)
    evaluated = (
        ~np.isnan(truth[..., 0])
        if scene.truth_m is not None
        else np.ones((frames, markers), dtype=bool)
    )
    not_seeing = cameras_not_seeing(capture.visible)
    # Geometry of the observability check: the truth where known, else the estimates.
    geometry_m = np.where(np.isnan(truth), output.estimates_m, truth)
    observable = observable_markers(
        geometry_m, scene.cameras_m, capture.visible, spec.min_crossing_angle_deg
    )
    rows = marker_statistics(errors, spec.radii_mm)
    smoothed_errors = None
    smoothed_stats: list[ErrorStats | None] = [None] * markers
    if smoothed is not None:
        smoothed_errors = error_series_mm(smoothed.estimates_m, truth)
        smoothed_stats = [  # the same frames as the filtered row's: no marker, no count
            ErrorStats.model_validate(
                {k: v for k, v in row.items() if k not in ("marker", "frames_evaluated")}
            )
            for row in marker_statistics(smoothed_errors, spec.radii_mm)
        ]
    mass_means = mass.marker_means() if mass is not None else None
    pcrb, pcrb_smoothed, pcrb_info = None, None, None
    if scene.truth_m is not None:
        pcrb, pcrb_smoothed, pcrb_info = bound_of_run(spec, scene, capture)
        filtered_bound, smoothed_bound = rmse_bound_mm(pcrb), rmse_bound_mm(pcrb_smoothed)
    marker_stats = [
        MarkerStats.model_validate(
            row
            | {
                "posterior_mass_within": {
                    normal_radius(radius): (
                        None if mass_means is None else finite_or_none(mass_means[r, m])
                    )
                    for r, radius in enumerate(spec.radii_mm)
                },
                "max_occluded_cameras": int(not_seeing[evaluated[:, m], m].max(initial=0)),
                "unobservable_frames": int((evaluated[:, m] & ~observable[:, m]).sum()),
                "degenerate_frames": int(output.degenerate[:, m].sum()),
                "mean_ess": float(output.ess[:, m].mean()) if ran_cloud else None,
                "pcrb_rmse_mm": None if pcrb is None else finite_or_none(filtered_bound[m]),
                "smoothed_pcrb_rmse_mm": (
                    None if pcrb is None else finite_or_none(smoothed_bound[m])
                ),
                "smoothed": smoothed_stats[m],
            }
        )
        for m, row in enumerate(rows)
    ]
    violations = hypothesis_violations(capture.visible, evaluated)
    unobservable = observability_violations(observable, evaluated)
    undefined = np.argwhere(capture.undefined)
    consistency = consistency_of(spec, scene, capture, output)
    summary = RunSummary.model_validate({
        "method": spec.filter.method,
        "particles": spec.filter.particles if ran_cloud else None,
        "resampling": spec.filter.resampling if ran_cloud else None,
        "seed": spec.seed,
        "frames": frames,
        "marker_count": markers,
        "camera_count": scene.cameras,
        "radii_mm": list(spec.radii_mm),
        "has_truth": scene.truth_m is not None,
        "markers": marker_stats,
        "hypothesis_holds": not violations,
        "hypothesis_violations": violations,
        "observable_holds": not unobservable,
        "observability_violations": unobservable,
        "min_crossing_angle_deg": spec.min_crossing_angle_deg,
        "degenerate_frames": [int(k) for k in np.flatnonzero(output.degenerate.any(axis=1))],
        "undefined_bearings": [
            {"frame": int(k), "marker": int(m) + 1, "camera": int(c) + 1} for k, m, c in undefined
        ],
        "simulation_runtime_s": simulation_runtime_s,
        "filter_runtime_s": filter_runtime_s,
        "runtime_s": simulation_runtime_s + filter_runtime_s,
        "pcrb": pcrb_info,
        "smoother": spec.filter.smoother,
        "smoother_info": None if smoothed is None else smoothed.info,
        "smoother_runtime_s": smoother_runtime_s,
        **consistency.summary(measured_quantity(scene)),
        "rigid": getattr(output, "rigid", None),
        "motion_selection": motion_selection,
    })
    arrays: dict[str, np.ndarray] = {
        "truth_m": truth,
        "estimates_m": output.estimates_m,
        "covariances_m2": output.covariances_m2,
        "errors_mm": errors,
        scene.sensor.measurement_name: capture.measured,
        "visible": capture.visible,
        "occluded": capture.occluded,
        "cameras_not_seeing": not_seeing,
        "observable": observable,
        # A run without a particle cloud has no effective sample size (the filter records'
        # ``ess`` is a constant there): NaN, null in every frame (``engine.result.ran_particles``)
        "ess": output.ess if ran_cloud else np.full(output.ess.shape, np.nan),
        "resampled": output.resampled,
        "degenerate": output.degenerate,
        "inconsistent": consistency.inconsistent,
    }
    if smoothed is not None and smoothed_errors is not None:
        arrays["smoothed_estimates_m"] = smoothed.estimates_m
        arrays["smoothed_covariances_m2"] = smoothed.covariances_m2
        arrays["smoothed_errors_mm"] = smoothed_errors
    if pcrb is not None and pcrb_smoothed is not None:
        arrays["pcrb_rmse_mm"] = pcrb
        arrays["pcrb_smoothed_rmse_mm"] = pcrb_smoothed
    if mass is not None:
        arrays["posterior_mass"] = mass.mass
    if cloud.cloud_m is not None:
        arrays["cloud_frames"] = cloud.frames
        arrays["cloud_m"] = cloud.cloud_m
    return RunResult(run_summary=summary, arrays=arrays)


def measured_quantity(scene: Scene) -> str:
    """What the scene's cameras measure, for notes: its sensor's ``measurement_name`` without
    the unit ('bearings' from 'bearings_rad', 'centroids' from 'centroids_px')."""
    return scene.sensor.measurement_name.rsplit("_", 1)[0]


def bound_of_run(
    spec: RunSpec, scene: Scene, capture: Capture
) -> tuple[FloatArray, FloatArray, dict[str, Any]]:
    """The PCRB (filtering and smoothing, ``(T, M)`` mm) of the run's truth under the filter's
    per-marker motion model, and what it was computed under (``engine.pcrb``)."""
    assert scene.truth_m is not None
    filt = spec.filter
    model = motion_model_of(filt, scene.frame_period_s, scene.dimension)
    filtered, smoothed = sensor_pcrb_series_mm(
        scene.truth_m,
        scene.sensor,
        capture.visible,
        np.asarray(model.transition(), dtype=float),
        np.asarray(model.process_covariance(), dtype=float),
        np.asarray(model.prior_covariance(filt.prior_std_m), dtype=float),
    )
    motion = spec.scene.motion
    strict = (
        motion is not None
        and motion.kind == "random_walk"
        and filt.motion_model == "random_walk"
        and math.isclose(getattr(motion, "step_std_m", math.nan), filt.process_noise_m)
    )
    info: dict[str, Any] = {
        "motion_model": filt.motion_model,
        "strict_bound": strict,
        "note": (
            "posterior Cramer-Rao bound of the filter's per-marker motion model along the true "
            f"trajectory, {measured_quantity(scene)} from the cameras that saw each marker"
            + (
                "; the truth follows that model, so it bounds any estimator's RMSE"
                if strict
                else "; the truth does not follow that model, so it is a reference curve, "
                "not a strict lower bound"
            )
        ),
    }
    return filtered, smoothed, info
