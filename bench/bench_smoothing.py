"""Smoother benchmark: cost of each offline smoother against its forward filter, and memory.

Prints numbers (never asserts on them). Run: ``python bench/bench_smoothing.py [--quick]``.
For each method and smoother on seed-cube (T=201, M=8, C=5): the filter's wall time without a
smoother (the plain path), with one (the forward pass then also records its particle history),
the smoother's own wall time, the ratio smoother / plain filter (target <= 3 at M = N/10 FFBSi
trajectories), the history's memory, and the smoothed and filtered mean ERM. Medians over
repeats. The machine's load shows in the absolute times; the ratios are what to compare.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine import RunSpec, run
from engine.spec import method_fields

CASES: list[tuple[str, dict[str, Any]]] = [
    ("bootstrap", {"method": "bootstrap"}),
    ("bootstrap-cv", {"method": "bootstrap", "motion_model": "constant_velocity"}),
    ("rigid", {"method": "rigid"}),
    ("kf", {"method": "kf"}),
]
SMOOTHERS = {"kf": ["rts"]}


def _spec(particles: int, smoother: str, fields: dict[str, Any], preset: str) -> RunSpec:
    return RunSpec.model_validate(
        {
            "scene": {"preset": preset},
            # the Kalman filter takes no particle count
            "filter": method_fields({"particles": particles, "smoother": smoother, **fields}),
            "seed": 1,
            "cloud_particles": 0,
        }
    )


def _mean(values: list[float | None]) -> float:
    return statistics.mean(v for v in values if v is not None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="1000 particles, 1 repeat")
    parser.add_argument("--preset", default="seed-cube")
    args = parser.parse_args()
    counts = [1000] if args.quick else [1000, 5000]
    repeats = 1 if args.quick else 3
    print(f"offline smoothers on {args.preset} (T=201, M=8), FFBSi with S = N/10 trajectories")
    print(
        f"{'method':>13} {'smoother':>9} {'N':>6} {'filter s':>9} {'fwd+rec s':>9} "
        f"{'smooth s':>9} {'ratio':>6} {'history MB':>10} {'exact':>6} {'ERM mm':>7} "
        f"{'sm. ERM':>7}"
    )
    for label, fields in CASES:  # load (or compile) every kernel before timing
        for smoother in ["none", *SMOOTHERS.get(label, ["ffbsi", "fixed_lag"])]:
            run(_spec(100, smoother, fields, args.preset))
    for n in counts:
        for label, fields in CASES:
            plain = [run(_spec(n, "none", fields, args.preset)).summary for _ in range(repeats)]
            filter_s = statistics.median(s["filter_runtime_s"] for s in plain)
            for smoother in SMOOTHERS.get(label, ["ffbsi", "fixed_lag"]):
                summaries = [
                    run(_spec(n, smoother, fields, args.preset)).summary for _ in range(repeats)
                ]
                forward_s = statistics.median(s["filter_runtime_s"] for s in summaries)
                smooth_s = statistics.median(s["smoother_runtime_s"] for s in summaries)
                info = summaries[-1]["smoother_info"]
                exact = info.get("exact_draw_fraction")
                rows = summaries[-1]["markers"]
                erm = _mean([m["mean_error_mm"] for m in rows])
                smoothed_erm = _mean([m["smoothed"]["mean_error_mm"] for m in rows])
                print(
                    f"{label:>13} {smoother:>9} {n:>6} {filter_s:>9.3f} {forward_s:>9.3f} "
                    f"{smooth_s:>9.3f} {smooth_s / filter_s:>6.2f} "
                    f"{info['memory_bytes'] / 1e6:>10.1f} "
                    f"{'-' if exact is None else f'{exact:.3f}':>6} "
                    f"{erm:>7.1f} {smoothed_erm:>7.1f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
