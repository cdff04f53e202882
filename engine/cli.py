"""Command line: ``python -m engine run|study ...``.

Prints tables on stdout, a progress bar on stderr; ``--json PATH`` writes the full result with
the field names the API serves. Every error (a bad argument, an invalid spec, an unreadable
file) exits with status 2 and ONE line on stderr naming the argument (and the spec field) and
the rule, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn

from pydantic import ValidationError
from tqdm import tqdm

from engine.consistency import inconsistency_message
from engine.errors import SpecError
from engine.filters import FILTERS
from engine.methods import CAPABILITIES, DEGENERATE_MEANING
from engine.presets import PRESETS
from engine.repair import DEFAULT_METHOD, REPAIR_METHODS
from engine.repair.command import (
    GAPFILL_STUDY,
    gapfill_command,
    positive_mm,
    positive_seconds,
    repair_command,
)
from engine.resampling import RESAMPLERS
from engine.robustness import ROBUSTNESS_STUDY, robustness_command
from engine.run import check_runnable, run
from engine.spec import FilterSpec, RunSpec, method_fields, scene_dimension
from engine.studies import (
    PRESET_STUDIES,
    STUDIES,
    check_study,
    default_base,
    run_study,
    study_on_preset,
)
from engine.summary import MotionSelectionInfo, RunSummary
from engine.sweeps import apply_overrides
from engine.ungm import add_ungm_parser, int_at_least

_PI_FRACTION = re.compile(r"^\s*(?:(\d*\.?\d+)\s*\*?\s*)?pi\s*(?:/\s*(\d*\.?\d+))?\s*$")


class CliError(Exception):
    """A bad argument found after parsing: one line on stderr, exit status 2."""


class OneLineParser(argparse.ArgumentParser):
    """argparse reporting a bad argument as one line (``prog: error: argument --x: ...``, no
    usage block) with exit status 2; ``--help`` still prints the full usage."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {one_line(message)}\n")


def closed_pipe() -> int:
    """stdout was closed early (`| head`): stop quietly, as cat does (141 = 128 + SIGPIPE);
    stdout goes to /dev/null so that the interpreter's final flush cannot complain."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 141


def interrupted() -> int:
    """Ctrl-C: one line, the shell's 130 (128 + SIGINT)."""
    print("interrupted", file=sys.stderr)
    return 130


def one_line(text: str) -> str:
    """``text`` with its line breaks folded into '; ' (a message must fit on one line)."""
    return "; ".join(part.strip() for part in str(text).splitlines() if part.strip())


def angle(text: str) -> float:
    """An angle in radians: a number, or 'pi/180', '2pi/3', 'pi'; finite, N != 0."""
    match = _PI_FRACTION.match(text.lower())
    if match:
        numerator = float(match.group(1) or 1.0)
        denominator = float(match.group(2) or 1.0)
        if denominator == 0:
            raise argparse.ArgumentTypeError(
                f"expected radians as a number or 'pi/N' with N > 0, got {text!r} "
                "(division by zero)"
            )
        value = numerator * math.pi / denominator
    else:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected radians as a number or 'pi/N', got {text!r}"
            ) from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite angle in radians, got {text!r}")
    return value


@contextmanager
def progress_bar(
    description: str, enabled: bool, unit: str = "frame"
) -> Iterator[Callable[[int, int], None] | None]:
    """A tqdm bar on stderr fed by ``(done, total)`` callbacks; it appears at the first
    callback, so an error found before any progress leaves stderr to its one line."""
    if not enabled:
        yield None
        return
    bars: list[Any] = []

    def update(done: int, total: int) -> None:
        if not bars:
            bars.append(tqdm(desc=description, unit=unit, file=sys.stderr, leave=False))
        bar = bars[0]
        if bar.total != total:
            bar.total = total
        bar.update(done - bar.n)  # tqdm throttles redraws (mininterval)

    try:
        yield update
    finally:
        for bar in bars:
            bar.close()


