"""The command line, run as a user would."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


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
    assert "hypothesis (>= 2 cameras): BROKEN" in done.stdout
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
    assert "7 cameras" in done.stdout and "holds" in done.stdout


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
