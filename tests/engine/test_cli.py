"""The command line, run as a user would."""

import contextlib
import io
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _engine_in_process(*args):
    """``python -m engine ARGS`` as ``engine.cli.main(ARGS)`` in this process (the same code
    after the interpreter's start: exit status and both streams captured), for the many
    bad-argument cases; a few of them also run as real subprocesses (``SUBPROCESS_CASES``)."""
    from engine.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as stop:
            code = stop.code if isinstance(stop.code, int) else 1
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())


def _engine(*args, check=True):
    return subprocess.run(
        [sys.executable, "-m", "engine", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=check,
        timeout=300,
    )


def test_run_prints_the_table_and_writes_json(tmp_path):
    out = tmp_path / "result.json"
    done = _engine(
        "run",
        "--preset",
        "corridor-5-cams",
        "--particles",
        "300",
        "--seed",
        "1",
        "--frames",
        "80",
        "--json",
        str(out),
    )
    assert "ERM mm" in done.stdout and "P(<=100mm) %" in done.stdout
    assert "hypothesis, the thesis' count check (>= 2 cameras): BROKEN" in done.stdout
    assert "observability (2 lines of sight crossing at >= 5 deg): NOT OBSERVABLE" in done.stdout
    assert "unobservable frames" in done.stdout
    result = json.loads(out.read_text())
    assert len(result["markers"]) == 8
    assert {"mean_error_mm", "std_error_mm", "p_within_100mm"} <= set(result["markers"][0])
    assert result["filter_runtime_s"] > 0
    assert len(result["arrays"]["errors_mm"]) == 80
    assert "filtering" in done.stderr  # the progress bar


def test_run_is_reproducible_and_takes_the_knobs(tmp_path):
    paths = [tmp_path / "a.json", tmp_path / "b.json"]
    for path in paths:
        _engine(
            "run",
            "--particles",
            "200",
            "--frames",
            "30",
            "--method",
            "sis",
            "--resampling",
            "systematic",
            "--noise-std-rad",
            "pi/540",
            "--process-noise-m",
            "0.05",
            "--seed",
            "3",
            "--quiet",
            "--json",
            str(path),
        )
    a, b = (json.loads(p.read_text()) for p in paths)
    assert a["markers"] == b["markers"]
    assert a["method"] == "sis" and a["resampling"] == "systematic"


def test_run_from_a_spec_file(tmp_path):
    spec = tmp_path / "spec.json"
    spec.write_text(
        json.dumps(
            {
                "scene": {"preset": "seed-cube-7-cams", "frames": 25},
                "filter": {"particles": 100},
                "seed": 2,
            }
        )
    )
    done = _engine("run", "--spec", str(spec), "--quiet")
    assert "7 cameras" in done.stdout
    assert "hypothesis, the thesis' count check (every marker seen by >= 2 cameras in every " \
        "frame): holds" in done.stdout
    assert "observability (every marker seen by 2 cameras whose lines of sight cross at >= 5 " \
        "deg, in every frame): holds" in done.stdout


def test_run_reports_co_located_cameras_as_not_observable(tmp_path):
    spec = tmp_path / "co_located.json"
    spec.write_text(
        json.dumps(
            {
                "scene": {
                    "preset": "seed-cube",
                    "frames": 20,
                    "obstacles": [],
                    "cameras": [{"position_m": [0.0, -15.0]}] * 5,
                },
                "filter": {"particles": 100},
                "min_crossing_angle_deg": 2.5,
            }
        )
    )
    out = tmp_path / "result.json"
    done = _engine("run", "--spec", str(spec), "--quiet", "--json", str(out))
    lines = done.stdout.splitlines()
    assert any(line.startswith("hypothesis, the thesis' count check") and line.endswith("holds")
               for line in lines)
    assert "observability (2 lines of sight crossing at >= 2.5 deg): NOT OBSERVABLE in 20 " \
        "frames: 0, 1, 2" in done.stdout
    result = json.loads(out.read_text())
    assert result["hypothesis_holds"] and not result["observable_holds"]
    assert result["min_crossing_angle_deg"] == 2.5
    assert result["arrays"]["observable"] == [[False] * 8] * 20


def test_invalid_input_is_a_message_not_a_traceback(tmp_path):
    done = _engine("run", "--particles", "0", "--quiet", check=False)
    assert done.returncode == 2
    assert "filter.particles" in done.stderr and "Traceback" not in done.stderr
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps(
            {"scene": {"preset": "seed-cube", "obstacles": [{"start_m": [0, 0], "end_m": [0, 0]}]}}
        )
    )
    done = _engine("run", "--spec", str(bad), check=False)
    assert done.returncode == 2 and "non-zero length" in done.stderr
    done = _engine("run", "--noise-std-rad", "lots", check=False)
    assert done.returncode == 2 and "pi/N" in done.stderr


