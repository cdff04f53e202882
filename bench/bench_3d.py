"""3D particle-filter benchmark (issue 13): the bootstrap proposal against the linearised optimal
proposal (``engine.filters.proposals``) on an 8-camera pinhole lab, with the EKF beside them.

Prints numbers (never asserts on them). Run: ``python bench/bench_3d.py [--quick]``.

The scene is built here directly from arrays (the ``lab-8-cams`` geometry of issue 13): 8
pinhole cameras (2048 x 1088 px, focal 1400 px, centroid noise 0.3 px) at 2.6 m height on a
circle of radius 4.5 m, looking at (0, 0, 0.9) m; 8 markers on the corners of a 0.40 x 0.30 x
0.20 m box carried along a figure-eight (about 1.3 m/s mean speed) with yaw along the path and
a tilt oscillation, 100 Hz, 400 frames. Every marker is seen by the cameras whose image it
falls in (no occluders). The filters get the true frame-0 positions as their prior mean.

Per method and particle count it prints the worst marker's RMSE and RMSE / PCRB (the filtering
bound of ``engine.pcrb.sensor_pcrb_series_mm`` under the filter's own motion model, the ratio
of each marker's RMSE to its bound, worst marker), the median ESS / N over frames and markers,
the filter's wall and CPU time (warm process: each configuration runs once untimed first
so that compilation is excluded; the best of ``--repeats`` timed runs) and its peak memory (one
more run under ``tracemalloc``: the numpy arrays the run allocates, the arrays compiled kernels
allocate internally excluded, less than a tenth of it). Then, per method, each particle count's
time over the smallest's and the peak memory per particle and marker (issue 13: 50 000
particles within 10x the time of 5000, memory O(N M)).
"""

from __future__ import annotations

import argparse
import itertools
import resource
import sys
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import engine.filters.particle as particle_filters
from engine.filters import FILTERS, FilterHooks, TrackingProblem
from engine.measurement import simulate_capture
from engine.motion_models import motion_model_of
from engine.pcrb import rmse_bound_mm, sensor_pcrb_series_mm
from engine.run import random_streams
from engine.scene import build_scene
from engine.sensors.pinhole import PinholeCamera, look_at_rotation
from engine.spec import FilterSpec, SceneSpec

FRAME_PERIOD_S = 0.01
BOX_M = (0.40, 0.30, 0.20)


def lab_cameras(cameras: int = 8, radius_m: float = 4.5, height_m: float = 2.6,
                noise_px: float = 0.3) -> PinholeCamera:
    """The lab: ``cameras`` pinhole cameras evenly on a circle, looking at (0, 0, 0.9) m."""
    angles = 2 * np.pi * np.arange(cameras) / cameras
    positions = np.stack([radius_m * np.cos(angles), radius_m * np.sin(angles),
                          np.full(cameras, height_m)], axis=-1)
    rotation = look_at_rotation(positions, np.broadcast_to([0.0, 0.0, 0.9], positions.shape))
    return PinholeCamera(
        rotation=rotation,
        translation_m=-np.einsum("cij,cj->ci", rotation, positions),
        focal_px=np.full((cameras, 2), 1400.0),
        principal_point_px=np.tile([1024.0, 544.0], (cameras, 1)),
        image_size_px=np.tile([2048.0, 1088.0], (cameras, 1)),
        noise_std_px=np.full(cameras, noise_px),
    )


def figure_eight_truth(frames: int, speed_m_s: float = 1.3) -> np.ndarray:
    """Marker positions ``(T, 8, 3)``: the box corners on a figure-eight (lemniscate of
    Gerono, 1.6 x 0.8 m, centre height 0.9 m with a 5 cm bob) at ``speed_m_s`` mean speed,
    yawing along the path and tilting +-15 degrees."""
    fine = np.linspace(0.0, 2 * np.pi, 20001)
    path = np.stack([0.8 * np.sin(fine), 0.4 * np.sin(2 * fine)], axis=-1)
    loop_m = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=-1)))
    t = np.arange(frames) * FRAME_PERIOD_S
    phase = 2 * np.pi * speed_m_s * t / loop_m
    centre = np.stack([0.8 * np.sin(phase), 0.4 * np.sin(2 * phase),
                       0.9 + 0.05 * np.sin(2 * phase)], axis=-1)
    heading = np.unwrap(np.arctan2(0.8 * np.cos(2 * phase), 0.8 * np.cos(phase)))
    tilt = np.radians(15.0) * np.sin(3 * phase)
    rotation = Rotation.from_euler("ZX", np.stack([heading, tilt], axis=-1))
    half = 0.5 * np.asarray(BOX_M)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    offsets = corners * half
    out = np.empty((frames, offsets.shape[0], 3))
    for k in range(frames):
        out[k] = centre[k] + rotation[k].apply(offsets)
    return out


