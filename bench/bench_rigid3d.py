"""The 3D rigid filter (``engine.filters.rigid3d``, issue 13) against the industry's pipeline.

Prints numbers (never asserts on them). Run: ``python bench/bench_rigid3d.py [--seeds 0 1 2]``.

On ``lab-8-cams-occluded`` (the engine's simulated capture, measurement stream of each seed):
per row the worst marker's RMSE over the whole run, and on the frames where a marker is seen by
exactly one camera the pooled RMSE and the worst marker's; the rows are ``triangulate`` +
``spline`` (``engine.gap_fill.spline_fill`` on ``sensor.triangulate``), the per-marker iterated
EKF + RTS (constant velocity, ``--accel``), and the rigid filter with and without RTS, with the
layout learned (the default spec otherwise: self-tuning noise) or given, and with the fixed
default noise. The learnt layout's error (shape, after Kabsch onto the true layout) and the
consistency flags are printed beside. Robustness (issue 15 in 3D): the default filter against
fixed-noise settings on a 12 rad/s spin and a fast figure-eight in the unoccluded lab. Speed:
the rigid filter against the per-marker default (``ekf``, default spec) on ``lab-8-cams``,
warm, best of ``--repeats``, no observers.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.filters import FILTERS, FilterHooks, TrackingProblem
from engine.filters.rigid import RigidOutput
from engine.filters.rigid3d import fit_pose_3d, rigid3d_smooth
from engine.gap_fill import spline_fill
from engine.measurement import simulate_capture
from engine.run import random_streams
from engine.scene import build_scene
from engine.smoothing import filter_and_smooth
from engine.spec import FilterSpec, SceneSpec


def preset(name: str, seed: int) -> tuple[TrackingProblem, np.ndarray, np.ndarray]:
    """(problem with the true frame-0 prior, truth ``(T, M, 3)``, single-camera ``(T, M)``)."""
    scene = build_scene(SceneSpec.model_validate({"preset": name}))
    capture = simulate_capture(scene, random_streams(seed)[0])
    assert scene.truth_m is not None
    problem = TrackingProblem(scene.sensor, capture.measured, scene.truth_m[0],
                              scene.frame_period_s)
    return problem, scene.truth_m, capture.visible.sum(axis=-1) == 1


def errors(estimates: np.ndarray, truth: np.ndarray, single: np.ndarray) -> dict[str, float]:
    err = 1000 * np.linalg.norm(estimates - truth, axis=-1)  # (T, M) mm
    worst = float(np.sqrt(np.nanmean(err**2, axis=0)).max())
    pooled = float(np.sqrt(np.nanmean(err[single] ** 2)))
    per_marker = [np.sqrt(np.nanmean(err[single[:, m], m] ** 2))
                  for m in range(err.shape[1]) if single[:, m].any()]
    return {"worst": worst, "single_pooled": pooled, "single_worst": float(np.max(per_marker))}


def row(label: str, e: dict[str, float], extra: str = "") -> None:
    print(f"{label:<40} {e['worst']:>9.2f} {e['single_pooled']:>10.2f} "
          f"{e['single_worst']:>10.2f}  {extra}", flush=True)


def rigid_spec(**fields: Any) -> FilterSpec:
    return FilterSpec.model_validate({"method": "rigid", **fields})


def timed(fn: Any, repeats: int) -> tuple[Any, float]:
    fn()  # compile, warm caches
    best, out = np.inf, None
    for _ in range(repeats):
        started = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - started)
    return out, best


def accuracy(seed: int, accel: float) -> dict[str, dict[str, float]]:
    problem, truth, single = preset("lab-8-cams-occluded", seed)
    print(f"-- lab-8-cams-occluded, seed {seed}: {single.mean():.1%} single-camera "
          f"marker-frames")
    print(f"{'method':<40} {'worst mm':>9} {'1-cam pool':>10} {'1-cam worst':>10}")
    results: dict[str, dict[str, float]] = {}
    tri = problem.sensor.triangulate(problem.measured)
    filled, _ = spline_fill(tri)
    results["triangulate+spline"] = errors(filled, truth, single)
    row("triangulate + spline", results["triangulate+spline"])
    iekf = FilterSpec.model_validate({"method": "iekf", "motion_model": "constant_velocity",
                                      "accel_noise_m_s2": accel, "smoother": "rts"})
    _, smoothed, _, _ = filter_and_smooth(problem, iekf, np.random.default_rng(seed),
                                          FilterHooks())
    results["iekf+rts"] = errors(smoothed.estimates_m, truth, single)
    row(f"iekf + rts (cv {accel:g} m/s^2)", results["iekf+rts"])
    for label, spec in [
        ("rigid learned", rigid_spec(rigid_layout="learned")),
        ("rigid true layout", rigid_spec(rigid_layout="fixed")),
        ("rigid learned, fixed default noise", rigid_spec(rigid_layout="learned",
                                                          rigid_noise="fixed")),
    ]:
        out, est_s, _, info = rigid3d_smooth(problem, spec, np.random.default_rng(seed),
                                             FilterHooks())
        assert isinstance(out, RigidOutput) and out.consistency is not None
        flags = (f"inconsistent {int(out.consistency.inconsistent.sum())} frames, "
                 f"re-initialised {out.consistency.reinitialised_frames}")
        extra = ""
        if spec.rigid_layout == "learned":
            rows: Any = info["layout"]
            layout = np.array([r["offset_m"] for r in rows])
            true = truth[0] - truth[0].mean(axis=0)
            centre, rotation, _ = fit_pose_3d(layout, true)
            shape_mm = 1000 * np.linalg.norm(centre + layout @ rotation.T - true, axis=1)
            extra = f"; layout shape error max {shape_mm.max():.3f} mm"
        results[label] = errors(out.estimates_m, truth, single)
        row(label, results[label], flags)
        results[label + " + rts"] = errors(est_s, truth, single)
        row(label + " + rts", results[label + " + rts"], extra.lstrip("; "))
    return results


def fast_scene(kind: str, sensor: Any, frames: int = 300) -> np.ndarray:
    """Marker truth ``(T, 8, 3)`` of the 0.40 x 0.30 x 0.20 m box in the lab: 'spin' (12 rad/s
    about a tilted axis while circling at 1.6 m/s) or 'fast8' (a 1 s figure-eight, peak
    acceleration ~90 m/s^2, yawing +-2 rad)."""
    from engine.filters.rigid3d import so3_exp

    dt = 0.01
    t = np.arange(frames) * dt
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    box = corners * np.array([0.20, 0.15, 0.10])
    if kind == "spin":
        axis = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
        centre = np.stack([0.8 * np.cos(2 * t), 0.8 * np.sin(2 * t), 0.9 + 0 * t], -1)
        rotations = [so3_exp(12.0 * tk * axis) for tk in t]
    else:
        phase = 2 * np.pi * t
        centre = np.stack([0.8 * np.sin(phase), 0.4 * np.sin(2 * phase),
                           0.9 + 0.05 * np.sin(2 * phase)], -1)
        rotations = [so3_exp(np.array([0.0, 0.0, 2 * np.sin(p)])) for p in phase]
    return np.stack([c + box @ r.T for c, r in zip(centre, rotations, strict=True)])


def robustness(seed: int) -> None:
    """Issue 15's question in 3D: the default (self-tuning) filter against fixed-noise
    settings on motions nobody tuned it for; worst-marker RMSE mm, layout learnt."""
    problem0, _, _ = preset("lab-8-cams", seed)
    sensor = problem0.sensor
    settings: list[tuple[str, dict[str, Any]]] = [
                ("default (adaptive)", {}), ("fixed 150 / 20 (default levels)",
                                           {"rigid_noise": "fixed"}),
                ("fixed 400 / 100", {"rigid_noise": "fixed", "accel_noise_m_s2": 400.0,
                                     "angular_accel_noise_rad_s2": 100.0}),
                ("fixed 30 / 20", {"rigid_noise": "fixed", "accel_noise_m_s2": 30.0}),
                ("fixed 10 / 5", {"rigid_noise": "fixed", "accel_noise_m_s2": 10.0,
                                  "angular_accel_noise_rad_s2": 5.0})]
    for kind in ("spin", "fast8"):
        truth = fast_scene(kind, sensor)
        rng = np.random.default_rng(seed)
        pixels = sensor.project(truth) + 0.3 * rng.standard_normal((*truth.shape[:2],
                                                                    sensor.cameras, 2))
        measured = np.where(sensor.visible(truth)[..., None], pixels, np.nan)
        problem = TrackingProblem(sensor, measured, truth[0], 0.01)
        accel = np.linalg.norm(np.diff(truth[:, 0], 2, axis=0), axis=-1) / 0.01**2
        print(f"-- {kind}: 300 frames, marker acceleration median {np.median(accel):.0f}, "
              f"max {accel.max():.0f} m/s^2; accel / angular noise m/s^2 / rad/s^2")
        for label, fields in settings:
            spec = rigid_spec(rigid_layout="learned", **fields)
            out, est_s, _, _ = rigid3d_smooth(problem, spec, np.random.default_rng(seed),
                                              FilterHooks())
            assert isinstance(out, RigidOutput) and out.consistency is not None
            worst = [1000 * np.sqrt(np.mean(np.sum((e - truth) ** 2, -1), 0)).max()
                     for e in (out.estimates_m, est_s)]
            print(f"{label:<34} filter {worst[0]:7.2f}  + rts {worst[1]:7.2f}  inconsistent "
                  f"{int(out.consistency.inconsistent.sum())} frames", flush=True)


def speed(repeats: int) -> None:
    problem, _, _ = preset("lab-8-cams", 0)
    ekf = FilterSpec.model_validate({"method": "ekf"})
    _, ekf_s = timed(lambda: FILTERS["ekf"](problem, ekf, np.random.default_rng(0),
                                            FilterHooks()), repeats)
    print(f"-- speed, lab-8-cams (400 frames x 8 markers x 8 cameras), best of {repeats}, warm")
    print(f"ekf (per-marker default)                  {ekf_s:8.3f} s")
    for label, spec in [("rigid learned (adaptive noise)", rigid_spec(rigid_layout="learned")),
                        ("rigid true layout (adaptive)", rigid_spec(rigid_layout="fixed")),
                        ("rigid learned, fixed noise", rigid_spec(rigid_layout="learned",
                                                                 rigid_noise="fixed"))]:
        _, rigid_s = timed(lambda s=spec: FILTERS["rigid"](problem, s, np.random.default_rng(0),
                                                            FilterHooks()), repeats)
        _, smooth_s = timed(lambda s=spec: rigid3d_smooth(problem, s, np.random.default_rng(0),
                                                          FilterHooks()), repeats)
        print(f"{label:<40} {rigid_s:8.3f} s ({rigid_s / ekf_s:.2f}x ekf); with RTS "
              f"{smooth_s:.3f} s ({smooth_s / ekf_s:.2f}x)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--accel", type=float, default=30.0,
                        help="white-noise acceleration of the per-marker iekf row, m/s^2")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-speed", action="store_true")
    parser.add_argument("--no-robustness", action="store_true")
    args = parser.parse_args()
    runs = [accuracy(seed, args.accel) for seed in args.seeds]
    if len(runs) > 1:
        print(f"-- mean over seeds {args.seeds}")
        for label in runs[0]:
            mean = {k: float(np.mean([r[label][k] for r in runs])) for k in runs[0][label]}
            row(label, mean)
    reference = {k: float(np.mean([r["triangulate+spline"][k] for r in runs]))
                 for k in runs[0]["triangulate+spline"]}
    best = {k: float(np.mean([r["rigid learned + rts"][k] for r in runs])) for k in reference}
    print(f"targets: rigid learned + rts worst {best['worst']:.2f} mm <= 0.1 x "
          f"{reference['worst']:.1f} = {0.1 * reference['worst']:.2f}; one-camera frames "
          f"pooled {best['single_pooled']:.2f} <= 2, worst {best['single_worst']:.2f} <= 3")
    if not args.no_robustness:
        robustness(args.seeds[0])
    if not args.no_speed:
        speed(args.repeats)


if __name__ == "__main__":
    main()
