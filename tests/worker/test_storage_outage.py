"""A storage outage while a job runs costs it neither its result nor an attempt: the worker
keeps the finished result in memory and stores it once the database takes writes again,
although its lease expired meanwhile and a second worker was there to requeue it; /health
says so during the outage. On SQLite the disk fills up (a tmpfs); on PostgreSQL the database
becomes unreachable (a TCP proxy between the service and PostgreSQL is stopped)."""

from __future__ import annotations

import contextlib
import socket
import sqlite3
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import sqlalchemy as sa

from engine import RunSpec, run
from store.db import Database
from store.migrate import upgrade
from tests.service.fixtures import (
    FAST_QUEUE_ENV,
    TINY_JOB,
    Backend,
    Processes,
    long_job,
    wait_for,
)
from tests.service.storage import SmallDisk, TcpProxy, small_disk
from tests.worker.support import assert_stored_equals, job, runs, submit

LEASE_S = float(FAST_QUEUE_ENV["MOCAP_LEASE_S"])
BODY = long_job(frames=1500)


@pytest.fixture
def disk(tmp_path: Path) -> Iterator[SmallDisk]:
    """A small tmpfs (torn down after ``procs``, which the tests request after it)."""
    with small_disk(tmp_path / "disk") as mounted:
        yield mounted


def _health(url: str) -> httpx.Response:
    return httpx.get(url + "/health", timeout=30)


def _logged(procs: Processes, text: str) -> bool:
    assert procs.logs is not None
    return any(text in path.read_text(errors="replace") for path in procs.logs.glob("*.log"))


def _lease_expired(backend: Backend, job_id: int) -> bool:
    (expires_at,), = backend.rows("SELECT lease_expires_at FROM jobs WHERE id = :j", j=job_id)
    return expires_at is not None and expires_at < time.time()


def _outage_mid_run(
    backend: Backend, service: Backend, procs: Processes, begin: Callable[[], None],
    end: Callable[[], None], during: Callable[[str, int], None],
) -> None:
    """Two workers and an API on ``service`` (``backend`` reads the same database directly);
    the outage begins while the job runs and ends once the run has finished, its result could
    not be stored and its lease has expired."""
    url = procs.server(service)
    workers = [procs.worker(service), procs.worker(service)]
    wait_for(lambda: backend.rows("SELECT count(*) FROM workers")[0][0] == len(workers), 120)
    job_id = submit(backend, BODY)
    wait_for(lambda: job(backend, job_id)["progress"] >= 0.1, 120)
    begin()
    during(url, job_id)
    clean_run = run(RunSpec.model_validate(BODY))  # meanwhile
    wait_for(lambda: _logged(
        procs, f"job {job_id}: the run's end (succeeded) could not be stored"), 120)
    wait_for(lambda: _lease_expired(backend, job_id), 3 * LEASE_S)
    time.sleep(LEASE_S)  # a second worker's requeue would be due by now
    assert job(backend, job_id)["status"] == "running"
    end()

    wait_for(lambda: job(backend, job_id)["status"] == "succeeded", 120)
    state = job(backend, job_id)
    assert state["attempts"] == 1 and state["claims"] == 1 and state["error"] is None
    assert [(r[0], r[1], r[3]) for r in runs(backend, job_id)] == [(1, 1, "succeeded")]
    assert_stored_equals(backend, job_id, clean_run)

    healthy: dict[str, Any] = wait_for(
        lambda: (body := _health(url).json())["status"] == "ok" and body, 30)
    assert healthy["writable"] is True and healthy["write_errors"] == []
    assert all(w.poll() is None for w in workers)


def test_sqlite_disk_full_mid_run(disk: SmallDisk, procs: Processes) -> None:
    url = f"sqlite:///{disk.path / 'mocap.sqlite'}"
    db = Database(url)
    upgrade(db)
    backend = Backend("sqlite", url, db)

    def begin() -> None:
        _empty_wal(disk.path / "mocap.sqlite")
        disk.fill()

    def during(api: str, job_id: int) -> None:
        degraded = wait_for(lambda: (r := _health(api)).json()["status"] == "degraded" and r, 30)
        assert degraded.status_code == 200
        body = degraded.json()
        assert body["database"] is True and body["writable"] is False
        assert body["write_errors"][0]["source"] == "api"
        assert "full" in body["write_errors"][0]["message"]
        refused = httpx.post(api + "/jobs", json=BODY, timeout=30)
        assert refused.status_code == 503, refused.text  # not committed: never a 202
        assert refused.headers["content-type"].startswith("application/problem+json")
        reading = httpx.get(f"{api}/jobs/{job_id}", timeout=30)  # reads work
        assert reading.status_code == 200 and reading.json()["status"] == "running"

    try:
        _outage_mid_run(backend, backend, procs, begin, disk.free, during)
    finally:
        db.dispose()


def _empty_wal(path: Path) -> None:
    """Checkpoint and truncate the WAL, so that every commit from now on needs new space (a
    WAL rewound after a checkpoint could take small writes on a full disk)."""
    with contextlib.closing(sqlite3.connect(path, timeout=60)) as raw:
        wait_for(lambda: raw.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()[0] == 0, 30)


@pytest.mark.skip(reason="not deterministic: how much of the tmpfs the WAL takes before the "
                  "worker's small error-report write decides whether that write gets through; the "
                  "reported-error path is covered by tests/api/test_database_down.py")