def capture(sensor: PinholeCamera, truth: np.ndarray, seed: int) -> tuple[np.ndarray,
                                                                          np.ndarray]:
    """Centroids ``(T, M, C, 2)`` (NaN where the camera does not see the marker) and the
    visibility mask ``(T, M, C)``."""
    rng = np.random.default_rng(seed)
    visible = sensor.visible(truth)
    pixels = sensor.project(truth)
    pixels = pixels + sensor.noise_std[:, None] * rng.standard_normal(pixels.shape)
    return np.where(visible[..., None], pixels, np.nan), visible


def make_problem(sensor: PinholeCamera, measured: np.ndarray, truth: np.ndarray
                 ) -> TrackingProblem:
    return TrackingProblem(sensor=sensor, measured=measured, prior_mean_m=truth[0],
                           frame_period_s=FRAME_PERIOD_S)


def preset_problem(name: str, seed: int, frames: int | None
                   ) -> tuple[TrackingProblem, np.ndarray, np.ndarray]:
    """A 3D preset's capture (the engine's simulation, measurement stream of ``seed``), the
    truth and the visibility mask, the first ``frames`` frames."""
    scene = build_scene(SceneSpec.model_validate({"preset": name}))
    capture = simulate_capture(scene, random_streams(seed)[0])
    assert scene.truth_m is not None
    cut = slice(0, frames)
    truth, measured = scene.truth_m[cut], capture.measured[cut]
    problem = TrackingProblem(scene.sensor, measured, truth[0], scene.frame_period_s)
    return problem, truth, capture.visible[cut]


def filter_spec(method: str, particles: int, motion: tuple[str, float], **extra: Any
                ) -> FilterSpec:
    """The method's spec under ``motion``: ('constant_velocity', white-noise acceleration std
    m/s^2) or ('random_walk', step std m)."""
    model, level = motion
    noise = "accel_noise_m_s2" if model == "constant_velocity" else "process_noise_m"
    fields: dict[str, Any] = {"method": method, "motion_model": model, noise: level, **extra}
    if FILTERS[method].capabilities.kind == "particle":
        fields["particles"] = particles
    return FilterSpec.model_validate(fields)


def run_once(problem: TrackingProblem, spec: FilterSpec, seed: int) -> tuple[Any, float, float]:
    started, cpu = time.perf_counter(), time.process_time()
    out = FILTERS[spec.method](problem, spec, np.random.default_rng(seed), FilterHooks())
    return out, time.perf_counter() - started, time.process_time() - cpu


def bound(problem: TrackingProblem, truth: np.ndarray, visible: np.ndarray,
          spec: FilterSpec) -> np.ndarray:
    """Per-marker PCRB on the RMSE ``(M,)`` in mm under the spec's motion model."""
    model = motion_model_of(spec, problem.frame_period_s, 3)
    filtered, _ = sensor_pcrb_series_mm(
        truth, problem.sensor, visible, model.transition(), model.process_covariance(),
        model.prior_covariance(spec.prior_std_m),
    )
    return np.asarray(rmse_bound_mm(filtered))


def peak_memory_mib(problem: TrackingProblem, spec: FilterSpec, seed: int) -> float:
    """The peak of the memory traced by ``tracemalloc`` during one run, MiB."""
    tracemalloc.start()
    try:
        run_once(problem, spec, seed)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak / 2**20


def evaluate(problem: TrackingProblem, truth: np.ndarray, visible: np.ndarray, label: str,
             spec: FilterSpec, repeats: int, seed: int) -> dict[str, float]:
    run_once(problem, spec, seed)  # compile, warm caches
    timings = [run_once(problem, spec, seed + 1 + r) for r in range(repeats)]
    out, wall, cpu = min(timings, key=lambda item: item[1])
    memory = peak_memory_mib(problem, spec, seed)
    error = np.linalg.norm(out.estimates_m - truth, axis=-1) * 1000.0
    rmse = np.sqrt(np.mean(error**2, axis=0))
    pcrb = bound(problem, truth, visible, spec)
    ratio = rmse / pcrb
    n = spec.particles if FILTERS[spec.method].capabilities.kind == "particle" else None
    ess = float(np.median(out.ess) / n) if n else float("nan")
    row = {"rmse_mm": float(rmse.max()), "ratio": float(ratio.max()), "ess": ess,
           "wall_s": wall, "cpu_s": cpu, "memory_mib": memory}
    particles = f"{n:>6}" if n else f"{'-':>6}"
    print(f"{label:<28} {particles} {row['rmse_mm']:>9.3f} {row['ratio']:>8.2f} "
          f"{ess:>8.3f} {wall:>8.3f} {cpu:>8.3f} {memory:>8.1f}", flush=True)
    return row


