"""Rigid-filter robustness benchmark: wall time of the self-tuning settings against the fixed
rigid filter (issue 15's target: <= 1.5x), and their worst-marker ERM.

Prints numbers (never asserts on them). Run: ``python bench/bench_robustness.py [--quick]``.
Cases on seed-cube (truth known: the layout is given) and on a bearings-only recording of it
(no truth: 'auto' learns the layout, by a batch Procrustes pass before the particles): fixed
noise (the old filter), the adaptive noise, the adaptive noise with the learned layout. Medians
over repeats; the machine's load shows in the absolute times, the ratios are what to compare.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine import RunSpec, run
from engine.robustness import bearings_only_scene, worst_erm_mm

CASES: list[tuple[str, dict[str, Any]]] = [
    ("fixed", {"rigid_noise": "fixed", "rigid_layout": "fixed"}),
    ("adaptive", {"rigid_noise": "adaptive", "rigid_layout": "fixed"}),
    ("adaptive + learned layout", {"rigid_noise": "adaptive", "rigid_layout": "learned"}),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="1000 particles, 2 repeats")
    args = parser.parse_args()
    particles, repeats = (1000, 2) if args.quick else (5000, 5)
    base = RunSpec.model_validate({"scene": {"preset": "seed-cube"}, "seed": 1})
    first = run(base)
    truth = first.arrays["truth_m"]
    scene = base.scene.model_dump(mode="json")
    recording = bearings_only_scene(scene, first.arrays["bearings_rad"])
    print(f"seed-cube, {particles} particles, median of {repeats}")
    print("case | scene | filter s | x fixed (median of per-repeat ratios) | worst ERM mm")
    for label, sc in (("truth", scene), ("bearings-only", recording)):
        times: dict[str, list[float]] = {name: [] for name, _ in CASES}
        erms: dict[str, list[float]] = {name: [] for name, _ in CASES}
        for r in range(repeats):  # the cases interleaved, so that load drifts hit them alike
            for name, fields in CASES:
                spec = RunSpec.model_validate(
                    {
                        "scene": sc,
                        "filter": {"method": "rigid", "particles": particles, **fields},
                        "seed": r,
                        "cloud_particles": 0,
                    }
                )
                result = run(spec)
                times[name].append(result.summary["filter_runtime_s"])
                erms[name].append(worst_erm_mm(result.arrays["estimates_m"], truth))
        reference = times[CASES[0][0]]
        for name, _ in CASES:
            ratio = statistics.median(t / f for t, f in zip(times[name], reference, strict=True))
            print(
                f"{name} | {label} | {statistics.median(times[name]):.3f} | {ratio:.2f} | "
                f"{np.mean(erms[name]):.1f}"
            )


if __name__ == "__main__":
    main()
