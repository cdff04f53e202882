"""Per-marker tracking where a marker is seen by ONE camera (issue 13's per-marker target).

Prints numbers (never asserts on them). Run: ``python bench/bench_single_camera.py
[--seeds 0 1 2] [--quick]``.

On ``lab-8-cams-occluded`` (the engine's simulated capture, measurement stream of each seed,
true frame-0 prior) per row: method x motion model / noise x smoother -> the worst marker's
RMSE over the whole run, and on the frames where a marker is seen by exactly one camera
(``capture.visible.sum(-1) == 1``) the pooled RMSE and the worst marker's RMSE, in mm, then
the mean over seeds. ``triangulate`` + ``spline`` is the reference row; a particle row with
``ffbsi`` is followed by the same cloud history smoothed by RTS on its per-frame moments
(``moment_rts``, a Gaussian fallback); an iekf + rts row with constant velocity is
followed by the iterated extended Kalman smoother (``ieks``: relinearised at the smoothed
trajectory, 2 passes). The issue's target:
the best per-marker method + smoother <= 20 mm worst marker on the single-camera frames.

Motion noise: 'cv A' = constant velocity, white-noise acceleration std A m/s^2; 'rw S' =
random walk, step std S mm per frame.

Selected motion noise (``filter.motion_noise`` 'selected', the 3D default of the Kalman
family; ``engine.motion_selection``): per seed, the model and level each evaluator (``kf`` on
the position fixes, the default; ``ekf`` on the centroids) chooses and its cost against one
EKF run, then ekf / iekf / ukf, filtered alone and + rts, at the chosen model ('selected'),
and with each marker at its own maximum ('selected per marker', the methods run on the markers
grouped by their choice).

Robustness (the price of a low motion noise): the same per-marker Gaussian methods at each
constant-velocity noise on the unoccluded ``lab-8-cams`` and on the fast motions of
``bench_rigid3d.fast_scene`` (a 12 rad/s spin; a 1 s figure-eight, peak acceleration ~90
m/s^2), filtered and RTS-smoothed worst-marker RMSE, mm; then the selected noise there.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from engine.filters import FILTERS, FilterHooks, TrackingProblem
from engine.filters.base import FilterOutput
from engine.gap_fill import spline_fill
from engine.measurement import simulate_capture
from engine.motion_models import motion_model_of
from engine.motion_selection import MotionSelection, select_motion
from engine.run import random_streams
from engine.scene import build_scene
from engine.smoothing import (
    filter_and_smooth,
    forward_with_history,
    gaussian_with_states,
    rts,
)
from engine.spec import FilterSpec, SceneSpec

PRESET = "lab-8-cams-occluded"
Errors = dict[str, float]


def preset(seed: int) -> tuple[TrackingProblem, np.ndarray, np.ndarray]:
    """(problem with the true frame-0 prior, truth ``(T, M, 3)``, single-camera ``(T, M)``)."""
    scene = build_scene(SceneSpec.model_validate({"preset": PRESET}))
    capture = simulate_capture(scene, random_streams(seed)[0])
    assert scene.truth_m is not None
    problem = TrackingProblem(scene.sensor, capture.measured, scene.truth_m[0],
                              scene.frame_period_s)
    return problem, scene.truth_m, capture.visible.sum(axis=-1) == 1


def errors(estimates: np.ndarray, truth: np.ndarray, single: np.ndarray) -> Errors:
    """Worst-marker RMSE (whole run), single-camera frames pooled and worst marker, mm."""
    err = 1000 * np.linalg.norm(estimates - truth, axis=-1)  # (T, M) mm
    worst = float(np.sqrt(np.nanmean(err**2, axis=0)).max())
    pooled = float(np.sqrt(np.nanmean(err[single] ** 2)))
    per_marker = [np.sqrt(np.nanmean(err[single[:, m], m] ** 2))
                  for m in range(err.shape[1]) if single[:, m].any()]
    return {"worst": worst, "single_pooled": pooled, "single_worst": float(np.max(per_marker))}


def spec_of(method: str, motion: str, level: float, smoother: str, **extra: Any) -> FilterSpec:
    """``motion`` 'cv' (level: accel std m/s^2) or 'rw' (level: step std mm per frame)."""
    fields: dict[str, Any] = {"method": method, "smoother": smoother, **extra}
    if motion == "cv":
        fields.update(motion_model="constant_velocity", accel_noise_m_s2=level)
    else:
        fields.update(motion_model="random_walk", process_noise_m=level / 1000.0)
    return FilterSpec.model_validate(fields)


def configurations(quick: bool) -> list[tuple[str, str, float, str, dict[str, Any]]]:
    """(method, motion, level, smoother, extra spec fields) rows."""
    rows: list[tuple[str, str, float, str, dict[str, Any]]] = []
    accels = [3.0, 10.0, 30.0] if quick else [3.0, 5.0, 10.0, 30.0]
    steps = [10.0] if quick else [5.0, 10.0, 20.0]
    for a in accels:
        rows.append(("iekf", "cv", a, "rts", {}))
    for s in steps:
        rows.append(("iekf", "rw", s, "rts", {}))
    rows.append(("iekf", "cv", 10.0, "rts", {"iekf_iterations": 20}))
    for a in ([10.0] if quick else [5.0, 10.0, 30.0]):
        rows.append(("ukf", "cv", a, "rts", {}))
        rows.append(("ekf", "cv", a, "rts", {}))
    if not quick:
        rows.append(("bootstrap", "cv", 10.0, "ffbsi",
                     {"proposal": "linearized", "particles": 2000}))
    return rows


def label_of(method: str, motion: str, level: float, smoother: str, extra: dict[str, Any]
             ) -> str:
    noise = f"cv {level:g}" if motion == "cv" else f"rw {level:g}"
    tail = "".join(f" {k}={v}" for k, v in extra.items() if k != "proposal")
    if extra.get("proposal"):
        method = f"{method}/{extra['proposal']}"
    return f"{method} + {smoother} ({noise}){tail}"


def moment_rts(problem: TrackingProblem, spec: FilterSpec, seed: int) -> np.ndarray:
    """A Gaussian fallback smoother for a particle filter: each frame's cloud moment-matched
    (weighted mean and covariance of the full state), then RTS under the spec's motion model;
    positions ``(T, M, 3)``."""
    _, recorded = forward_with_history(problem, spec, np.random.default_rng(seed),
                                       FilterHooks())
    model = motion_model_of(spec, problem.frame_period_s, problem.dimension)
    F = np.asarray(model.transition(), dtype=float)
    Q = np.asarray(model.process_covariance(), dtype=float)
    out = np.empty((*problem.shape[:2], problem.dimension))
    for cloud, history in recorded:
        states = history.states.astype(float)  # (T, N, K, S)
        weights = np.exp(history.log_weights.astype(float))
        weights /= weights.sum(axis=1, keepdims=True)
        mean = np.einsum("tnk,tnks->tks", weights, states)
        dev = states - mean[:, None]
        cov = np.einsum("tnk,tnks,tnkr->tksr", weights, dev, dev)
        cov += 1e-12 * np.eye(states.shape[-1])
        smoothed, _ = rts(mean, cov, F, Q)
        out[:, cloud.markers] = smoothed[..., : problem.dimension]
    return out


def ieks(problem: TrackingProblem, spec: FilterSpec, seed: int, passes: int) -> np.ndarray:
    """Iterated extended Kalman smoother (Bell 1994): the spec's Gaussian filter + RTS, then
    ``passes`` times a forward EKF pass whose update at frame k is linearised at the previous
    pass's smoothed position (one Gauss-Newton step about it) and RTS again; positions
    ``(T, M, 3)``. The engine's RTS smooths the filter's own posteriors (linearised at the
    filtered iterate), i.e. pass 0."""
    from engine.filters import extended
    from engine.filters.gaussian import run_gaussian_filter

    model = motion_model_of(spec, problem.frame_period_s, problem.dimension)
    F = np.asarray(model.transition(), dtype=float)
    Q = np.asarray(model.process_covariance(), dtype=float)
    _, x, P = gaussian_with_states(problem, spec, np.random.default_rng(seed), FilterHooks())
    smoothed, _ = rts(x, P, F, Q)
    sensor, p = problem.sensor, problem.dimension
    noise = extended.measurement_rows(sensor, sensor.noise_std)
    for _ in range(passes):
        around = smoothed[..., :p].copy()
        xs: list[np.ndarray] = []
        Ps: list[np.ndarray] = []

        def update(k: int, x_pred: np.ndarray, P_pred: np.ndarray,
                   around: np.ndarray = around, xs: list[np.ndarray] = xs,
                   Ps: list[np.ndarray] = Ps) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            z, points = problem.measured[k], around[k]
            used, close = extended.sensor_update_inputs(sensor, z, points)
            H = extended.sensor_jacobian(sensor, points, used, x_pred.shape[-1])
            R = extended.masked_noise(noise, extended.measurement_rows(sensor, used))
            K, singular = extended._linearised_gain(P_pred, H, R)
            linear = x_pred.copy()
            linear[:, :p] = points
            residual = extended.masked_residual(sensor, z, sensor.project(points), used)
            residual -= np.einsum("mcd,md->mc", H, x_pred - linear)
            x_new = x_pred + np.einsum("mdc,mc->md", K, residual)
            x_k, P_k, fell_back = extended.accept_update(
                x_pred, P_pred, x_new, extended.joseph(P_pred, K, H, R))
            xs.append(np.array(x_k))
            Ps.append(np.array(P_k))
            return x_k, P_k, close.any(axis=-1) | singular | fell_back

        run_gaussian_filter(problem, spec, np.random.default_rng(seed), FilterHooks(), update)
        smoothed, _ = rts(np.stack(xs), np.stack(Ps), F, Q)
    return np.asarray(smoothed[..., :p])


def chosen_spec(selection: MotionSelection, method: str, smoother: str) -> FilterSpec:
    """``method`` + ``smoother`` at the selection's model, as a fixed spec."""
    fields = selection.candidates[selection.chosen].fields()
    return FilterSpec.model_validate({"method": method, "smoother": smoother, **fields})


