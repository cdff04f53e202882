"""The command-line side of the repair: ``python -m engine repair IN --out OUT [--method M]
[--clusters auto|none|A,B,C;D,E,F] [--max-fill-std-mm 10] [--json PATH]`` and ``python -m
engine study gapfill --recording PATH [--gap-s 0.1 0.25 0.5 1 2] [--repeats R] [--seed S]
[--methods ...] [--clusters ...] [--json PATH]``.

Files are read with ``engine.formats.read_markers`` (C3D, TRC, long CSV) and the repair written
with ``write_markers`` (filled samples marked, their posterior std where the method gives one).
Every bad input raises ``engine.cli.CliError`` (one line, exit status 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from engine.formats import FORMATS, FormatError, MarkerRecording, read_markers, write_markers
from engine.repair import REPAIR_METHODS, RepairOptions, RepairResult
from engine.repair.clusters import Cluster, cluster_rigidity, detect_clusters

GAPFILL_STUDY = "gapfill"


def _cli_error(message: str) -> Exception:
    from engine.cli import CliError  # engine.cli imports this module

    return CliError(message)


def load_recording(flag: str, path: str) -> MarkerRecording:
    """``read_markers(path)``; a missing or unreadable file is a CliError naming ``flag``."""
    if not Path(path).is_file():
        raise _cli_error(f"{flag} {path}: no such file")
    try:
        return read_markers(path)
    except (FormatError, ValueError) as error:
        raise _cli_error(f"{flag} {path}: {error}") from None


def parse_clusters(text: str, recording: MarkerRecording) -> tuple[list[list[int]], list[Cluster]]:
    """``--clusters``: 'auto' (``detect_clusters``), 'none', or labels 'A,B,C;D,E,F'. Returns
    the clusters as marker indices ([] for 'none') and their rigidity."""
    value = text.strip()
    if value.lower() == "none":
        return [], []
    if value.lower() == "auto":
        found = detect_clusters(recording.positions_m)
        return [list(c.markers) for c in found], found
    index = {label: i for i, label in enumerate(recording.labels)}
    clusters = []
    for part in value.split(";"):
        names = [n.strip() for n in part.split(",") if n.strip()]
        unknown = [n for n in names if n not in index]
        if unknown:
            raise _cli_error(f"argument --clusters: unknown marker {unknown[0]!r}")
        if len(names) < 2:
            raise _cli_error(f"argument --clusters: a cluster needs 2 or more markers: {part!r}")
        clusters.append([index[n] for n in names])
    return clusters, cluster_rigidity(recording.positions_m, clusters)


def positive_mm(text: str) -> float:
    """argparse type: a finite length > 0 in millimetres."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected millimetres as a number, got {text!r}"
        ) from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def positive_seconds(text: str) -> float:
    """argparse type: a gap length in seconds, finite and > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds as a number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def _cluster_lines(labels: Sequence[str], clusters: list[Cluster]) -> list[str]:
    return [
        f"  {'+'.join(labels[i] for i in c.markers)}: distance spread max "
        f"{c.max_spread_m * 1000:.1f} mm (robust), std max {c.max_distance_std_m * 1000:.1f} mm"
        for c in clusters
    ]


def repaired_recording(recording: MarkerRecording, result: RepairResult) -> MarkerRecording:
    """The recording with the repair's positions, ``filled`` mask and, where the method gives
    one, the posterior std of the filled samples (NaN elsewhere)."""
    std = np.where(result.filled, result.std_m, np.nan)
    return dataclasses.replace(
        recording,
        positions_m=result.positions_m,
        filled=result.filled.copy(),
        std_m=std if np.isfinite(std).any() else None,
    )


def repair_summary(
    recording: MarkerRecording, result: RepairResult, clusters: list[Cluster]
) -> dict[str, Any]:
    """Per-marker counts (missing before, filled, still missing by cause), the model that
    filled each marker, the median posterior std of its filled samples (mm) and the clusters."""
    counts = result.counts()
    missing = recording.missing.sum(axis=0)
    markers = []
    for i, label in enumerate(recording.labels):
        std = result.std_m[result.filled[:, i], i]
        std = std[np.isfinite(std)]
        markers.append(
            {
                "label": label,
                "missing": int(missing[i]),
                **{key: values[i] for key, values in counts.items()},
                "model": result.models[i] if result.models else result.method,
                "median_std_mm": float(np.median(std) * 1000) if std.size else None,
            }
        )
    return {
        "method": result.method,
        "frames": recording.frames,
        "rate_hz": recording.rate_hz,
        "markers": markers,
        "clusters": [
            {
                "labels": [recording.labels[i] for i in c.markers],
                "max_spread_mm": c.max_spread_m * 1000,
                "mean_spread_mm": c.mean_spread_m * 1000,
                "max_distance_std_mm": c.max_distance_std_m * 1000,
            }
            for c in clusters
        ],
    }


def repair_command(args: argparse.Namespace) -> int:
    """``python -m engine repair`` (module docstring): repair, write, print the counts."""
    from engine.cli import check_writable, print_table, write_json

    check_writable("--out", args.out)
    check_writable("--json", args.json)
    if Path(args.out).suffix.lower().lstrip(".") not in FORMATS:
        raise _cli_error(f"--out {args.out}: the suffix must be one of .{', .'.join(FORMATS)}")
    recording = load_recording("IN", args.input)
    clusters, report = parse_clusters(args.clusters, recording)
    options = RepairOptions(max_fill_std_m=args.max_fill_std_mm / 1000.0)
    start = time.perf_counter()
    result = REPAIR_METHODS[args.method].repair(
        recording.positions_m, recording.rate_hz, clusters, options
    )
    elapsed = time.perf_counter() - start
    summary = repair_summary(recording, result, report)
    print(
        f"repair {args.input}: {recording.markers} markers, {recording.frames} frames at "
        f"{recording.rate_hz:g} Hz, {int(recording.missing.sum())} samples missing; method "
        f"{args.method}, {elapsed:.2f} s"
    )
    if report:
        print(f"clusters ({args.clusters}):")
        for line in _cluster_lines(recording.labels, report):
            print(line)
    rows = [m for m in summary["markers"] if m["missing"]]
    print_table(
        rows,
        [
            ("label", "marker", 0),
            ("missing", "missing", 0),
            ("filled", "filled", 0),
            ("out_of_volume", "out of volume", 0),
            ("too_uncertain", "too uncertain", 0),
            ("not_fillable", "not fillable", 0),
            ("never_seen", "never seen", 0),
            ("model", "model", 0),
            ("median_std_mm", "median std mm", 2),
        ],
    )
    totals = {key: sum(m[key] for m in summary["markers"]) for key in result.counts()}
    print(
        f"filled {totals['filled']}, still missing: "
        + ", ".join(f"{key.replace('_', ' ')} {totals[key]}" for key in totals if key != "filled")
    )
    try:
        write_markers(repaired_recording(recording, result), args.out)
    except (OSError, ValueError) as error:
        raise _cli_error(f"--out {args.out}: cannot write the file: {error}") from None
    print(f"wrote {args.out}")
    if args.json:
        write_json("--json", args.json, summary, indent=1)
    return 0


def gapfill_command(args: argparse.Namespace) -> int:
    """``python -m engine study gapfill`` (module docstring): the table of ``engine.gapfill``."""
    from engine.cli import check_writable, print_table, write_json
    from engine.gapfill import DEFAULT_GAP_S, DEFAULT_REPEATS, gapfill_study

    if not args.recording:
        raise _cli_error("study gapfill: --recording PATH is required")
    check_writable("--json", args.json)
    recording = load_recording("--recording", args.recording)
    clusters, report = parse_clusters(args.clusters, recording)
    gap_s = args.gap_s or list(DEFAULT_GAP_S)
    repeats = DEFAULT_REPEATS if args.repeats is None else args.repeats
    methods = args.methods or list(REPAIR_METHODS)
    print(
        f"study gapfill: {args.recording}, {repeats} gaps per length, seed {args.seed}, "
        f"methods {', '.join(methods)}"
    )
    if report:
        print(f"clusters ({args.clusters}):")
        for line in _cluster_lines(recording.labels, report):
            print(line)
    rows = gapfill_study(
        recording.positions_m,
        recording.rate_hz,
        gap_s,
        repeats,
        args.seed,
        methods,
        clusters,
    )
    print_table(
        rows,
        [
            ("gap_s", "gap s", 2),
            ("method", "method", 0),
            ("group", "markers", 0),
            ("gaps", "gaps", 0),
            ("mean_mm", "mean mm", 2),
            ("p90_mm", "p90 mm", 2),
            ("coverage_95", "95% cover", 3),
            ("median_std_mm", "median std mm", 2),
            ("rms_error_mm", "RMS mm", 2),
            ("sharpness", "std/RMS", 2),
        ],
    )
    if args.json:
        payload = {
            "study": "gapfill",
            "recording": args.recording,
            "seed": args.seed,
            "repeats": repeats,
            "rows": rows,
        }
        write_json("--json", args.json, json.loads(json.dumps(payload)), indent=1)
    return 0