def test_study_table(tmp_path):
    out = tmp_path / "study.json"
    done = _engine(
        "study", "noise", "--particles", "100", "--repeats", "2", "--quiet", "--json", str(out)
    )
    assert "pi/900" in done.stdout and "ERM8 mm" in done.stdout
    rows = json.loads(out.read_text())["rows"]
    assert [r["noise_std_rad"] for r in rows] == ["pi/90", "pi/180", "pi/540", "pi/900"]
    assert all(r["repeats"] == 2 and r["markers"][0]["mean_error_mm_std"] is not None for r in rows)
    # Less noise, smaller error: the thesis' table 2 trend.
    erm = [sum(m["mean_error_mm"] for m in r["markers"]) for r in rows]
    assert erm[0] > erm[1] > erm[2] > erm[3]


# Every subcommand and flag with a bad value; the argument the one line must name.
BAD_ARGUMENTS = [
    # The three tracebacks.
    (["run", "--preset", "seed-cube", "--noise-std-rad", "pi/0"], "--noise-std-rad"),
    (["run", "--spec", "{dir}/list.json"], "--spec"),
    (["study", "noise", "--repeats", "0"], "--repeats"),
    # run
    ([], "command"),
    (["bogus"], "command"),
    (["run", "--preset", "no-such-preset"], "--preset"),
    (["run", "--preset", "seed-cube", "--spec", "{dir}/spec.json"], "--spec"),
    (["run", "--spec", "{dir}/missing.json"], "--spec"),
    (["run", "--spec", "{dir}"], "--spec"),
    (["run", "--spec", "{dir}/broken.json"], "--spec"),
    (["run", "--spec", "{dir}/latin1.json"], "--spec"),
    (["run", "--spec", "{dir}/scene5.json"], "--spec"),
    (["run", "--method", "nope"], "--method"),
    (["run", "--resampling", "nope"], "--resampling"),
    (["run", "--particles", "many"], "--particles"),
    (["run", "--particles", "0"], "--particles"),
    (["run", "--particles", "100000000000"], "--particles"),
    (["run", "--noise-std-rad", "lots"], "--noise-std-rad"),
    (["run", "--noise-std-rad", "nan"], "--noise-std-rad"),
    (["run", "--noise-std-rad", "-0.01"], "--noise-std-rad"),
    (["run", "--process-noise-m", "0"], "--process-noise-m"),
    (["run", "--motion-model", "nope"], "--motion-model"),
    (["run", "--frames", "1"], "--frames"),
    (["run", "--smoother", "rts"], "--smoother"),
    (["run", "--smoother", "ffbsi", "--smoother-trajectories", "0"], "--smoother-trajectories"),
    (["run", "--smoother", "fixed_lag", "--lag-frames", "0"], "--lag-frames"),
    (["run", "--seed", "-1"], "--seed"),
    (["run", "--seed", "x"], "--seed"),
    (["run", "--json", "{dir}/no-such-folder/out.json"], "--json"),
    (["run", "--json", "{dir}"], "--json"),
    (["run", "--no-such-flag"], "--no-such-flag"),
    # study
    (["study"], "name"),
    (["study", "nope"], "name"),
    (["study", "noise", "--repeats", "x"], "--repeats"),
    (["study", "noise", "--particles", "0"], "--particles"),
    (["study", "noise", "--seed", "-1"], "--seed"),
    (["study", "noise", "--seed", "9223372036854775807", "--repeats", "2"], "--seed"),
    (["study", "noise", "--json", "{dir}/no-such-folder/rows.json"], "--json"),
    # the studies with scenes of their own refuse --preset (as obstacles, cameras, beyond do)
    (["study", "obstacles", "--preset", "lab-8-cams", "--repeats", "1"], "--preset"),
    (["study", "robustness", "--preset", "lab-8-cams", "--repeats", "1"], "--preset"),
    (["study", "gapfill", "--recording", "{dir}/spec.json", "--preset", "lab-8-cams"],
     "--preset"),
    # ungm
    (["ungm", "--params", "nope"], "--params"),
    (["ungm", "--repeats", "0"], "--repeats"),
    (["ungm", "--repeats", "x"], "--repeats"),
    (["ungm", "--seed", "-1"], "--seed"),
    (["ungm", "--particles", "0"], "--particles"),
    (["ungm", "--grid-points", "1"], "--grid-points"),
    (["ungm", "--ukf-alpha", "nan"], "--ukf-alpha"),
    (["ungm", "--ukf-alpha", "2"], "--ukf-alpha"),
    (["ungm", "--ukf-beta", "-1"], "--ukf-beta"),
    (["ungm", "--ukf-kappa", "-3"], "--ukf-kappa"),
    (["ungm", "--json", "{dir}"], "--json"),
]


