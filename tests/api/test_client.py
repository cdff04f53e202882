"""The command-line client against a real server and worker."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from api.schemas import ResultOut
from engine.cli import print_run_summary
from tests.service.fixtures import REPO, TINY_JOB, Backend, Processes, free_port

# The cases where the backend cannot matter run on one: ``backend`` (a session fixture over
# both databases) narrowed to SQLite, the same server and database as the SQLite cases.
SQLITE_ONLY = pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
HEAVY_MODULES = ("engine", "numba", "llvmlite", "scipy", "ezc3d", "numpy", "sqlalchemy", "store")


def _client(url: str, *args: str, python: tuple[str, ...] = ()) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, *python, "-m", "api.client", "--url", url, *args],
                          cwd=REPO, capture_output=True, text=True, timeout=180, check=False)


def test_submit_wait_result_and_batch(
    api: httpx.Client, clean: Backend, procs: Processes, tmp_path: Path
) -> None:
    url = str(api.base_url).rstrip("/")
    procs.worker(clean)
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(TINY_JOB))
    done = _client(url, "submit", str(spec), "--wait", "--json")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert len(summary["markers"]) == 8 and "100%" in done.stderr
    job_id = summary["job_id"]

    series = _client(url, "result", str(job_id), "--series", "errors", "--format", "csv")
    assert series.returncode == 0
    assert len(list(csv.DictReader(io.StringIO(series.stdout)))) == 20 * 8

    sweep = tmp_path / "sweep.json"
    sweep.write_text(json.dumps({"base": TINY_JOB, "sweep": {"filter.particles": [100, 200]},
                                 "repeats": 2}))
    batch = _client(url, "batch", str(sweep), "--wait", "--format", "csv")
    assert batch.returncode == 0, batch.stderr
    rows = list(csv.DictReader(io.StringIO(batch.stdout)))
    assert [r["filter.particles"] for r in rows] == ["100", "200"]

    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**TINY_JOB, "filter": {"particles": 0}}))
    refused = _client(url, "submit", str(bad))
    assert refused.returncode == 2 and "filter.particles" in refused.stderr
    assert _client(url, "status", "999").returncode == 2


def test_submit_wait_prints_the_engine_table(
    api: httpx.Client, clean: Backend, procs: Processes, tmp_path: Path
) -> None:
    """Issue 11 item 16: the per-marker table and hypothesis lines of ``python -m engine
    run``, made by the engine CLI's own function from the served result."""
    url = str(api.base_url).rstrip("/")
    procs.worker(clean)
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(TINY_JOB))
    done = _client(url, "submit", str(spec), "--wait")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    job_id = int(lines[0].split(" ")[1])
    result = api.get(f"/jobs/{job_id}/result").json()
    expected = io.StringIO()
    with contextlib.redirect_stdout(expected):
        print_run_summary(ResultOut.model_validate(result))
    assert done.stdout == f"job {job_id} (2D): " + expected.getvalue()
    header = lines[1].split()
    for column in ("ERM", "std", "max", "P(<=100mm)", "occluded"):
        assert column in header, column
    rows = [line.split() for line in lines[2:10]]
    assert [row[0] for row in rows] == [str(m) for m in range(1, 9)]
    assert float(rows[0][1]) == round(result["markers"][0]["mean_error_mm"], 1)
    assert any(line.startswith("hypothesis") for line in lines)
    assert "bootstrap" in lines[0] and "200 particles" in lines[0]


@SQLITE_ONLY
def test_submit_wait_says_what_a_3d_method_is(
    api: httpx.Client, clean: Backend, procs: Processes, tmp_path: Path
) -> None:
    """A 3D job's header names the dimension and what the method is there: a Kalman filter
    (``kf``) and the rigid filter (a Kalman filter in 3D) without a particle count or a
    resampling scheme, a particle filter with them. How the client prints a served result
    does not depend on the database: SQLite only."""
    url = str(api.base_url).rstrip("/")
    procs.worker(clean)
    scene = {"preset": "lab-8-cams", "frames": 12}
    jobs = {
        "kf": ({"method": "kf"}, "kf (Kalman filter), 12 frames, 8 markers, 8 cameras, seed 1"),
        "rigid": ({"method": "rigid"},
                  "rigid (Kalman filter), 12 frames, 8 markers, 8 cameras, seed 1"),
        "bootstrap": ({"method": "bootstrap", "particles": 100},
                      "bootstrap (multinomial), 100 particles, 12 frames, 8 markers, 8 cameras, "
                      "seed 1"),
    }
    for method, (filter_spec, header) in jobs.items():
        spec = tmp_path / f"{method}.json"
        spec.write_text(json.dumps({"scene": scene, "filter": filter_spec, "seed": 1}))
        done = _client(url, "submit", str(spec), "--wait")
        assert done.returncode == 0, done.stderr
        first, *table = done.stdout.splitlines()
        job_id = int(first.split(" ")[1].rstrip(":"))
        assert first == f"job {job_id} (3D): {header}", method
        if method != "bootstrap":
            assert "particle" not in first and "multinomial" not in first, first
        assert api.get(f"/jobs/{job_id}").json()["spec"]["filter"]["method"] == method
        result = api.get(f"/jobs/{job_id}/result").json()
        assert [row.split()[0] for row in table[1:9]] == [str(m) for m in range(1, 9)]
        assert float(table[1].split()[1]) == round(result["markers"][0]["mean_error_mm"], 1)
        assert any(line.startswith("hypothesis") for line in table)


