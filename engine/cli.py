"""Command line: ``python -m engine run|study ...``.

Prints tables on stdout, a progress bar on stderr; ``--json PATH`` writes the full result with
the field names the API serves. Invalid input exits with status 2 and a message naming the
field, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from pydantic import ValidationError
from tqdm import tqdm

from engine.consistency import inconsistency_message
from engine.errors import SpecError
from engine.filters import FILTERS
from engine.presets import PRESETS
from engine.resampling import RESAMPLERS
from engine.run import run
from engine.spec import RunSpec
from engine.studies import STUDIES, run_study
from engine.ungm import add_ungm_parser

_PI_FRACTION = re.compile(r"^\s*(?:(\d*\.?\d+)\s*\*?\s*)?pi\s*(?:/\s*(\d*\.?\d+))?\s*$")


def angle(text: str) -> float:
    """An angle in radians: a number, or 'pi/180', '2pi/3', 'pi'."""
    match = _PI_FRACTION.match(text.lower())
    if match:
        numerator = float(match.group(1) or 1.0)
        denominator = float(match.group(2) or 1.0)
        return numerator * math.pi / denominator
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected radians as a number or 'pi/N', got {text!r}"
        ) from None


@contextmanager
def progress_bar(
    description: str, enabled: bool, unit: str = "frame"
) -> Iterator[Callable[[int, int], None] | None]:
    """A tqdm bar on stderr fed by ``(done, total)`` callbacks."""
    if not enabled:
        yield None
        return
    bar = tqdm(desc=description, unit=unit, file=sys.stderr, leave=False)

    def update(done: int, total: int) -> None:
        if bar.total != total:
            bar.total = total
        bar.update(done - bar.n)  # tqdm throttles redraws (mininterval)

    try:
        yield update
    finally:
        bar.close()


def _spec_from_args(args: argparse.Namespace) -> RunSpec:
    if args.spec:
        data: dict[str, Any] = json.loads(Path(args.spec).read_text())
    else:
        data = {"scene": {"preset": args.preset}}
    scene = dict(data.get("scene", {}))
    filt = dict(data.get("filter", {}))
    for flag, target, key in [
        ("noise_std_rad", scene, "noise_std_rad"),
        ("frames", scene, "frames"),
        ("method", filt, "method"),
        ("resampling", filt, "resampling"),
        ("particles", filt, "particles"),
        ("process_noise_m", filt, "process_noise_m"),
        ("motion_model", filt, "motion_model"),
        ("smoother", filt, "smoother"),
        ("smoother_trajectories", filt, "smoother_trajectories"),
        ("lag_frames", filt, "smoother_lag_frames"),
    ]:
        value = getattr(args, flag, None)
        if value is not None:
            target[key] = value
    data = {**data, "scene": scene, "filter": filt}
    if args.seed is not None:
        data["seed"] = args.seed
    return RunSpec.model_validate(data)


def _format(value: Any, digits: int = 1) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def print_table(rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str, int]]) -> None:
    """Rows as an aligned text table; columns are (key, header, decimals)."""
    cells = [[h for _, h, _ in columns]]
    cells += [[_format(r.get(k), d) for k, _, d in columns] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(columns))]
    for row in cells:
        print("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)))


def _print_run(summary: dict[str, Any]) -> None:
    print(
        f"{summary['method']} ({summary['resampling']}), {summary['particles']} particles, "
        f"{summary['frames']} frames, {summary['marker_count']} markers, "
        f"{summary['camera_count']} cameras, seed {summary['seed']}"
    )
    radius = summary["radii_mm"][0]
    p_key = f"p_within_{radius:g}mm"
    smoothed_p_key = f"smoothed_{p_key}"
    rows = [
        {
            **m,
            p_key: None if m[p_key] is None else 100 * m[p_key],
            smoothed_p_key: None if m.get(smoothed_p_key) is None else 100 * m[smoothed_p_key],
        }
        for m in summary["markers"]
    ]
    columns = [
        ("marker", "marker", 0),
        ("mean_error_mm", "ERM mm", 1),
        ("std_error_mm", "std mm", 1),
        ("max_error_mm", "max mm", 1),
        (p_key, f"P(<={radius:g}mm) %", 1),
    ]
    if summary.get("smoother", "none") != "none":
        columns += [
            ("smoothed_mean_error_mm", "smoothed ERM mm", 1),
            ("smoothed_max_error_mm", "smoothed max mm", 1),
            (smoothed_p_key, f"smoothed P(<={radius:g}mm) %", 1),
        ]
    if summary.get("has_truth"):
        columns += [("rmse_mm", "RMSE mm", 1), ("pcrb_rmse_mm", "PCRB mm", 1)]
    print_table(rows, [*columns, ("max_occluded_cameras", "max occluded", 0)])
    violations = summary["hypothesis_violations"]
    if summary["hypothesis_holds"]:
        print("hypothesis (every marker seen by >= 2 cameras in every frame): holds")
    else:
        shown = ", ".join(map(str, violations[:20])) + (" ..." if len(violations) > 20 else "")
        print(f"hypothesis (>= 2 cameras): BROKEN in {len(violations)} frames: {shown}")
    if summary["degenerate_frames"]:
        print(
            f"degenerate updates (likelihood underflow) in {len(summary['degenerate_frames'])} "
            "frames"
        )
    inconsistent = inconsistency_message(summary)
    if inconsistent is not None:
        print(inconsistent)
    smoother_s = summary.get("smoother_runtime_s")
    print(
        f"simulation {summary['simulation_runtime_s']:.3f} s, "
        f"filter {summary['filter_runtime_s']:.3f} s"
        + ("" if smoother_s is None else f", smoother ({summary['smoother']}) {smoother_s:.3f} s")
    )
    pcrb = summary.get("pcrb")
    if pcrb is not None:
        print(f"PCRB ({pcrb['motion_model']}): {pcrb['note']}")


def _cmd_run(args: argparse.Namespace) -> int:
    spec = _spec_from_args(args)
    with progress_bar("filtering", not args.quiet) as update:
        result = run(spec, progress=update)
    _print_run(result.summary)
    if args.json:
        Path(args.json).write_text(json.dumps(result.to_json(include_arrays=True)))
    return 0


def _print_compact_study(rows: list[dict[str, Any]], parameter: str) -> None:
    flat = [
        {
            **r,
            "min_p_percent": None
            if r["min_p_within_100mm"] is None
            else 100 * r["min_p_within_100mm"],
        }
        for r in rows
    ]
    print_table(
        flat,
        [
            (parameter, parameter, 0),
            ("average_mean_error_mm", "mean ERM mm", 1),
            ("worst_mean_error_mm", "worst ERM mm", 1),
            ("max_error_mm", "max error mm", 1),
            ("min_p_percent", "min P(<=100mm) %", 1),
            ("max_rmse_pcrb_ratio", "RMSE/PCRB", 2),
            ("filter_runtime_s", "filter s", 3),
        ],
    )
    if not any("worst_smoothed_mean_error_mm" in r for r in rows):
        return
    print()
    smoothed = [
        {
            **r,
            "min_p_percent": None
            if r.get("min_smoothed_p_within_100mm") is None
            else 100 * r["min_smoothed_p_within_100mm"],
        }
        for r in rows
    ]
    print_table(
        smoothed,
        [
            (parameter, parameter, 0),
            ("smoother", "smoother", 0),
            ("average_smoothed_mean_error_mm", "smoothed mean ERM mm", 1),
            ("worst_smoothed_mean_error_mm", "smoothed worst ERM mm", 1),
            ("smoothed_max_error_mm", "smoothed max mm", 1),
            ("min_p_percent", "smoothed min P(<=100mm) %", 1),
            ("max_smoothed_rmse_pcrb_ratio", "RMSE/PCRB (smoothing)", 2),
            ("smoother_runtime_s", "smoother s", 3),
        ],
    )


def _print_study(rows: list[dict[str, Any]], parameter: str) -> None:
    markers = len(rows[0]["markers"])
    flat = []
    for row in rows:
        entry = {parameter: row[parameter], "runtime": row["filter_runtime_s"]}
        for m in row["markers"]:
            entry[f"erm{m['marker']}"] = m["mean_error_mm"]
            p = m["p_within_100mm"]
            entry[f"p{m['marker']}"] = None if p is None else 100 * p
        flat.append(entry)
    columns = [(parameter, parameter, 0)]
    columns += [(f"erm{i}", f"ERM{i} mm", 1) for i in range(1, markers + 1)]
    print_table(flat, [*columns, ("runtime", "filter s", 3)])
    print()
    columns = [(parameter, parameter, 0)]
    columns += [(f"p{i}", f"P{i}(<=100mm) %", 1) for i in range(1, markers + 1)]
    print_table(flat, columns)


def _cmd_study(args: argparse.Namespace) -> int:
    study = STUDIES[args.name]
    repeats = study.default_repeats if args.repeats is None else args.repeats
    print(
        f"study {study.name}: {study.description}; {repeats} repeat(s), {args.particles} particles"
    )
    with progress_bar("runs", not args.quiet, unit="run") as update:
        rows = run_study(
            study,
            repeats=repeats,
            particles=args.particles,
            seed=args.seed or 0,
            progress=update,
        )
    _print_study(rows, study.parameter)
    print()
    _print_compact_study(rows, study.parameter)
    if args.json:
        Path(args.json).write_text(json.dumps({"study": study.name, "rows": rows}, indent=1))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argparse tree of ``python -m engine``."""
    parser = argparse.ArgumentParser(prog="python -m engine", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    run_p = sub.add_parser("run", help="simulate a scene and run one filter")
    source = run_p.add_mutually_exclusive_group()
    source.add_argument("--preset", default="seed-cube", choices=sorted(PRESETS))
    source.add_argument("--spec", metavar="FILE.json", help="a full run spec {scene, filter, seed}")
    run_p.add_argument("--method", choices=sorted(FILTERS))
    run_p.add_argument("--resampling", choices=sorted(RESAMPLERS))
    run_p.add_argument("--particles", type=int)
    run_p.add_argument("--noise-std-rad", type=angle, help="bearing noise, e.g. 0.01 or pi/180")
    run_p.add_argument("--process-noise-m", type=float)
    run_p.add_argument("--motion-model")
    run_p.add_argument("--frames", type=int)
    run_p.add_argument(
        "--smoother", choices=["none", "ffbsi", "fixed_lag", "rts"],
        help="offline smoother after the filter (ffbsi/fixed_lag: particle methods; rts: "
        "Kalman family)",
    )
    run_p.add_argument("--smoother-trajectories", type=int, help="FFBSi backward trajectories")
    run_p.add_argument("--lag-frames", type=int, help="fixed-lag smoother lag L in frames")
    run_p.add_argument("--seed", type=int)
    run_p.add_argument("--json", metavar="PATH", help="write the full result as JSON")
    run_p.add_argument("--quiet", action="store_true", help="no progress bar")
    run_p.set_defaults(handler=_cmd_run)

    study_p = sub.add_parser("study", help="run one of the thesis' studies")
    study_p.add_argument("name", choices=sorted(STUDIES))
    study_p.add_argument("--repeats", type=int, help="default: 1 (beyond: 5)")
    study_p.add_argument("--particles", type=int, default=5000)
    study_p.add_argument("--seed", type=int, default=0)
    study_p.add_argument("--json", metavar="PATH")
    study_p.add_argument("--quiet", action="store_true")
    study_p.set_defaults(handler=_cmd_study)

    add_ungm_parser(sub)
    return parser


def describe_validation_error(error: ValidationError) -> str:
    """One line per invalid field: 'scene.noise_std_rad: Input should be greater than 0'."""
    lines = []
    for item in error.errors():
        path = ".".join(str(p) for p in item["loc"])
        lines.append(f"{path or 'spec'}: {item['msg']}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        status: int = args.handler(args)
    except ValidationError as error:
        print(f"invalid spec:\n{describe_validation_error(error)}", file=sys.stderr)
        return 2
    except SpecError as error:
        print(f"invalid spec: {error}", file=sys.stderr)
        return 2
    except (OSError, json.JSONDecodeError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return status
