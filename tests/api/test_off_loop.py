"""A slow database query holds up its own request only: the API's database calls run off the
event loop (in the thread pool), so /health and other reads answer meanwhile.

The slow query is real: on PostgreSQL, a server whose ``search_path`` puts a ``gate`` schema
first reads ``jobs`` through a view that makes the first reader of one job wait on an advisory
lock the test holds (``pg_advisory_xact_lock_shared``). Other statements that scan that row
meanwhile pass (the first reader holds the gate's ticket), so only ``GET /jobs/{id}`` waits
for as long as the test wants; no timing is assumed, only the order of the answers.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Iterator
from typing import Any

import httpx
import psycopg
import pytest
import sqlalchemy as sa

from tests.service.fixtures import TINY_JOB, Backend, Processes, wait_for
from tests.worker.support import submit

LOCK = 7_301_001
"""The advisory lock the test holds while the slow request waits on it."""
TICKET = 7_301_002
"""Taken by the first transaction that reads the gated job: the one that waits."""


def _gate_sql(job_id: int) -> list[str]:
    return [
        "CREATE SCHEMA gate",
        f"""CREATE FUNCTION gate.pass(row_id integer) RETURNS boolean LANGUAGE plpgsql
            VOLATILE AS $$
            BEGIN
                IF row_id = {job_id} AND pg_try_advisory_xact_lock({TICKET}) THEN
                    PERFORM pg_advisory_xact_lock_shared({LOCK});
                END IF;
                RETURN true;
            END $$""",
        "CREATE VIEW gate.jobs AS SELECT * FROM public.jobs WHERE gate.pass(id)",
    ]


@pytest.fixture
def gated(clean: Backend) -> Iterator[tuple[Backend, int]]:
    """A job, and the backend as seen through the gate (its URL sets the search_path)."""
    job_id = submit(clean, TINY_JOB)
    with clean.db.writing() as connection:
        for statement in _gate_sql(job_id):
            connection.exec_driver_sql(statement)
    url = sa.engine.make_url(clean.url).update_query_dict(
        {"options": "-csearch_path=gate,public"})
    try:
        yield dataclasses.replace(clean, url=url.render_as_string(hide_password=False)), job_id
    finally:
        with clean.db.writing() as connection:
            connection.exec_driver_sql("DROP SCHEMA IF EXISTS gate CASCADE")


def _waiting_on_the_lock(backend: Backend) -> bool:
    return bool(backend.rows(
        "SELECT 1 FROM pg_locks WHERE locktype = 'advisory' AND NOT granted "
        "AND objid = :lock", lock=LOCK))


@pytest.mark.parametrize("backend", ["postgresql"], indirect=True)
def test_a_slow_query_does_not_stall_health_or_other_reads(
    gated: tuple[Backend, int], procs: Processes
) -> None:
    backend, job_id = gated
    base = procs.server(backend)
    answered: list[str] = []
    slow: dict[str, Any] = {}
    holder = psycopg.connect(backend.url.replace("postgresql+psycopg://", "postgresql://")
                             .split("?")[0], autocommit=True)
    try:
        holder.execute("SELECT pg_advisory_lock(%s)", (LOCK,))

        def read_the_gated_job() -> None:
            response = httpx.get(f"{base}/jobs/{job_id}", timeout=300)
            slow["response"] = response
            answered.append("slow job read")

        reader = threading.Thread(target=read_the_gated_job, daemon=True)
        reader.start()
        wait_for(lambda: _waiting_on_the_lock(backend), 60)  # its query is waiting now

        with httpx.Client(base_url=base, timeout=60) as client:
            try:
                health = client.get("/health")
                answered.append("health")
                listed = client.get("/jobs", params={"limit": 5})
                answered.append("list")
                presets = client.get("/presets")
                answered.append("presets")
            except httpx.TimeoutException:
                pytest.fail(f"no answer while GET /jobs/{job_id} waits on the database (after "
                            f"{answered or 'nothing'}): a database call blocks the event loop")
        assert health.status_code == 200 and health.json()["status"] == "ok"
        assert health.json()["queue_depth"] == 1
        assert listed.status_code == 200 and [j["id"] for j in listed.json()["items"]] == [job_id]
        assert presets.status_code == 200
        assert reader.is_alive() and _waiting_on_the_lock(backend)  # still held up
    finally:
        holder.execute("SELECT pg_advisory_unlock(%s)", (LOCK,))
        holder.close()
    reader.join(120)
    assert answered == ["health", "list", "presets", "slow job read"]
    assert slow["response"].status_code == 200
    assert slow["response"].json()["id"] == job_id