def test_sqlite_room_for_heartbeats_but_not_for_the_result(
    disk: SmallDisk, procs: Processes
) -> None:
    """The worker's heartbeats (and the API's probe) get through, its result does not: the
    worker reports its failed write in its row, /health names it."""
    path = disk.path / "mocap.sqlite"
    url = f"sqlite:///{path}"
    db = Database(url)
    upgrade(db)
    backend = Backend("sqlite", url, db)
    room_bytes = 256 * 1024
    try:
        api = procs.server(backend)
        procs.worker(backend, MOCAP_PROGRESS_S="1", MOCAP_HEARTBEAT_S="1")
        job_id = submit(backend, BODY)
        wait_for(lambda: job(backend, job_id)["progress"] >= 0.1, 120)
        _empty_wal(path)
        disk.fill(leave_bytes=room_bytes)
        clean_run = run(RunSpec.model_validate(BODY))  # meanwhile
        assert sum(a.nbytes for a in clean_run.arrays.values()) > 4 * room_bytes

        worker_id = socket.gethostname() + ":"

        def worker_reported() -> dict[str, Any] | None:
            body: dict[str, Any] = _health(api).json()
            return body if any(e["source"].startswith(worker_id)
                               for e in body["write_errors"]) else None
        body = wait_for(worker_reported, 120, every_s=1.0)
        # The API's own probe may fail too at that instant (the worker's retried result write
        # grows the WAL into the last free bytes, then rolls back), so it is not asserted here.
        assert body["status"] == "degraded"
        (error,) = [e for e in body["write_errors"] if e["source"] != "api"]
        assert error["source"].startswith(worker_id)  # the worker's id
        assert error["message"] == "database or disk is full"
        assert job(backend, job_id)["status"] == "running"
        assert not _lease_expired(backend, job_id)  # its heartbeats get through
        disk.free()

        wait_for(lambda: job(backend, job_id)["status"] == "succeeded", 120)
        state = job(backend, job_id)
        assert state["attempts"] == 1 and state["claims"] == 1 and state["error"] is None
        assert_stored_equals(backend, job_id, clean_run)
        healthy = wait_for(lambda: (b := _health(api).json())["status"] == "ok" and b, 30)
        assert healthy["write_errors"] == []
    finally:
        db.dispose()


@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)
def test_postgresql_unreachable_mid_run(clean: Backend, procs: Processes) -> None:
    parsed = sa.engine.make_url(clean.url)
    proxy = TcpProxy(parsed.host or "127.0.0.1", parsed.port or 5432)
    proxy.start()
    service = Backend(clean.name, parsed.set(host="127.0.0.1", port=proxy.port)
                      .render_as_string(hide_password=False), clean.db)

    def during(api: str, _job_id: int) -> None:
        down = _health(api)
        assert down.status_code == 503 and down.json()["status"] == "unavailable"

    try:
        _outage_mid_run(clean, service, procs, proxy.stop, proxy.start, during)
    finally:
        proxy.stop()


def test_a_worker_started_on_a_full_disk_waits_for_space(
    disk: SmallDisk, procs: Processes
) -> None:
    url = f"sqlite:///{disk.path / 'mocap.sqlite'}"
    disk.fill()
    worker = procs.worker(Backend("sqlite", url, None))  # type: ignore[arg-type]
    wait_for(lambda: _logged(procs, "cannot migrate the database (database or disk is full)"),
             60)
    assert worker.poll() is None  # waiting, not crashing in a loop
    disk.free()
    db = Database(url)
    try:
        upgrade(db)  # safe beside the worker's own migration
        backend = Backend("sqlite", url, db)
        job_id = submit(backend, TINY_JOB)
        wait_for(lambda: job(backend, job_id)["status"] == "succeeded", 120)
        assert job(backend, job_id)["attempts"] == 1
    finally:
        db.dispose()


def test_a_job_whose_worker_died_during_the_outage_runs_again_after_it(
    disk: SmallDisk, procs: Processes
) -> None:
    """The grace a lease gets after an outage is not forever: a dead worker's job is requeued
    (counted) once the survivors' writes have worked for a lease."""
    path = disk.path / "mocap.sqlite"
    url = f"sqlite:///{path}"
    db = Database(url)
    upgrade(db)
    backend = Backend("sqlite", url, db)
    try:
        workers = [procs.worker(backend), procs.worker(backend)]
        wait_for(lambda: backend.rows("SELECT count(*) FROM workers")[0][0] == 2, 120)
        job_id = submit(backend, BODY)
        wait_for(lambda: job(backend, job_id)["progress"] >= 0.1, 120)
        (owner,), = backend.rows("SELECT lease_owner FROM jobs WHERE id = :j", j=job_id)
        (holder,) = [w for w in workers if w.pid == int(owner.split(":")[1])]
        (survivor,) = [w for w in workers if w is not holder]
        _empty_wal(path)
        disk.fill()
        wait_for(lambda: _logged(procs, f"worker[{survivor.pid}] WARNING database error "
                                        "(database or disk is full)"), 30)
        holder.kill()
        holder.wait(10)
        wait_for(lambda: _lease_expired(backend, job_id), 3 * LEASE_S)
        disk.free()

        wait_for(lambda: job(backend, job_id)["status"] == "succeeded", 120)
        assert job(backend, job_id)["attempts"] == 2
        assert [(r[1], r[3]) for r in runs(backend, job_id)] == [(1, "lost"), (2, "succeeded")]
        assert runs(backend, job_id)[1][2].split(":")[1] == str(survivor.pid)
    finally:
        db.dispose()
