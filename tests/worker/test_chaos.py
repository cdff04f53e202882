"""Chaos: 120 jobs, 3 workers, random SIGKILLs. Every job finishes, no result is committed
twice, no two runs of one job overlap. With heartbeats switched off the same scenario must
break the no-overlap promise, which shows the check can catch the bug."""

from __future__ import annotations

import itertools
import random
import signal
import subprocess
import time
from typing import Any

import pytest

from tests.service.fixtures import TINY_JOB, Backend, Processes, long_job
from tests.worker.support import submit

TERMINAL = ("succeeded", "failed", "cancelled")


def violations(backend: Backend, kill_times: dict[int, float]) -> list[str]:
    """Broken promises: overlapping runs, results committed twice or by a run that did not
    succeed. A killed run ends at its kill time (its worker id holds its pid)."""
    found: list[str] = []
    runs: dict[int, list[Any]] = {}
    for row in backend.rows("SELECT job_id, claim, worker_id, started_at, heartbeat_at, "
                            "ended_at, outcome FROM job_runs ORDER BY job_id, started_at"):
        runs.setdefault(int(row[0]), []).append(row)
    for job_id, job_runs in runs.items():
        for before, after in itertools.pairwise(job_runs):
            pid = int(str(before[2]).split(":")[1])
            end = before[5] if before[5] is not None else kill_times.get(pid, before[4])
            if after[3] < end:
                found.append(f"job {job_id}: run {after[1]} started {end - after[3]:.2f} s "
                             f"before run {before[1]} ended")
    results = backend.rows("SELECT r.job_id, count(*) FROM results r GROUP BY r.job_id")
    found += [f"job {j}: {n} results" for j, n in results if n != 1]
    unmatched = backend.rows(
        "SELECT r.job_id FROM results r LEFT JOIN job_runs u ON u.job_id = r.job_id "
        "AND u.worker_id = r.worker_id AND u.attempt = r.attempt AND u.outcome = 'succeeded' "
        "WHERE u.id IS NULL")
    found += [f"job {j}: result from a run that did not succeed" for (j,) in unmatched]
    return found


def _lease_holders(backend: Backend) -> set[int]:
    """Pids of the workers holding a running job (a worker id is ``host:pid:tag``)."""
    return {int(str(owner).split(":")[1]) for (owner,) in backend.rows(
        "SELECT lease_owner FROM jobs WHERE status = 'running' AND lease_owner IS NOT NULL")}


def chaos(backend: Backend, procs: Processes, *, jobs: int, heartbeats: bool, kills: int,
          lease_s: float = 3.0, long_frames: int = 1500, seed: int = 0,
          stop_at_first_violation: bool = False) -> tuple[list[str], int]:
    """Run the scenario; ``(violations, unfinished jobs)``. Leases (3 s) are renewed every
    0.3 s, a wide margin on a loaded machine; every 20th job runs for seconds."""
    rng = random.Random(seed)
    env = {"MOCAP_LEASE_S": str(lease_s), "MOCAP_HEARTBEAT_S": "0.3", "MOCAP_PROGRESS_S": "0.2",
           "MOCAP_TEST_NO_HEARTBEATS": "0" if heartbeats else "1"}
    for i in range(jobs):
        body = long_job(frames=long_frames, particles=800, seed=i) if i % 20 == 0 else {
            **TINY_JOB, "seed": i}
        submit(backend, body, max_attempts=25)
    workers: list[subprocess.Popen[bytes]] = [procs.worker(backend, **env) for _ in range(3)]
    kill_times: dict[int, float] = {}
    next_kill = time.monotonic() + rng.uniform(1.5, 3.0)
    deadline = time.monotonic() + 240
    found: list[str] = []
    while time.monotonic() < deadline:
        left = backend.rows("SELECT count(*) FROM jobs WHERE status NOT IN "
                            "('succeeded', 'failed', 'cancelled')")[0][0]
        if left == 0:
            break
        # Kill a worker that holds a job (on a loaded machine a random one may still be
        # importing the engine, and the kills would miss every run).
        holding = _lease_holders(backend)
        holders = [w for w in workers if w.pid in holding]
        if len(kill_times) < kills and time.monotonic() >= next_kill and holders:
            victim = rng.choice(holders)
            workers.remove(victim)
            victim.send_signal(signal.SIGKILL)
            kill_times[victim.pid] = time.time()
            victim.wait(10)
            workers.append(procs.worker(backend, **env))
            next_kill = time.monotonic() + rng.uniform(0.5, 1.5)
        if stop_at_first_violation and (found := violations(backend, kill_times)):
            return found, left
        time.sleep(0.2)
    left = backend.rows("SELECT count(*) FROM jobs WHERE status <> 'succeeded'")[0][0]
    return violations(backend, kill_times), int(left)


@pytest.mark.slow
def test_chaos_every_job_finishes_once_without_overlap(clean: Backend, procs: Processes) -> None:
    # 120 jobs (6 of them seconds long) and 8 kills: every kill still takes a running job
    found, unfinished = chaos(clean, procs, jobs=120, heartbeats=True, kills=8)
    assert found == []
    assert unfinished == 0
    assert clean.rows("SELECT count(*) FROM results") == [(120,)]
    assert clean.rows("SELECT count(*) FROM job_runs WHERE outcome = 'lost'")[0][0] >= 1


def test_chaos_without_heartbeats_is_caught(sqlite_backend: Backend, procs: Processes) -> None:
    sqlite_backend.reset()
    # Long jobs (seconds) and short leases: without renewal a long job is taken over while
    # it still runs, however fast the engine gets.
    found, _ = chaos(sqlite_backend, procs, jobs=40, heartbeats=False, kills=3, lease_s=0.5,
                     long_frames=4000, stop_at_first_violation=True)
    assert any("before run" in v for v in found), found