RUN_FLAGS: list[tuple[str, str]] = [
    ("noise_std_rad", "scene.noise_std_rad"),
    ("frames", "scene.frames"),
    ("method", "filter.method"),
    ("resampling", "filter.resampling"),
    ("particles", "filter.particles"),
    ("process_noise_m", "filter.process_noise_m"),
    ("motion_model", "filter.motion_model"),
    ("motion_noise", "filter.motion_noise"),
    ("smoother", "filter.smoother"),
    ("smoother_trajectories", "filter.smoother_trajectories"),
    ("lag_frames", "filter.smoother_lag_frames"),
    ("seed", "seed"),
]
"""``run``'s flags (argparse dest) and the spec field each one sets."""
STUDY_FLAGS: list[tuple[str, str]] = [
    ("particles", "filter.particles"),
    ("seed", "seed"),
    ("repeats", "repeats"),
    ("preset", "scene.preset"),
]
UNGM_FLAGS: list[tuple[str, str]] = [
    ("ukf_alpha", "ukf_alpha"),
    ("ukf_beta", "ukf_beta"),
    ("ukf_kappa", "ukf_kappa"),
]
"""``ungm``'s UKF parameters obey the FilterSpec fields of the same names."""


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def _json_kind(value: Any) -> str:
    kinds = {dict: "an object", list: "an array", str: "a string", bool: "a boolean"}
    if value is None:
        return "null"
    return kinds.get(type(value), "a number")


def read_spec_file(path: str) -> dict[str, Any]:
    """The JSON object in ``path``; a CliError naming ``--spec`` when it cannot be read,
    is not UTF-8 JSON or is not an object."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise CliError(
            f"--spec {path}: not UTF-8 text ({error.reason} at byte {error.start})"
        ) from None
    except OSError as error:
        raise CliError(f"--spec {path}: cannot read the file: {error.strerror or error}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise CliError(
            f"--spec {path}: not valid JSON: {error.msg} at line {error.lineno} column "
            f"{error.colno}"
        ) from None
    except RecursionError:
        raise CliError(f"--spec {path}: not valid JSON: nested too deeply") from None
    if not isinstance(data, dict):
        raise CliError(
            f"--spec {path}: expected a JSON object {{scene, filter, seed, ...}}, got "
            f"{_json_kind(data)}"
        )
    return data


def _spec_from_args(args: argparse.Namespace) -> RunSpec:
    data = read_spec_file(args.spec) if args.spec else {"scene": {"preset": args.preset}}
    data = {**data}
    if args.method is not None and isinstance(data.get("filter"), dict):
        # --method replaces the spec file's method: the file's fields that method does not
        # take do not apply (a flag that sets one is still an error), in the scene's dimension.
        data["filter"] = method_fields({**data["filter"], "method": args.method},
                                       scene_dimension(data.get("scene")))
    overrides = {
        path: value
        for dest, path in RUN_FLAGS
        if (value := getattr(args, dest, None)) is not None
        and _objects_on_the_way(data, path)  # else left to the validation, which names it
    }
    return RunSpec.model_validate(apply_overrides(data, overrides))


def _objects_on_the_way(data: dict[str, Any], path: str) -> bool:
    """Whether every parent of the dotted ``path`` in ``data`` is an object or absent."""
    node: Any = data
    for key in path.split(".")[:-1]:
        node = node.get(key, {})
        if not isinstance(node, dict):
            return False
    return True


def check_writable(flag: str, path: str | None) -> None:
    """Before a run: a CliError naming ``flag`` when ``path`` cannot be written (its folder
    is missing, or it is a folder), so that a long run does not end in a failed write."""
    if path is None:
        return
    target = Path(path)
    if target.is_dir():
        raise CliError(f"{flag} {path}: is a directory, expected a file path")
    if not target.parent.is_dir():
        raise CliError(f"{flag} {path}: the directory {str(target.parent)!r} does not exist")
    writable = os.access(target, os.W_OK) if target.exists() else os.access(target.parent, os.W_OK)
    if not writable:
        raise CliError(f"{flag} {path}: not writable")


def write_json(flag: str, path: str, payload: Any, indent: int | None = None) -> None:
    """Write ``payload`` as JSON; a CliError naming ``flag`` when the write fails."""
    try:
        Path(path).write_text(json.dumps(payload, indent=indent))
    except OSError as error:
        raise CliError(f"{flag} {path}: cannot write the file: {error.strerror or error}") from None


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


KIND_TEXT = {"gaussian": "Kalman filter", "direct": "per-frame triangulation", "grid": "grid"}
"""How a run's header names a method that is not a particle filter (``engine.methods``)."""


def method_kind(method: str, dimension: int) -> str:
    """The method's kind in a scene of D = ``dimension`` (``engine.methods.CAPABILITIES``:
    the rigid filter in 3D is a Kalman filter, ``engine.filters.rigid3d``)."""
    return CAPABILITIES[method].kind_in(dimension)