def test_a_closed_stdout_ends_the_output_quietly(api: httpx.Client, tmp_path: Path) -> None:
    url = str(api.base_url).rstrip("/")
    job_id = api.post("/jobs", json=TINY_JOB).json()["id"]
    # The reader is gone before the client writes (it first asks the server): EPIPE.
    process = subprocess.Popen(
        [sys.executable, "-m", "api.client", "--url", url, "status", str(job_id)], cwd=REPO,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert process.stdout is not None and process.stderr is not None
    process.stdout.close()
    assert process.wait(timeout=120) == 141  # what a shell reports for cat killed by SIGPIPE
    assert process.stderr.read() == b""
    process.stderr.close()
    # The issue's command line.
    piped = subprocess.run(
        f"{sys.executable} -m api.client --url {url} status {job_id} | head -c 10",
        shell=True, cwd=REPO, capture_output=True, timeout=120, check=False)
    assert piped.returncode == 0 and len(piped.stdout) == 10 and piped.stderr == b""


def _assert_one_line_errors(cases: list[tuple[tuple[str, ...], str]]) -> None:
    for args, needle in cases:
        done = _client(*args)
        assert done.returncode == 2, (args, done.stderr)
        assert len(done.stderr.splitlines()) == 1, (args, done.stderr)
        assert needle in done.stderr and "Traceback" not in done.stderr, (args, done.stderr)
        assert done.stdout == "", args


def test_every_client_error_is_one_line_and_status_2(api: httpx.Client, tmp_path: Path) -> None:
    """The errors that are the server's answers (a 422, a 404): on both databases. The errors
    found before any request are the next test's."""
    url = str(api.base_url).rstrip("/")
    (tmp_path / "bad.json").write_text(json.dumps({**TINY_JOB, "filter": {"particles": 0}}))
    (tmp_path / "sweep.json").write_text(json.dumps({"base": TINY_JOB, "sweep": {"": [1]}}))
    _assert_one_line_errors([
        ((url, "submit", str(tmp_path / "bad.json")), "filter.particles"),
        ((url, "batch", str(tmp_path / "sweep.json")), 'sweep[""]'),
        ((url, "status", "999"), "404"),
        ((url, "cancel-batch", "999"), "no batch 999"),
    ])
    assert api.get("/jobs").json()["items"] == []


@SQLITE_ONLY
def test_every_error_before_a_request_is_one_line_and_status_2(
    api: httpx.Client, tmp_path: Path
) -> None:
    """The client's own errors: an unreadable or invalid file, a bad argument, no server at
    the address. The client finds them before it sends anything to the server (or it cannot
    reach one), so no database is involved and the backend cannot matter: SQLite only (the
    server it was pointed at is left without a job)."""
    url = str(api.base_url).rstrip("/")
    (tmp_path / "broken.json").write_text('{"scene": ')
    (tmp_path / "latin1.json").write_bytes(b'{"name": "\xe9"}')
    nowhere = f"http://127.0.0.1:{free_port()}"
    _assert_one_line_errors([
        ((url, "submit", str(tmp_path / "missing.json")), "cannot read"),
        ((url, "submit", str(tmp_path / "broken.json")), "is not valid JSON: Expecting value"),
        ((url, "submit", str(tmp_path / "latin1.json")), "is not UTF-8"),
        ((url, "status", "abc"), "invalid int value"),
        ((url, "result", "1", "--format", "csv"), "JSON only"),
        ((url, "result", "1", "--series", "nothing"), "invalid choice"),
        ((url,), "required"),
        ((nowhere, "status", "1"), "cannot reach"),
        (("not-a-url", "status", "1"), "cannot reach"),
    ])
    assert api.get("/jobs").json()["items"] == []


def test_the_client_starts_without_the_engine() -> None:
    """An HTTP client: ``python -m api.client`` imports neither the engine (numba, scipy,
    ezc3d, numpy) nor the database layer before it answers (``-X importtime`` lists every
    module it imported, on stderr before the error line)."""
    nowhere = f"http://127.0.0.1:{free_port()}"
    done = _client(nowhere, "status", "1", python=("-X", "importtime"))
    assert done.returncode == 2 and "cannot reach" in done.stderr.splitlines()[-1], done.stderr
    imported = {line.split("|")[-1].strip() for line in done.stderr.splitlines()
                if line.startswith("import time:")}
    assert {"api", "httpx"} <= imported, sorted(imported)
    heavy = sorted(m for m in imported if m.split(".")[0] in HEAVY_MODULES)
    assert heavy == [], heavy
