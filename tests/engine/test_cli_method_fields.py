"""The command line and the per-method filter fields (issue 12, point 3): a flag that gives a
method a field it does not take is one line naming the flag and the rule (exit 2); ``--method``
over a spec file written for another method runs with the file's fields that method takes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _engine(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "engine", *args], cwd=ROOT,
                          capture_output=True, text=True, check=False, timeout=300)


def test_a_flag_the_method_does_not_take_is_one_line_naming_it() -> None:
    done = _engine("run", "--method", "ekf", "--particles", "100", "--frames", "5")
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr and done.stdout == ""
    (line,) = done.stderr.splitlines()
    assert "--particles (filter.particles): not used by method 'ekf'" in line


def test_method_over_a_spec_file_keeps_the_fields_that_method_takes(tmp_path: Path) -> None:
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({
        "scene": {"preset": "seed-cube", "frames": 8},
        "filter": {"method": "rigid", "particles": 100, "rigid_noise": "fixed",
                   "process_noise_m": 0.2},
        "seed": 1,
    }))
    out = tmp_path / "out.json"
    # without the drop, the file's particles and rigid_noise would be errors for the EKF
    done = _engine("run", "--spec", str(spec), "--method", "ekf", "--quiet", "--json", str(out))
    assert done.returncode == 0, done.stderr
    assert json.loads(out.read_text())["method"] == "ekf"
    done = _engine("run", "--spec", str(spec), "--method", "sis", "--quiet", "--json", str(out))
    assert done.returncode == 0, done.stderr
    result = json.loads(out.read_text())
    assert (result["method"], result["particles"]) == ("sis", 100)
    # a flag that gives the method a field it does not take is still an error
    done = _engine("run", "--spec", str(spec), "--method", "ekf", "--particles", "50")
    assert done.returncode == 2
    assert "--particles (filter.particles): not used by method 'ekf'" in done.stderr


def test_motion_noise_flag_runs_the_selection_and_prints_its_choice(tmp_path: Path) -> None:
    """iekf's 3D default is the fixed random walk; ``--motion-noise selected`` lets the data
    choose, and the printed line names what the result's summary.motion_selection holds."""
    out = tmp_path / "out.json"
    done = _engine("run", "--preset", "lab-8-cams", "--method", "iekf", "--frames", "30",
                   "--motion-noise", "selected", "--quiet", "--json", str(out))
    assert done.returncode == 0, done.stderr
    chosen = json.loads(out.read_text())["motion_selection"]
    (line,) = [x for x in done.stdout.splitlines() if x.startswith("motion noise selected")]
    assert f": {chosen['motion_model']}, {chosen['level_field']} {chosen['level']:.3g} " in line
    assert f"{len(chosen['candidates'])} candidates" in line
    default = _engine("run", "--preset", "lab-8-cams", "--method", "iekf", "--frames", "30",
                      "--quiet")
    assert default.returncode == 0, default.stderr
    assert "motion noise selected" not in default.stdout
    done = _engine("run", "--preset", "lab-8-cams", "--method", "ekf", "--frames", "10",
                   "--motion-noise", "selected", "--process-noise-m", "0.01")
    assert done.returncode == 2 and "Traceback" not in done.stderr
    (line,) = done.stderr.splitlines()
    assert "filter.process_noise_m" in line and "motion_noise 'selected'" in line


def test_every_method_kind_says_what_its_degenerate_frames_are() -> None:
    from typing import get_args

    from engine.methods import DEGENERATE_MEANING, MethodKind

    assert set(DEGENERATE_MEANING) == set(get_args(MethodKind))
    # triangulate has no likelihood: its degenerate frames are those without a fix
    done = _engine("run", "--preset", "lab-8-cams-occluded", "--method", "triangulate",
                   "--frames", "150", "--quiet")
    assert done.returncode == 0, done.stderr
    (line,) = [x for x in done.stdout.splitlines() if x.startswith("degenerate frames")]
    assert DEGENERATE_MEANING["direct"] in line and "likelihood" not in line