def method_header(summary: RunSummary, dimension: int = 2) -> str:
    """'bootstrap (multinomial), 5000 particles'; in a 3D scene a method that is not a particle
    filter there by its kind instead: 'rigid (Kalman filter)', 'triangulate (per-frame
    triangulation)'. Planar runs keep the first form, whatever the method."""
    particles = f"{summary.method} ({summary.resampling}), {summary.particles} particles"
    if dimension != 3 or summary.method not in CAPABILITIES:
        return particles
    kind = method_kind(summary.method, dimension)
    return particles if kind == "particle" else f"{summary.method} ({KIND_TEXT[kind]})"


def print_run_summary(summary: RunSummary, dimension: int = 2) -> None:
    """The per-marker table of a run's summary (ERM, std, max, P(<= r), occluded and
    unobservable frames), the thesis' count check and the observability check, one line each,
    and the runtimes (what ``python -m engine run`` prints). ``dimension``: the scene's D (the
    header names the method's kind there: ``method_header``)."""
    print(
        f"{method_header(summary, dimension)}, "
        f"{summary.frames} frames, {summary.marker_count} markers, "
        f"{summary.camera_count} cameras, seed {summary.seed}"
    )
    radii = summary.radii_mm  # one P(<= r) column per radius of the run (3D: 5, 20, 100 mm)

    def percent(value: float | None) -> float | None:
        return None if value is None else 100 * value

    rows = []
    for m in summary.markers:
        row = m.model_dump(exclude={"smoothed", "p_within", "posterior_mass_within"})
        row |= {f"p_within_{i}": percent(m.p_within_at(r)) for i, r in enumerate(radii)}
        if m.smoothed is not None:
            row |= {
                "smoothed_mean_error_mm": m.smoothed.mean_error_mm,
                "smoothed_max_error_mm": m.smoothed.max_error_mm,
            }
            row |= {f"smoothed_p_within_{i}": percent(m.smoothed.p_within_at(r))
                    for i, r in enumerate(radii)}
        rows.append(row)
    columns = [
        ("marker", "marker", 0),
        ("mean_error_mm", "ERM mm", 1),
        ("std_error_mm", "std mm", 1),
        ("max_error_mm", "max mm", 1),
    ]
    columns += [(f"p_within_{i}", f"P(<={r:g}mm) %", 1) for i, r in enumerate(radii)]
    if summary.smoother_ran:
        columns += [
            ("smoothed_mean_error_mm", "smoothed ERM mm", 1),
            ("smoothed_max_error_mm", "smoothed max mm", 1),
        ]
        columns += [(f"smoothed_p_within_{i}", f"smoothed P(<={r:g}mm) %", 1)
                    for i, r in enumerate(radii)]
    if summary.has_truth:
        columns += [("rmse_mm", "RMSE mm", 1), ("pcrb_rmse_mm", "PCRB mm", 1)]
    columns.append(("max_occluded_cameras", "max occluded", 0))
    if summary.observable_holds is not None:
        columns.append(("unobservable_frames", "unobservable frames", 0))
    print_table(rows, columns)
    for line in check_lines(summary):
        print(line)
    if summary.degenerate_frames:
        print(f"degenerate frames ({degenerate_meaning(summary, dimension)}): "
              f"{len(summary.degenerate_frames)}")
    inconsistent = inconsistency_message(summary.to_json())
    if inconsistent is not None:
        print(inconsistent)
    if summary.motion_selection is not None:
        print(motion_selection_line(summary.motion_selection))
    smoother_s = summary.smoother_runtime_s
    print(
        f"simulation {_seconds(summary.simulation_runtime_s)} s, "
        f"filter {_seconds(summary.filter_runtime_s)} s"
        + ("" if smoother_s is None else f", smoother ({summary.smoother}) {smoother_s:.3f} s")
    )
    if summary.pcrb is not None:
        print(f"PCRB ({summary.pcrb.motion_model}): {summary.pcrb.note}")


def degenerate_meaning(summary: RunSummary, dimension: int) -> str:
    """What the run's degenerate frames are, for its method's kind in a scene of D =
    ``dimension`` (``engine.methods.DEGENERATE_MEANING``)."""
    if summary.method not in CAPABILITIES:
        return "degenerate updates"
    return DEGENERATE_MEANING[CAPABILITIES[summary.method].kind_in(dimension)]


