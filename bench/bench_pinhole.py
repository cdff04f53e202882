"""Pinhole camera benchmark: throughput of the compiled centroid likelihood (projections per
second: particle x marker x camera terms), of the numpy projection, and the time of
``triangulate`` and ``spline_fill`` on a lab-8-cams-sized capture (400 frames x 8 markers x 8
cameras: issue #13's targets are the plain bootstrap at 5000 particles <= 1.0 s over the whole
run, so the likelihood must reach about 1.3e8 projections/s, and ``triangulate`` <= 20 ms).

Prints numbers (never asserts on them). One core, warm process (kernels compiled and loaded
before timing). Run: ``python bench/bench_pinhole.py [--quick]``.
"""

from __future__ import annotations

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")  # one core, before numpy loads its BLAS

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from functools import partial  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.gap_fill import spline_fill  # noqa: E402
from engine.sensors.pinhole import PinholeCamera, look_at_rotation  # noqa: E402

FRAMES, MARKERS, CAMERAS = 400, 8, 8
TARGET_M = np.array([0.0, 0.0, 0.9])


def lab_cameras(distorted: bool, rng: np.random.Generator) -> PinholeCamera:
    """lab-8-cams' rig: 8 cameras at 2.6 m on a 4.5 m circle looking at (0, 0, 0.9) m,
    2048 x 1088 px, focal 1400 px, 0.3 px noise; optionally a mild Brown-Conrady lens."""
    angles = np.arange(CAMERAS) * 2 * np.pi / CAMERAS
    positions = np.stack([4.5 * np.cos(angles), 4.5 * np.sin(angles), np.full(CAMERAS, 2.6)], 1)
    rotation = look_at_rotation(positions, TARGET_M)
    distortion = rng.normal(size=(CAMERAS, 5)) * np.array([0.08, 0.03, 0.001, 0.001, 0.005])
    return PinholeCamera(
        rotation=rotation,
        translation_m=-np.einsum("cij,cj->ci", rotation, positions),
        focal_px=np.full((CAMERAS, 2), 1400.0),
        principal_point_px=np.tile([1024.0, 544.0], (CAMERAS, 1)),
        image_size_px=np.tile([2048.0, 1088.0], (CAMERAS, 1)),
        distortion=distortion * distorted,
        noise_std_px=np.full(CAMERAS, 0.3),
    )


def median_time(function: Callable[[], object], repeats: int) -> float:
    function()  # warm: compiled, caches filled
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def capture(camera: PinholeCamera, rng: np.random.Generator,
            missing: float) -> tuple[np.ndarray, np.ndarray]:
    """Truth ``(T, M, 3)`` in the volume and noisy centroids ``(T, M, C, 2)`` with a fraction
    ``missing`` of marker-camera pairs unseen."""
    truth = TARGET_M + rng.uniform(-1, 1, size=(FRAMES, MARKERS, 3)) * np.array([1.5, 1.5, 0.5])
    measured = camera.project(truth) + rng.normal(size=(FRAMES, MARKERS, CAMERAS, 2)) * 0.3
    measured[rng.random((FRAMES, MARKERS, CAMERAS)) < missing] = np.nan
    return truth, measured


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    args = parser.parse_args()
    repeats = 5 if args.quick else 20
    rng = np.random.default_rng(1)
    print(f"pinhole camera, lab-8-cams rig (C={CAMERAS}), M={MARKERS}, one core, warm")
    for distorted in (False, True):
        camera = lab_cameras(distorted, rng)
        lens = "distorted lens" if distorted else "no distortion"
        truth, measured = capture(camera, rng, missing=0.0)
        print(f"\n-- {lens}")
        for particles in (500, 5000, 50000):
            positions = truth[0] + rng.normal(size=(particles, MARKERS, 3)) * 0.01
            seconds = median_time(partial(camera.log_likelihood, positions, measured[0]),
                                  repeats)
            rate = particles * MARKERS * CAMERAS / seconds
            print(f"log_likelihood N={particles:>6}: {1e3 * seconds:8.3f} ms/frame, "
                  f"{rate / 1e6:7.1f} M projections/s, x{FRAMES} frames = "
                  f"{FRAMES * seconds:6.3f} s")
        positions = truth[0] + rng.normal(size=(5000, MARKERS, 3)) * 0.01
        seconds = median_time(partial(camera.project, positions), max(3, repeats // 4))
        print(f"numpy project  N=  5000: {1e3 * seconds:8.3f} ms/frame, "
              f"{5000 * MARKERS * CAMERAS / seconds / 1e6:7.1f} M projections/s (reference)")
        for missing in (0.0, 0.3):
            truth, measured = capture(camera, rng, missing)
            seconds = median_time(partial(camera.triangulate, measured), repeats)
            points = camera.triangulate(measured)
            error_mm = 1e3 * np.linalg.norm(points - truth, axis=-1)
            print(f"triangulate {FRAMES}x{MARKERS}x{CAMERAS}, {100 * missing:.0f}% unseen: "
                  f"{1e3 * seconds:6.2f} ms (RMSE {np.sqrt(np.nanmean(error_mm**2)):.3f} mm, "
                  f"{np.isnan(points).any(axis=-1).mean():.1%} not triangulated)")
        seconds = median_time(partial(camera.triangulate_with_covariance, measured), repeats)
        print(f"triangulate_with_covariance, 30% unseen: {1e3 * seconds:6.2f} ms")
    t = np.arange(FRAMES)[:, None, None] * 0.01
    trajectories = np.sin(t * np.arange(1, 4)) + np.zeros((FRAMES, MARKERS, 3))
    trajectories[rng.random((FRAMES, MARKERS)) < 0.1] = np.nan
    seconds = median_time(lambda: spline_fill(trajectories), repeats)
    print(f"\nspline_fill {FRAMES}x{MARKERS}x3, 10% gaps: {1e3 * seconds:6.2f} ms")


if __name__ == "__main__":
    main()
