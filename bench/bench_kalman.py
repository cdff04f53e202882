"""Kalman-family and grid benchmark: per-frame cost on seed-cube, grid filter on the UNGM.

Prints numbers (never asserts on them). Run: ``python bench/bench_kalman.py [--quick]``.
Wall and CPU (process) time are both printed: on a shared machine the CPU time is the steadier.

- Filter alone: the filter function on seed-cube's simulated capture (201 frames, 8 markers,
  5 cameras) without observers, median over repeats, in ms per frame for all 8 markers.
- End to end: ``engine.run`` with the posterior-mass metric and cloud snapshots fed by
  ``gaussian_samples`` (1000) posterior draws per marker and frame; ``filter_runtime_s`` / T.
- Grid: the point-mass filter on one classic UNGM run, 2000 cells, 100 steps (target <= 1 s),
  and at 1000 / 4000 cells for the O(G x active cells) scaling; then the full UNGM experiment.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine import RunSpec, run
from engine.filters import FILTERS, FilterHooks, TrackingProblem
from engine.filters.grid import grid_filter
from engine.measurement import simulate_capture
from engine.run import random_streams
from engine.scene import build_scene
from engine.spec import FilterSpec, SceneSpec
from engine.ungm import UNGM_PARAMS, run_ungm, simulate_ungm, ungm_model

METHODS = ("kf", "ekf", "iekf", "ukf")


def seed_cube_problem() -> TrackingProblem:
    """seed-cube's capture with seed 1, prior at the true frame-0 positions."""
    scene = build_scene(SceneSpec.model_validate({"preset": "seed-cube"}))
    capture = simulate_capture(scene, random_streams(1)[0])
    assert scene.truth_m is not None
    return TrackingProblem(scene.sensor, capture.measured, scene.truth_m[0], scene.frame_period_s)


def bench_filters(repeats: int) -> None:
    problem = seed_cube_problem()
    frames = problem.shape[0]
    print(f"seed-cube, {frames} frames, 8 markers, 5 cameras; median of {repeats}")
    print(f"{'method':<8} {'filter ms/frame':>16} {'(CPU)':>8} {'run ms/frame':>14} {'ERM mm':>8}")
    for method in METHODS:
        spec = FilterSpec(method=method)
        alone, cpu = [], []
        for _ in range(repeats):
            started, started_cpu = time.perf_counter(), time.process_time()
            FILTERS[method](problem, spec, np.random.default_rng(0), FilterHooks())
            alone.append(time.perf_counter() - started)
            cpu.append(time.process_time() - started_cpu)
        runs = [run(RunSpec.model_validate({"scene": {"preset": "seed-cube"},
                                            "filter": {"method": method}, "seed": 1}))
                for _ in range(repeats)]
        end_to_end = statistics.median(r.summary["filter_runtime_s"] for r in runs)
        erm = np.mean([m["mean_error_mm"] for m in runs[-1].summary["markers"]])
        print(f"{method:<8} {1000 * statistics.median(alone) / frames:16.3f} "
              f"{1000 * statistics.median(cpu) / frames:8.3f} "
              f"{1000 * end_to_end / frames:14.3f} {erm:8.1f}")


def bench_grid(repeats: int) -> None:
    model = ungm_model(UNGM_PARAMS["classic"])
    _, observations = simulate_ungm(model, 100, random_streams(0)[0])
    print("\ngrid filter, classic UNGM, one run of 100 steps")
    print(f"{'cells':>6} {'seconds':>9} {'CPU s':>7}")
    for points in (1000, 2000, 4000):
        times, cpu = [], []
        for _ in range(repeats):
            started, started_cpu = time.perf_counter(), time.process_time()
            grid_filter(model, observations[None], points=points)
            times.append(time.perf_counter() - started)
            cpu.append(time.process_time() - started_cpu)
        print(f"{points:6d} {statistics.median(times):9.3f} {statistics.median(cpu):7.3f}")


def bench_ungm(repeats: int) -> None:
    for params in ("classic", "thesis"):
        started = time.perf_counter()
        result = run_ungm(params, repeats=repeats)
        total = time.perf_counter() - started
        times = ", ".join(f"{row['method']} {row['runtime_s']:.2f} s" for row in result.table)
        print(f"\nUNGM {params}, {repeats} repeats: {total:.1f} s ({times})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    args = parser.parse_args()
    repeats = 1 if args.quick else 5
    bench_filters(repeats)
    bench_grid(repeats)
    bench_ungm(10 if args.quick else 100)


if __name__ == "__main__":
    main()