def print_scaling(rows: dict[str, dict[int, dict[str, float]]], markers: int) -> None:
    """Per method, each particle count's wall and CPU time over the next smaller count's, and
    the peak memory in bytes per particle and marker."""
    for label, by_n in rows.items():
        counts = sorted(by_n)
        parts = [
            f"N={n}: {by_n[n]['memory_mib'] * 2**20 / (n * markers):.0f} B per particle-marker"
            for n in counts[:1]
        ]
        for smaller, n in itertools.pairwise(counts):
            wall = by_n[n]["wall_s"] / by_n[smaller]["wall_s"]
            cpu = by_n[n]["cpu_s"] / by_n[smaller]["cpu_s"]
            parts.append(
                f"N={n}: {wall:.2f}x the wall time of N={smaller} ({cpu:.2f}x CPU) for "
                f"{n / smaller:.0f}x the particles, "
                f"{by_n[n]['memory_mib'] * 2**20 / (n * markers):.0f} B per particle-marker"
            )
        print(f"scaling {label}: " + "; ".join(parts))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="100 frames, 1 repeat")
    parser.add_argument("--frames", type=int, default=400)
    parser.add_argument("--particles", type=int, nargs="+", default=[500, 5000, 50000])
    parser.add_argument("--accel", type=float, nargs="*", default=[30.0],
                        help="white-noise acceleration std(s) of the constant-velocity model")
    parser.add_argument("--step", type=float, nargs="*", default=[],
                        help="step std(s) per frame of the random-walk model, m")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--preset", default=None,
                        help="a 3D preset (e.g. lab-8-cams) instead of the scene built here")
    parser.add_argument("--resampling", default="multinomial")
    parser.add_argument("--linearization", nargs="+", default=["mean"],
                        choices=["mean", "particle"],
                        help="where the linearised proposal linearises the sensor")
    parser.add_argument("--no-bootstrap", action="store_true")
    args = parser.parse_args()
    frames, repeats = (100, 1) if args.quick else (args.frames, args.repeats)
    if args.quick:
        args.particles = [n for n in args.particles if n <= 5000]
    if args.preset:
        problem, truth, visible = preset_problem(args.preset, args.seed, frames)
    else:
        sensor = lab_cameras()
        truth = figure_eight_truth(frames)
        measured, visible = capture(sensor, truth, args.seed)
        problem = make_problem(sensor, measured, truth)
    seen = visible.sum(axis=-1)
    dt = problem.frame_period_s
    speed = np.linalg.norm(np.diff(truth, axis=0), axis=-1).mean() / dt
    print(f"{args.preset or 'lab (built here)'}: {problem.sensor.cameras} cameras, "
          f"{truth.shape[1]} markers, {truth.shape[0]} frames at {1 / dt:.0f} Hz, mean marker "
          f"speed {speed:.2f} m/s, cameras per marker-frame {seen.min()}..{seen.max()} "
          f"(median {np.median(seen):.0f})")
    print(f"{'method':<28} {'N':>6} {'RMSE mm':>9} {'/PCRB':>8} {'ESS/N':>8} {'wall s':>8} "
          f"{'CPU s':>8} {'peak MiB':>8}   (worst marker; ESS/N median)")
    motions = [("constant_velocity", a) for a in args.accel] + [
        ("random_walk", s) for s in args.step
    ]
    for motion in motions:
        print(f"-- {motion[0]} " + (f"white-noise acceleration {motion[1]:g} m/s^2"
                                    if motion[0] == "constant_velocity"
                                    else f"step {motion[1]:g} m per frame"))
        evaluate(problem, truth, visible, "ekf", filter_spec("ekf", 0, motion), repeats,
                 args.seed)
        rows: dict[str, dict[int, dict[str, float]]] = {}
        for n in args.particles:
            for linearization in args.linearization:
                particle_filters.LINEARIZATION = linearization
                spec = filter_spec("bootstrap", n, motion, proposal="linearized",
                                   resampling=args.resampling)
                label = f"bootstrap/linearized ({linearization})"
                rows.setdefault(label, {})[n] = evaluate(problem, truth, visible, label, spec,
                                                         repeats, args.seed)
            if not args.no_bootstrap:
                spec = filter_spec("bootstrap", n, motion, proposal="bootstrap",
                                   resampling=args.resampling)
                rows.setdefault("bootstrap/bootstrap", {})[n] = evaluate(
                    problem, truth, visible, "bootstrap/bootstrap", spec, repeats, args.seed
                )
        print_scaling(rows, truth.shape[1])
    rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"process peak resident memory {rss_mib:.0f} MiB (everything, compiled code included)")
    print("issue 13's targets (lab-8-cams, one core, warm process): the default particle "
          "method (the linearised proposal in 3D) within 1.5x the PCRB with median ESS/N >= 0.2 "
          "at 500 and 5000 particles, <= 0.3 s at 500 and <= 2 s at 5000, 50 000 <= 10x the "
          "5000 time; the plain bootstrap at 5000 <= 1.0 s (expected to fail on accuracy); "
          "EKF within 1.2x")


if __name__ == "__main__":
    main()