def estimates_of(problem: TrackingProblem, spec: FilterSpec, seed: int) -> np.ndarray:
    """The smoothed positions with a smoother, else the filtered ones ``(T, M, 3)``."""
    if spec.smoother == "none":
        out: FilterOutput = FILTERS[spec.method](problem, spec, np.random.default_rng(seed),
                                                 FilterHooks())
        return out.estimates_m
    _, smoothed, _, _ = filter_and_smooth(problem, spec, np.random.default_rng(seed),
                                          FilterHooks())
    return smoothed.estimates_m


def per_marker_estimates(problem: TrackingProblem, selection: MotionSelection, method: str,
                         smoother: str, seed: int) -> np.ndarray:
    """Each marker at its own maximum-likelihood candidate: the method run on the markers
    grouped by their choice, positions ``(T, M, 3)``."""
    out = np.empty((*problem.shape[:2], problem.dimension))
    choice = np.argmax(selection.log_likelihood, axis=0)
    for g in np.unique(choice):
        markers = np.flatnonzero(choice == g)
        sub = TrackingProblem(problem.sensor, problem.measured[:, markers],
                              problem.prior_mean_m[markers], problem.frame_period_s)
        fields = selection.candidates[int(g)].fields()
        spec = FilterSpec.model_validate({"method": method, "smoother": smoother, **fields})
        out[:, markers] = estimates_of(sub, spec, seed)
    return out


