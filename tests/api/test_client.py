"""The command-line client against a real server and worker."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import httpx

from tests.service.fixtures import REPO, TINY_JOB, Backend, Processes


def _client(url: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "api.client", "--url", url, *args],
                          cwd=REPO, capture_output=True, text=True, timeout=180, check=False)


def test_submit_wait_result_and_batch(
    api: httpx.Client, clean: Backend, procs: Processes, tmp_path: Path
) -> None:
    url = str(api.base_url).rstrip("/")
    procs.worker(clean)
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(TINY_JOB))
    done = _client(url, "submit", str(spec), "--wait")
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
