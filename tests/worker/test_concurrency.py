"""4 worker processes (``python -m worker --concurrency 4``), 120 small jobs: every job runs
exactly once and none is lost."""

from __future__ import annotations

import signal

from tests.service.fixtures import TINY_JOB, Backend, Processes, wait_for
from tests.worker.support import submit


def test_four_workers_run_every_job_exactly_once(clean: Backend, procs: Processes) -> None:
    jobs = 120
    ids = [submit(clean, {**TINY_JOB, "seed": i}) for i in range(jobs)]
    supervisor = procs.worker(clean, concurrency=4)

    def finished() -> bool:
        return clean.rows("SELECT count(*) FROM jobs WHERE status = 'succeeded'")[0][0] == jobs

    wait_for(finished, 240, every_s=0.5)
    runs = clean.rows("SELECT job_id, count(*), max(attempt) FROM job_runs GROUP BY job_id")
    assert sorted(r[0] for r in runs) == ids
    assert all(count == 1 and attempt == 1 for _, count, attempt in runs)
    assert clean.rows("SELECT count(*), count(DISTINCT job_id) FROM results") == [(jobs, jobs)]
    workers = clean.rows("SELECT count(DISTINCT worker_id) FROM job_runs")[0][0]
    assert workers == 4, "every worker process took part"
    assert clean.rows("SELECT count(*) FROM workers") == [(4,)]
    supervisor.send_signal(signal.SIGTERM)
    assert supervisor.wait(60) == 0
    assert clean.rows("SELECT count(*) FROM workers") == [(0,)]