def describe(selection: MotionSelection) -> str:
    chosen = selection.candidates[selection.chosen]
    level = (f"rw {1000 * chosen.level:.3g} mm" if chosen.motion_model == "random_walk"
             else f"ou {chosen.level:.3g} m/s tau {chosen.time_constant_s:.3g} s"
             if chosen.motion_model == "ornstein_uhlenbeck" else f"cv {chosen.level:.3g}")
    marks = ", ".join(f"{c.motion_model[:2]} {c.level:.3g}"
                      for c in selection.per_marker_choice())
    return f"{level} (per marker: {marks})"


def selected_rows(problem: TrackingProblem, truth: np.ndarray, single: np.ndarray, seed: int,
                  results: dict[str, Errors]) -> None:
    """The selection by both evaluators (choice, cost against one EKF run), then the methods
    at the ``kf`` evaluator's choice, pooled and per marker."""
    base = FilterSpec.model_validate({"method": "ekf"})
    started = time.perf_counter()
    FILTERS["ekf"](problem, base, np.random.default_rng(seed), FilterHooks())
    ekf_s = time.perf_counter() - started
    selections = {}
    for evaluator in ("kf", "ekf"):
        selection = select_motion(problem, base, evaluator=evaluator)
        selections[evaluator] = selection
        print(f"selection by {evaluator}: {describe(selection)}; {selection.runtime_s:.2f} s = "
              f"{selection.runtime_s / ekf_s:.1f} x one ekf run ({ekf_s:.2f} s)", flush=True)
    selection = selections["kf"]
    for method in ("ekf", "iekf", "ukf"):
        for smoother in ("none", "rts"):
            tail = " + rts" if smoother == "rts" else " (filter alone)"
            label = f"{method}{tail} (selected)"
            spec = chosen_spec(selection, method, smoother)
            results[label] = errors(estimates_of(problem, spec, seed), truth, single)
            row(label, results[label])
    for method in ("iekf", "ukf"):
        label = f"{method} + rts (selected per marker)"
        results[label] = errors(per_marker_estimates(problem, selection, method, "rts", seed),
                                truth, single)
        row(label, results[label])


