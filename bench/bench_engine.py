"""Engine benchmark: wall time, peak memory and throughput of the bootstrap filter on seed-cube.

Prints numbers (never asserts on them). Run: ``python bench/bench_engine.py [--quick]``.
Throughput counts particle x marker x camera x frame likelihood terms per second. The scaling
section times the filter at doubled particles, markers, cameras and frames: a ratio near 2
means linear. The filter times are of a warm process (kernels compiled and loaded); the last
section times a new process, with numba's cache of compiled kernels and without it.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import tracemalloc
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine import RunSpec, run
from engine.presets import ring_cameras

THESIS_MATLAB_S = {100: 20.74, 500: 22.85, 1000: 25.50, 5000: 44.62, 10000: 71.26, 50000: 278.51}


def _spec(particles: int, **scene: Any) -> RunSpec:
    return RunSpec.model_validate(
        {"scene": {"preset": "seed-cube", **scene}, "filter": {"particles": particles}, "seed": 1}
    )


def time_filter(spec: RunSpec, repeats: int) -> tuple[float, dict[str, Any]]:
    """Median filter wall time over repeats, and the last summary."""
    times, summary = [], {}
    for _ in range(repeats):
        summary = run(spec).summary
        times.append(summary["filter_runtime_s"])
    return statistics.median(times), summary


def peak_memory_mb(spec: RunSpec) -> float:
    """Peak traced allocation of one run (numpy reports its buffers to tracemalloc)."""
    tracemalloc.start()
    run(spec)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer repeats, no 50000")
    args = parser.parse_args()
    counts = [100, 5000] if args.quick else [100, 1000, 5000, 10000, 50000]
    print("bootstrap SIR, multinomial resampling, seed-cube (T=201, M=8, C=5)")
    print(
        f"{'particles':>9} {'filter s':>9} {'MATLAB s':>9} {'speed-up':>9} "
        f"{'peak MB':>8} {'updates/s':>10} {'mean ERM mm':>11}"
    )
    for n in counts:
        spec = _spec(n)
        repeats = 5 if n <= 5000 else 3 if n <= 10000 else 1
        run(_spec(min(n, 1000)))  # warm caches
        seconds, summary = time_filter(spec, repeats)
        updates = n * 8 * 5 * 201 / seconds
        erm = statistics.mean(m["mean_error_mm"] for m in summary["markers"])
        matlab = THESIS_MATLAB_S.get(n, math.nan)
        print(
            f"{n:>9} {seconds:>9.3f} {matlab:>9.2f} {matlab / seconds:>9.0f} "
            f"{peak_memory_mb(spec):>8.1f} {updates:>10.3g} {erm:>11.1f}"
        )

    print("\nscaling at 5000 particles (time ratio for a doubled axis; 2.0 = linear)")
    base_s, _ = time_filter(_spec(5000), 3)
    cube = ring_cameras(5)
    doubled: dict[str, RunSpec] = {
        "particles x2": _spec(10000),
        "markers x2": _spec(
            5000,
            body={
                "kind": "markers",
                "offsets_m": [
                    [1.05 * math.cos(a), 1.05 * math.sin(a)]
                    for a in [2 * math.pi * j / 16 for j in range(16)]
                ],
            },
        ),
        "cameras x2": _spec(5000, cameras=ring_cameras(10)),
        "frames x2": _spec(5000, frames=402, frame_period_s=1 / 400),
    }
    assert len(cube) == 5
    for label, spec in doubled.items():
        seconds, _ = time_filter(spec, 3)
        print(f"{label:>14}: {seconds:.3f} s vs {base_s:.3f} s -> ratio {seconds / base_s:.2f}")
    new_process_section()


NEW_PROCESS = """
import time
started = time.perf_counter()
from engine import RunSpec, run
imported = time.perf_counter()
summary = run(RunSpec.model_validate(
    {"scene": {"preset": "seed-cube"}, "filter": {"particles": 5000}, "seed": 1})).summary
print(imported - started, summary["filter_runtime_s"], time.perf_counter() - started)
"""


def time_new_process(cache_dir: str | None) -> list[float]:
    """Import, filter and total seconds of one 5000-particle run in a fresh interpreter."""
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir  # an empty cache: every kernel compiles
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(
        [sys.executable, "-c", NEW_PROCESS], env=env, cwd=root, check=True,
        capture_output=True, text=True,
    ).stdout
    return [float(v) for v in out.split()]


def new_process_section() -> None:
    print("\na new process, 5000 particles (import s, filter s, total s)")
    time_new_process(None)  # make sure the cache beside the sources is filled
    cached = [time_new_process(None) for _ in range(3)]
    with tempfile.TemporaryDirectory() as empty:
        compiling = time_new_process(empty)
    best_cached = min(cached, key=lambda r: r[2])
    for label, row in [("cached kernels", best_cached), ("compiling", compiling)]:
        print(f"{label:>14}: import {row[0]:.2f} s, filter {row[1]:.2f} s, total {row[2]:.2f} s")


if __name__ == "__main__":
    main()