def _case_id(args):
    return " ".join(args) or "no-command"


SUBPROCESS_CASES = frozenset({
    "run --preset seed-cube --noise-std-rad pi/0",
    "run --spec {dir}/list.json",
    "study noise --repeats 0",
    "no-command",
})
"""The issue's three tracebacks and a missing command, as real processes."""


@pytest.fixture(scope="module")
def bad_argument_runs(tmp_path_factory):
    """Every BAD_ARGUMENTS command line run once, keyed by its id: in this process (a
    subprocess imports the engine: about 1.3 s of CPU each, 50 of them), except the
    ``SUBPROCESS_CASES``, which run as real ``python -m engine`` processes (the entry point's
    exit status and streams, four at a time)."""
    folder = tmp_path_factory.mktemp("cli")
    files = {
        "list.json": "[1, 2]",
        "broken.json": '{"scene": ',
        "scene5.json": '{"scene": 5}',
        "spec.json": '{"scene": {"preset": "seed-cube", "frames": 10}}',
    }
    for name, text in files.items():
        (folder / name).write_text(text)
    (folder / "latin1.json").write_bytes(b'{"name": "caf\xe9"}')

    def one(args):
        return _engine(*(a.format(dir=folder) for a in args), check=False)

    commands = [args for args, _ in BAD_ARGUMENTS]
    real = [args for args in commands if _case_id(args) in SUBPROCESS_CASES]
    assert len(real) == len(SUBPROCESS_CASES), "a SUBPROCESS_CASES id is not in BAD_ARGUMENTS"
    with ThreadPoolExecutor(max_workers=4) as pool:
        runs = dict(zip(map(_case_id, real), pool.map(one, real), strict=True))
    for args in commands:
        if _case_id(args) not in runs:
            runs[_case_id(args)] = _engine_in_process(*(a.format(dir=folder) for a in args))
    return runs


@pytest.mark.parametrize(
    ("args", "named"), BAD_ARGUMENTS, ids=[_case_id(a) for a, _ in BAD_ARGUMENTS]
)
def test_every_bad_argument_is_one_line_naming_it(bad_argument_runs, args, named):
    done = bad_argument_runs[_case_id(args)]
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    lines = done.stderr.splitlines()
    assert len(lines) == 1, done.stderr
    assert named in lines[0]
    assert done.stdout == ""