def row(label: str, e: Errors) -> None:
    print(f"{label:<66} {e['worst']:>9.2f} {e['single_pooled']:>10.2f} "
          f"{e['single_worst']:>11.2f}", flush=True)


def run_seed(seed: int, quick: bool, fixed: bool = True) -> dict[str, Errors]:
    problem, truth, single = preset(seed)
    print(f"-- {PRESET}, seed {seed}: {single.mean():.1%} single-camera marker-frames")
    print(f"{'method + smoother (motion noise)':<66} {'worst mm':>9} {'1-cam pool':>10} "
          f"{'1-cam worst':>11}")
    results: dict[str, Errors] = {}
    filled, _ = spline_fill(problem.sensor.triangulate(problem.measured))
    results["triangulate + spline"] = errors(filled, truth, single)
    row("triangulate + spline", results["triangulate + spline"])
    selected_rows(problem, truth, single, seed, results)
    for method, motion, level, smoother, extra in (configurations(quick) if fixed else []):
        label = label_of(method, motion, level, smoother, extra)
        spec = spec_of(method, motion, level, smoother, **extra)
        _, smoothed, _, _ = filter_and_smooth(problem, spec, np.random.default_rng(seed),
                                              FilterHooks())
        results[label] = errors(smoothed.estimates_m, truth, single)
        row(label, results[label])
        if method == "iekf" and motion == "cv" and not extra:
            label = label.replace("iekf + rts", "iekf + ieks 2 passes")
            results[label] = errors(ieks(problem, spec, seed, 2), truth, single)
            row(label, results[label])
        if smoother == "ffbsi":
            label = label.replace("ffbsi", "moment-matched rts")
            results[label] = errors(moment_rts(problem, spec, seed), truth, single)
            row(label, results[label])
    return results


