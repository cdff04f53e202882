"""With the database unreachable: /health says so (503) and requests get a 503 problem. With a
database that can be read but not written (a full disk, a worker's failed writes): /health is
200 ``degraded`` and writes get a 503 problem."""

from __future__ import annotations

import contextlib
import sqlite3
import time
from pathlib import Path

import httpx
import psycopg
import pytest
import sqlalchemy as sa

from store import queue
from store.db import Database
from store.health import LIVE_WORKER_S
from store.migrate import upgrade
from store.models import WORKERS
from tests.service.fixtures import TINY_JOB, Backend, Processes, free_port
from tests.service.storage import small_disk


def test_unreachable_database_is_503_not_500(procs: Processes) -> None:
    nowhere = Backend("postgresql", "postgresql+psycopg://nobody@127.0.0.1:1/none", None)  # type: ignore[arg-type]
    port = free_port()
    procs.spawn(["-m", "api", "--port", str(port), "--log-level", "warning"],
                {"MOCAP_DATABASE_URL": nowhere.url})
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        try:
            health = httpx.get(url + "/health", timeout=10)
            break
        except httpx.HTTPError:
            assert time.monotonic() < deadline, "the API did not start"
            time.sleep(0.2)
    assert health.status_code == 503
    assert health.json()["database"] is False
    for response in (httpx.get(url + "/jobs/1", timeout=10),
                     httpx.post(url + "/jobs", json=TINY_JOB, timeout=10)):
        assert response.status_code == 503
        assert response.headers["content-type"].startswith("application/problem+json")
        assert response.headers["retry-after"] == "5"


def test_full_disk_is_degraded_and_refuses_writes_with_503(
    tmp_path: Path, procs: Processes
) -> None:
    with small_disk(tmp_path / "disk") as disk:
        url = f"sqlite:///{disk.path / 'mocap.sqlite'}"
        db = Database(url)
        upgrade(db)
        api = procs.server(Backend("sqlite", url, db))
        accepted = httpx.post(api + "/jobs", json=TINY_JOB, timeout=30)
        assert accepted.status_code == 202
        ok = httpx.get(api + "/health", timeout=30)
        assert ok.status_code == 200 and ok.json()["status"] == "ok"
        assert ok.json()["writable"] is True and ok.json()["write_errors"] == []
        with contextlib.closing(sqlite3.connect(disk.path / "mocap.sqlite", timeout=60)) as raw:
            assert raw.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()[0] == 0
        disk.fill()

        degraded = httpx.get(api + "/health", timeout=30)
        assert degraded.status_code == 200  # reads still work: monitor the status field
        body = degraded.json()
        assert body["status"] == "degraded" and body["database"] is True
        assert body["writable"] is False and body["queue_depth"] == 1
        (error,) = body["write_errors"]
        assert error["source"] == "api" and error["message"] == "database or disk is full"
        refused = httpx.post(api + "/jobs", json=TINY_JOB, timeout=30)
        assert refused.status_code == 503
        assert refused.headers["content-type"].startswith("application/problem+json")
        assert refused.headers["retry-after"] == "5"
        assert httpx.get(api + "/jobs/1", timeout=30).json()["status"] == "queued"

        disk.free()
        recovered = httpx.get(api + "/health", timeout=30).json()
        assert recovered["status"] == "ok" and recovered["writable"] is True
        assert httpx.post(api + "/jobs", json=TINY_JOB, timeout=30).status_code == 202
        procs.stop_all()
        db.dispose()


def test_a_live_workers_reported_write_error_is_degraded(clean: Backend, api: httpx.Client) -> None:
    at = time.time()
    queue.worker_seen(clean.db, "w-full", "host", 1, at,
                      queue.WriteError("w-full", "database or disk is full", at - 2))
    queue.worker_seen(clean.db, "w-fine", "host", 2, at)
    body = api.get("/health").json()
    assert body["status"] == "degraded" and body["writable"] is True
    assert [(e["source"], e["message"]) for e in body["write_errors"]] == [
        ("w-full", "database or disk is full")]
    assert body["workers_seen_last_minute"] == 2

    queue.worker_seen(clean.db, "w-full", "host", 1, at)  # its writes work again
    body = api.get("/health").json()
    assert body["status"] == "ok" and body["write_errors"] == []

    queue.worker_seen(clean.db, "w-gone", "host", 3, at,
                      queue.WriteError("w-gone", "database or disk is full", at))
    with clean.db.writing() as connection:
        connection.execute(sa.update(WORKERS).where(WORKERS.c.id == "w-gone")
                           .values(seen_at=at - 2 * LIVE_WORKER_S))
    body = api.get("/health").json()
    assert body["status"] == "ok" and body["workers_seen_last_minute"] == 2


@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)
def test_read_only_postgresql_is_degraded_and_refuses_writes_with_503(
    clean: Backend, procs: Processes
) -> None:
    name = sa.engine.make_url(clean.url).database
    admin = psycopg.connect(clean.url.replace("postgresql+psycopg://", "postgresql://"),
                            autocommit=True)

    def read_only(on: bool) -> None:  # new sessions only: end the current ones
        admin.execute(f'ALTER DATABASE "{name}" SET default_transaction_read_only = '
                      f'{"on" if on else "off"}')
        admin.execute("SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                      "WHERE datname = %s AND pid <> pg_backend_pid()", (name,))

    api = procs.server(clean)
    try:
        read_only(True)
        degraded = httpx.get(api + "/health", timeout=30)
        assert degraded.status_code == 200
        body = degraded.json()
        assert body["status"] == "degraded" and body["writable"] is False
        assert "read-only transaction" in body["write_errors"][0]["message"]
        refused = httpx.post(api + "/jobs", json=TINY_JOB, timeout=30)
        assert refused.status_code == 503, refused.text
        assert refused.headers["content-type"].startswith("application/problem+json")
    finally:
        read_only(False)
        admin.close()
    assert httpx.get(api + "/health", timeout=30).json()["status"] == "ok"
    assert httpx.post(api + "/jobs", json=TINY_JOB, timeout=30).status_code == 202