def motion_selection_line(info: MotionSelectionInfo) -> str:
    """What ``filter.motion_noise`` 'selected' chose: the model, its level and how."""
    tau = ("" if info.time_constant_s is None
           else f", velocity_time_constant_s {info.time_constant_s:.3g} s")
    edge = " (the grid's edge: the maximum may lie beyond it)" if info.at_grid_edge else ""
    return (
        f"motion noise selected by the data: {info.motion_model}, {info.level_field} "
        f"{info.level:.3g} {info.level_unit}{tau}{edge} (maximum marginal likelihood of "
        f"{len(info.candidates)} candidates, {info.evaluator} evaluator, {info.runtime_s:.2f} s)"
    )


def _seconds(value: float | None) -> str:
    return "?" if value is None else f"{value:.3f}"


def _frames(frames: list[int]) -> str:
    return ", ".join(map(str, frames[:20])) + (" ..." if len(frames) > 20 else "")


def check_lines(summary: RunSummary) -> list[str]:
    """The thesis' count check and the geometric observability check, one line each."""
    violations = summary.hypothesis_violations
    if summary.hypothesis_holds:
        lines = ["hypothesis, the thesis' count check (every marker seen by >= 2 cameras in "
                 "every frame): holds"]
    else:
        lines = [f"hypothesis, the thesis' count check (>= 2 cameras): BROKEN in "
                 f"{len(violations)} frames: {_frames(violations)}"]
    if summary.observable_holds is None:  # a result from before the check existed
        return lines
    angle_deg = f"{summary.min_crossing_angle_deg or 0:g}"
    unobservable = summary.observability_violations or []
    if summary.observable_holds:
        lines.append(f"observability (every marker seen by 2 cameras whose lines of sight "
                     f"cross at >= {angle_deg} deg, in every frame): holds")
    else:
        lines.append(f"observability (2 lines of sight crossing at >= {angle_deg} deg): "
                     f"NOT OBSERVABLE in {len(unobservable)} frames: {_frames(unobservable)}")
    return lines


def _cmd_run(args: argparse.Namespace) -> int:
    spec = _spec_from_args(args)
    check_runnable(spec)
    check_writable("--json", args.json)
    with progress_bar("filtering", not args.quiet) as update:
        result = run(spec, progress=update)
    print_run_summary(result.run_summary, int(result.arrays["estimates_m"].shape[-1]))
    if args.json:
        write_json("--json", args.json, result.to_json(include_arrays=True))
    return 0


_STUDY_RADIUS = re.compile(r"^min_p_within_(?P<radius>.+mm)$")


def _study_radii(rows: list[dict[str, Any]]) -> list[str]:
    """The radius suffixes ('5mm', '100mm') of a study table's P(<= r) columns, in the runs'
    ``radii_mm`` order: read from its rows' ``min_p_within_{r}mm`` (``engine.studies``)."""
    return [match["radius"] for key in rows[0] if (match := _STUDY_RADIUS.match(key))]


def _percent_of(row: dict[str, Any], key: str) -> float | None:
    value = row.get(key)
    return None if value is None else 100 * value


def _print_compact_study(rows: list[dict[str, Any]], parameter: str) -> None:
    radii = _study_radii(rows)
    flat = [
        {
            **r,
            **{f"min_p_percent_{radius}": _percent_of(r, f"min_p_within_{radius}")
               for radius in radii},
            "hypothesis": _check_cell(r["hypothesis_holds"], r.get("hypothesis_violation_frames")),
            "observability": _check_cell(
                r.get("observable_holds"), r.get("observability_violation_frames")
            ),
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
            *[(f"min_p_percent_{r}", f"min P(<={r}) %", 1) for r in radii],
            ("max_rmse_pcrb_ratio", "RMSE/PCRB", 2),
            ("hypothesis", "hypothesis (count)", 0),
            ("observability", "observability", 0),
            ("filter_runtime_s", "filter s", 3),
        ],
    )
    if not any("worst_smoothed_mean_error_mm" in r for r in rows):
        return
    print()
    smoothed = [
        {**r, **{f"min_p_percent_{radius}": _percent_of(r, f"min_smoothed_p_within_{radius}")
                 for radius in radii}}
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
            *[(f"min_p_percent_{r}", f"smoothed min P(<={r}) %", 1) for r in radii],
            ("max_smoothed_rmse_pcrb_ratio", "RMSE/PCRB (smoothing)", 2),
            ("smoother_runtime_s", "smoother s", 3),
        ],
    )