def robustness(seed: int, accels: list[float]) -> None:
    """Worst-marker RMSE (filter, + rts) of iekf and ukf at each CV noise on lab-8-cams and
    the fast scenes, all cameras seeing (no occluders)."""
    from bench_rigid3d import fast_scene

    scene = build_scene(SceneSpec.model_validate({"preset": "lab-8-cams"}))
    capture = simulate_capture(scene, random_streams(seed)[0])
    assert scene.truth_m is not None
    sensor = scene.sensor
    cases = [("lab-8-cams", TrackingProblem(sensor, capture.measured, scene.truth_m[0],
                                            scene.frame_period_s), scene.truth_m)]
    for kind in ("spin", "fast8"):
        truth = fast_scene(kind, sensor)
        rng = np.random.default_rng(seed)
        pixels = sensor.project(truth) + 0.3 * rng.standard_normal(
            (*truth.shape[:2], sensor.cameras, 2))
        measured = np.where(sensor.visible(truth)[..., None], pixels, np.nan)
        cases.append((kind, TrackingProblem(sensor, measured, truth[0], 0.01), truth))
    print(f"-- robustness, seed {seed}: worst-marker RMSE mm, filter / + rts")
    print(f"{'scene':<12} {'method':<6} " + " ".join(f"{f'cv {a:g}':>15}" for a in accels))
    for name, problem, truth in cases:
        for method in ("iekf", "ukf"):
            cells = []
            for a in accels:
                out, smoothed, _, _ = filter_and_smooth(
                    problem, spec_of(method, "cv", a, "rts"), np.random.default_rng(seed),
                    FilterHooks())
                worst = [1000 * np.sqrt(np.mean(np.sum((e - truth) ** 2, -1), 0)).max()
                         for e in (out.estimates_m, smoothed.estimates_m)]
                cells.append(f"{worst[0]:>7.2f}/{worst[1]:<7.2f}")
            print(f"{name:<12} {method:<6} " + " ".join(cells), flush=True)
    print(f"-- robustness, seed {seed}: the selected noise (kf evaluator), worst-marker RMSE "
          "mm, filter / + rts")
    for name, problem, truth in cases:
        selection = select_motion(problem, FilterSpec.model_validate({"method": "ekf"}))
        cells = []
        for method in ("ekf", "iekf", "ukf"):
            worst = [1000 * np.sqrt(np.mean(np.sum((estimates_of(
                problem, chosen_spec(selection, method, smoother), seed) - truth) ** 2, -1),
                0)).max() for smoother in ("none", "rts")]
            cells.append(f"{method} {worst[0]:.2f}/{worst[1]:.2f}")
        print(f"{name:<12} {describe(selection)}: " + "  ".join(cells), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--quick", action="store_true", help="fewer rows, no particle row")
    parser.add_argument("--no-robustness", action="store_true")
    parser.add_argument("--selected-only", action="store_true",
                        help="the selected-noise rows only (no fixed-noise grid)")
    args = parser.parse_args()
    runs = [run_seed(seed, args.quick, not args.selected_only) for seed in args.seeds]
    print(f"-- mean over seeds {args.seeds}")
    for label in runs[0]:
        row(label, {k: float(np.mean([r[label][k] for r in runs])) for k in runs[0][label]})
    per_marker = {label: float(np.mean([r[label]["single_worst"] for r in runs]))
                  for label in runs[0] if label != "triangulate + spline"}
    best = min(per_marker, key=lambda label: per_marker[label])
    meets = [label for label, value in per_marker.items() if value <= 20.0]
    print(f"target: best per-marker + smoother <= 20 mm worst marker on single-camera frames: "
          f"best {best} {per_marker[best]:.2f} mm; meeting it: {', '.join(meets) or 'none'}")
    if not args.no_robustness:
        robustness(args.seeds[0], [3.0, 5.0, 10.0, 30.0])


if __name__ == "__main__":
    main()
