"""Gap-repair benchmark on the real captures of ../shared/realdata (issue #14's targets).

Prints numbers (never asserts on them). Run: ``python bench/bench_repair.py [--seed S]
[--repeats R] [--json PATH]``; ``--figure PATH.png`` only draws one BTS marker's repair (the
README's figure).

- Qualisys.c3d (55 markers, 200 Hz, no gap): artificial 0.5 s and 1.0 s gaps, every method,
  mean / p90 error (mm) beside the reference prototype's, the smoother's 95 % coverage and
  sharpness (median std / RMS error);
- Eb015pi.c3d (26 markers in 3- and 4-marker clusters, 50 Hz): 1.0 s gaps, by cluster size;
- BTS.c3d (22 markers, 100 Hz, 51.6 % missing): the real repair end to end, samples filled and
  still missing by cause;
- wall and CPU time of the ``smoother`` repair of each file, clusters auto (median of 3; on a
  shared machine the CPU time is the one to compare).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.formats import read_markers
from engine.gapfill import gapfill_study
from engine.repair import REPAIR_METHODS, RepairOptions
from engine.repair.clusters import detect_clusters

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
# the reference prototype (mean / p90 mm)
PROTOTYPE = {
    ("Qualisys", 0.5): {
        "spline": (37.1, 77.5),
        "rigid": (7.94, 15.2),
        "pca": (4.56, 7.76),
        "smoother": (4.53, 7.59),
    },
    ("Qualisys", 1.0): {
        "spline": (137.5, 282.0),
        "rigid": (10.5, 23.0),
        "pca": (6.34, 9.87),
        "smoother": (6.26, 9.92),
    },
    ("Eb015pi", 1.0): {"rigid": (4.0, 10.8), "pca": (4.02, 6.45)},
}


def _fmt(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def study(name: str, gap_s: tuple[float, ...], repeats: int, seed: int) -> list[dict[str, Any]]:
    recording = read_markers(REALDATA / f"{name}.c3d")
    clusters = [list(c.markers) for c in detect_clusters(recording.positions_m)]
    rows = gapfill_study(
        recording.positions_m, recording.rate_hz, gap_s, repeats, seed, clusters=clusters
    )
    print(f"\n{name}.c3d: {repeats} gaps per length, seed {seed}, {len(clusters)} clusters (auto)")
    print(
        f"{'gap s':>5} {'method':>9} {'markers':>13} {'mean mm':>8} {'p90 mm':>8} "
        f"{'prototype':>14} {'cover95':>7} {'std mm':>7} {'RMS mm':>7} {'std/RMS':>7}"
    )
    for row in rows:
        ref = PROTOTYPE.get((name, row["gap_s"]), {}).get(row["method"])
        ref_text = f"{ref[0]:.2f} / {ref[1]:.1f}" if ref and row["group"] == "all" else ""
        print(
            f"{row['gap_s']:5.2f} {row['method']:>9} {row['group']:>13} "
            f"{_fmt(row['mean_mm']):>8} {_fmt(row['p90_mm']):>8} {ref_text:>14} "
            f"{_fmt(row['coverage_95'], 3):>7} {_fmt(row['median_std_mm']):>7} "
            f"{_fmt(row['rms_error_mm']):>7} {_fmt(row['sharpness']):>7}"
        )
    return rows


def repair_timing(name: str, runs: int = 3) -> dict[str, Any]:
    recording = read_markers(REALDATA / f"{name}.c3d")
    times, cpu = [], []
    result = None
    for _ in range(runs):
        start, start_cpu = time.perf_counter(), time.process_time()
        result = REPAIR_METHODS["smoother"].repair(
            recording.positions_m, recording.rate_hz, None, RepairOptions()
        )
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    assert result is not None
    counts = {k: int(v.sum()) for k, v in result.still_missing_by_cause.items()}
    out = {
        "file": name,
        "missing": int(recording.missing.sum()),
        "filled": int(result.filled.sum()),
        "still_missing": counts,
        "smoother_s": statistics.median(times),
        "smoother_cpu_s": statistics.median(cpu),
    }
    print(
        f"{name}.c3d smoother repair (clusters auto): {out['missing']} missing, "
        f"{out['filled']} filled, still missing {counts}, {out['smoother_s']:.2f} s wall, "
        f"{out['smoother_cpu_s']:.2f} s CPU"
    )
    return out


def repair_figure(path: str, name: str = "BTS") -> None:
    """One marker's smoother repair of a real capture: per axis, the measured samples, the
    filled segments with their 95 % band, and the samples left missing (shaded), drawn by
    ``figures.repair_figure`` (the figure a repair job serves); the marker is the one with the
    longest filled run after a measured sample, the window that run with margins."""
    import numpy as np

    from figures.repair_figure import repair_figure as draw_repair

    recording = read_markers(REALDATA / f"{name}.c3d")
    result = REPAIR_METHODS["smoother"].repair(
        recording.positions_m, recording.rate_hz, None, RepairOptions()
    )
    assert result.std_axes_m is not None
    # the marker with the longest filled run that follows a measured sample
    best, marker, span = 0, 0, (0, 1)
    for m in range(recording.markers):
        filled = np.concatenate(([False], result.filled[:, m], [False]))
        edges = np.flatnonzero(np.diff(filled.astype(int)))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            if b - a > best and a > 0 and not recording.missing[a - 1, m]:
                best, marker, span = b - a, m, (int(a), int(b))
    a, b = span
    lo, hi = max(0, a - best), min(recording.frames, b + best // 2)
    figure = draw_repair(
        recording.labels[marker],
        recording.rate_hz,
        result.positions_m[lo:hi, marker],
        result.std_axes_m[lo:hi, marker],
        result.filled[lo:hi, marker],
        start_frame=lo,
        title=f"{name}.c3d, smoother repair (grey: left missing, std > 10 mm or out of volume)",
    )
    figure.savefig(path, dpi=90)
    print(f"wrote {path} (marker {recording.labels[marker]}, filled frames {a}-{b - 1})")


def main() -> int:
    parser = argparse.ArgumentParser(prog="bench_repair")
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--json", metavar="PATH")
    parser.add_argument("--figure", metavar="PATH.png", help="only draw BTS's repair figure")
    args = parser.parse_args()
    if args.figure:
        repair_figure(args.figure)
        return 0
    if not REALDATA.is_dir():
        print(f"no real data at {REALDATA}", file=sys.stderr)
        return 2
    payload: dict[str, Any] = {"seed": args.seed, "repeats": args.repeats}
    payload["Qualisys"] = study("Qualisys", (0.5, 1.0), args.repeats, args.seed)
    payload["Eb015pi"] = study("Eb015pi", (1.0,), args.repeats, args.seed)
    print()
    payload["timing"] = [repair_timing(name) for name in ("Qualisys", "Eb015pi", "BTS")]
    if args.json:
        Path(args.json).write_text(json.dumps(payload, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