def _check_cell(holds: bool | None, frames: int | None) -> str | None:
    """A study table's check column: 'holds', or 'broken (F)' with the most violating frames
    of a repeat."""
    if holds is None:
        return None
    return "holds" if holds else f"broken ({frames})"


def _print_study(rows: list[dict[str, Any]], parameter: str) -> None:
    markers = len(rows[0]["markers"])
    radii = _study_radii(rows)
    flat = []
    for row in rows:
        entry = {parameter: row[parameter], "runtime": row["filter_runtime_s"]}
        for m in row["markers"]:
            entry[f"erm{m['marker']}"] = m["mean_error_mm"]
            for r in radii:
                entry[f"p{m['marker']}_{r}"] = _percent_of(m, f"p_within_{r}")
        flat.append(entry)
    columns = [(parameter, parameter, 0)]
    columns += [(f"erm{i}", f"ERM{i} mm", 1) for i in range(1, markers + 1)]
    print_table(flat, [*columns, ("runtime", "filter s", 3)])
    for r in radii:  # one table per radius of the runs' radii_mm
        print()
        columns = [(parameter, parameter, 0)]
        columns += [(f"p{i}_{r}", f"P{i}(<={r}) %", 1) for i in range(1, markers + 1)]
        print_table(flat, columns)


def _cmd_study(args: argparse.Namespace) -> int:
    if args.name in (ROBUSTNESS_STUDY, GAPFILL_STUDY) and args.preset is not None:
        source = "random unseen scenes" if args.name == ROBUSTNESS_STUDY else "--recording"
        raise SpecError("scene.preset", f"study {args.name} runs on its own scenes ({source}); "
                        f"{', '.join(PRESET_STUDIES)} take a preset")
    if args.name == ROBUSTNESS_STUDY:
        return robustness_command(args)
    if args.name == GAPFILL_STUDY:
        return gapfill_command(args)
    study = STUDIES[args.name]
    base = None
    if args.preset is not None:  # particles / noise / compare on another preset (3D too)
        study = study_on_preset(study, args.preset)
        base = default_base(args.particles, preset=args.preset)
    repeats = study.default_repeats if args.repeats is None else args.repeats
    check_writable("--json", args.json)
    check_study(study, repeats=repeats, particles=args.particles, seed=args.seed or 0, base=base)
    print(
        f"study {study.name}: {study.description}; {repeats} repeat(s), {args.particles} particles"
    )
    with progress_bar("runs", not args.quiet, unit="run") as update:
        rows = run_study(
            study,
            repeats=repeats,
            particles=args.particles,
            seed=args.seed or 0,
            base=base,
            progress=update,
        )
    _print_study(rows, study.parameter)
    print()
    _print_compact_study(rows, study.parameter)
    if args.json:
        write_json("--json", args.json, {"study": study.name, "rows": rows}, indent=1)
    return 0


def _ungm_command(ungm_handler: Callable[[argparse.Namespace], int]) -> Any:
    """``ungm``'s handler behind the checks: the UKF parameters obey FilterSpec's rules, the
    ``--json`` path is writable."""

    def handler(args: argparse.Namespace) -> int:
        FilterSpec.model_validate(
            {"method": "ukf", **{key: getattr(args, dest) for dest, key in UNGM_FLAGS}}
        )
        check_writable("--json", args.json)
        try:
            return ungm_handler(args)
        except OSError as error:
            raise CliError(
                f"--json {args.json}: cannot write the file: {error.strerror or error}"
            ) from None

    return handler


def _cmd_presets(args: argparse.Namespace) -> int:
    """One line per preset: its name and description (``engine.presets.PRESETS``)."""
    width = max(map(len, PRESETS))
    for name, description in PRESETS.items():
        print(f"{name:<{width}}  {description}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argparse tree of ``python -m engine``."""
    parser = OneLineParser(prog="python -m engine", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)  # OneLineParser subparsers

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
    run_p.add_argument(
        "--motion-noise", choices=["fixed", "selected"],
        help="per-marker methods: 'selected' lets the data choose the motion model and its "
        "level (the 3D default of kf, ekf, ukf and the particle methods)",
    )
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
    study_p.add_argument("name", choices=sorted([*STUDIES, ROBUSTNESS_STUDY, GAPFILL_STUDY]))
    study_p.add_argument("--repeats", type=int_at_least(1), help="default: 1 (beyond: 5)")
    study_p.add_argument("--particles", type=int, default=5000)
    study_p.add_argument("--seed", type=int, default=0)
    study_p.add_argument("--preset", choices=sorted(PRESETS), help="particles, noise, compare: "
                         "the scene (default seed-cube; 3D presets too)")
    study_p.add_argument("--json", metavar="PATH")
    study_p.add_argument("--quiet", action="store_true")
    gapfill = study_p.add_argument_group("gapfill (artificial gaps in a real capture)")
    gapfill.add_argument("--recording", metavar="PATH", help="C3D, TRC or marker CSV")
    gapfill.add_argument("--gap-s", type=positive_seconds, nargs="+", help="gap lengths")
    gapfill.add_argument("--methods", nargs="+", choices=sorted(REPAIR_METHODS))
    gapfill.add_argument("--clusters", default="auto", help="auto | none | A,B,C;D,E,F")
    study_p.set_defaults(handler=_cmd_study)

    repair_p = sub.add_parser("repair", help="repair a capture's gaps (C3D, TRC or CSV)")
    repair_p.add_argument("input", metavar="IN", help="C3D, TRC or marker CSV")
    repair_p.add_argument("--out", required=True, metavar="OUT", help="format from the suffix")
    repair_p.add_argument("--method", default=DEFAULT_METHOD, choices=sorted(REPAIR_METHODS))
    repair_p.add_argument("--clusters", default="auto", help="auto | none | A,B,C;D,E,F")
    repair_p.add_argument("--max-fill-std-mm", type=positive_mm, default=10.0)
    repair_p.add_argument("--json", metavar="PATH", help="write the per-marker counts as JSON")
    repair_p.set_defaults(handler=repair_command)

    presets_p = sub.add_parser("presets", help="list the preset scenes with a description")
    presets_p.set_defaults(handler=_cmd_presets)

    ungm_p = add_ungm_parser(sub)
    ungm_p.set_defaults(handler=_ungm_command(ungm_p.get_default("handler")))
    return parser


COMMAND_FLAGS = {"run": RUN_FLAGS, "study": STUDY_FLAGS, "ungm": UNGM_FLAGS}


def _field_label(path: str, flags: dict[str, str]) -> str:
    """'--particles (filter.particles)' when a given flag set the field, '--spec FILE:
    scene.x' when the spec file did (``flags[""]``), else the field."""
    for field, flag in flags.items():
        if field and (path == field or path.startswith(field + ".")):
            return f"{flag} ({path})"
    source = flags.get("")
    return f"{source}: {path or 'spec'}" if source else path or "spec"


def describe_validation_error(error: ValidationError, flags: dict[str, str] | None = None) -> str:
    """Every invalid field on one line: '--noise-std-rad (scene.noise_std_rad): Input should be
    greater than 0; ...' (the flag named where one of ``flags``, field -> flag, set it)."""
    return "; ".join(
        f"{_field_label('.'.join(str(p) for p in item['loc']), flags or {})}: "
        f"{one_line(item['msg'])}"
        for item in error.errors()
    )


def _given_flags(args: argparse.Namespace) -> dict[str, str]:
    """Spec field -> flag for the flags given on this command line ("" -> '--spec FILE' for
    the fields a spec file gave)."""
    flags = {
        field: _flag(dest)
        for dest, field in COMMAND_FLAGS.get(args.command, [])
        if getattr(args, dest, None) is not None
    }
    if getattr(args, "spec", None):
        flags[""] = f"--spec {args.spec}"
    return flags


def _report(message: str) -> int:
    print(one_line(message), file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (2 with one line on stderr for any error)."""
    args = build_parser().parse_args(argv)
    flags = _given_flags(args)
    try:
        status: int = args.handler(args)
        sys.stdout.flush()
    except ValidationError as error:
        return _report(f"invalid spec: {describe_validation_error(error, flags)}")
    except SpecError as error:
        return _report(f"invalid spec: {_field_label(error.field, flags)}: {error.message}")
    except CliError as error:
        return _report(f"error: {error}")
    except BrokenPipeError:
        return closed_pipe()
    except KeyboardInterrupt:
        return interrupted()
    except MemoryError:
        return _report("error: out of memory: ask for fewer particles, frames or repeats")
    except Exception as error:  # a bug or an unforeseen input: still one line, no traceback
        return _report(f"error: {type(error).__name__}: {error}")
    return status
