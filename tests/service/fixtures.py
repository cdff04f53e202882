"""Real components for the service tests: SQLite files, an isolated PostgreSQL database per
test session, uvicorn servers on free ports, worker subprocesses.

PostgreSQL: ``MOCAP_TEST_POSTGRES_URL`` (default ``postgresql+psycopg://postgres@127.0.0.1:5432/
test``, then user root). Unreachable: the PostgreSQL cases skip, except under ``CI=true``,
where they fail.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import psycopg
import pytest
import sqlalchemy as sa

from store.db import Database
from store.migrate import upgrade

REPO = Path(__file__).resolve().parents[2]
TINY_JOB: dict[str, Any] = {
    "scene": {"preset": "seed-cube", "frames": 20}, "filter": {"particles": 200}, "seed": 1,
}
TABLES = ["result_arrays", "results", "job_runs", "jobs", "batches", "workers"]

# Fast leases so that crash recovery takes seconds, not a minute.
FAST_QUEUE_ENV = {
    "MOCAP_LEASE_S": "3", "MOCAP_HEARTBEAT_S": "0.3", "MOCAP_PROGRESS_S": "0.2",
    "MOCAP_POLL_S": "0.05",
}


def long_job(frames: int = 2500, particles: int = 1000, seed: int = 7) -> dict[str, Any]:
    """A job that runs for seconds (about 5 s on this project's 2-core machines)."""
    return {"scene": {"preset": "seed-cube", "frames": frames},
            "filter": {"particles": particles}, "seed": seed}


def free_port() -> int:
    """A free localhost TCP port."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _admin_urls() -> list[str]:
    given = os.environ.get("MOCAP_TEST_POSTGRES_URL")
    if given:
        return [given]
    return [f"postgresql://{user}@127.0.0.1:5432/test" for user in ("postgres", "root")]


def _libpq(url: str) -> str:
    return url.replace("postgresql+psycopg://", "postgresql://")


@dataclass
class Backend:
    """A migrated database for one test session."""

    name: str
    url: str
    db: Database

    def reset(self) -> None:
        """Empty every table (ids restart)."""
        with self.db.writing() as connection:
            if self.db.is_sqlite:
                for table in TABLES:
                    connection.exec_driver_sql(f"DELETE FROM {table}")
            else:
                connection.exec_driver_sql(
                    f"TRUNCATE {', '.join(TABLES)} RESTART IDENTITY CASCADE")

    def rows(self, sql: str, **params: Any) -> list[Any]:
        """Rows of a query."""
        with self.db.reading() as connection:
            return list(connection.execute(sa.text(sql), params).all())


def _sqlite_backend(tmp: Path) -> Backend:
    url = f"sqlite:///{tmp / 'mocap-test.db'}"
    db = Database(url)
    upgrade(db)
    return Backend("sqlite", url, db)


@pytest.fixture(scope="session", params=["sqlite", "postgresql"])
def backend(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Backend]:
    """Each test using it runs on SQLite and on PostgreSQL."""
    if request.param == "sqlite":
        backend = _sqlite_backend(tmp_path_factory.mktemp("sqlite"))
        yield backend
        backend.db.dispose()
        return
    yield from _postgres_backend()


@pytest.fixture(scope="session")
def sqlite_backend(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Backend]:
    """SQLite only (for the tests too slow to run twice)."""
    backend = _sqlite_backend(tmp_path_factory.mktemp("sqlite-only"))
    yield backend
    backend.db.dispose()


def _postgres_backend() -> Iterator[Backend]:
    admin = None
    connected = ""
    errors = []
    for url in _admin_urls():
        try:
            admin = psycopg.connect(_libpq(url), autocommit=True, connect_timeout=5)
            connected = url
            break
        except psycopg.Error as error:
            errors.append(f"{url}: {error}")
    if admin is None:
        message = "PostgreSQL unreachable: " + "; ".join(errors)
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)
    name = f"mocap_test_{uuid.uuid4().hex[:12]}"
    admin.execute(f'CREATE DATABASE "{name}"')
    parsed = sa.engine.make_url(connected).set(drivername="postgresql+psycopg", database=name)
    url = parsed.render_as_string(hide_password=False)
    db = Database(url)
    try:
        upgrade(db)
        yield Backend("postgresql", url, db)
    finally:
        db.dispose()
        admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        admin.close()


@pytest.fixture
def clean(backend: Backend) -> Backend:
    """The backend, emptied."""
    backend.reset()
    return backend


@dataclass
class Processes:
    """Subprocesses started by a test (workers, servers), killed at its end."""

    started: list[subprocess.Popen[bytes]] = field(default_factory=list)
    logs: Path | None = None

    def spawn(self, args: list[str], env: dict[str, str]) -> subprocess.Popen[bytes]:
        full_env = {**os.environ, "PYTHONPATH": str(REPO), **env}
        log_dir = self.logs or Path("/tmp")
        log_path = log_dir / f"proc-{len(self.started)}-{uuid.uuid4().hex[:6]}.log"
        log = log_path.open("wb")
        process = subprocess.Popen([sys.executable, *args], cwd=REPO, env=full_env,
                                   stdout=log, stderr=subprocess.STDOUT,
                                   start_new_session=True)
        log.close()
        self.started.append(process)
        return process

    def worker(self, backend: Backend, concurrency: int = 1, **env: str) -> subprocess.Popen[bytes]:
        """``python -m worker`` on the backend (fast leases unless overridden)."""
        return self.spawn(["-m", "worker", "--concurrency", str(concurrency)],
                          {"MOCAP_DATABASE_URL": backend.url, **FAST_QUEUE_ENV, **env})

    def server(self, backend: Backend, **env: str) -> str:
        """``python -m api`` on a free port; its base URL once /health answers."""
        port = free_port()
        process = self.spawn(["-m", "api", "--port", str(port), "--log-level", "warning"],
                             {"MOCAP_DATABASE_URL": backend.url, **env})
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if process.poll() is not None:
                raise RuntimeError(f"the API exited with {process.returncode}")
            try:
                if httpx.get(url + "/health", timeout=2).status_code == 200:
                    return url
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        raise RuntimeError("the API did not start")

    def stop_all(self) -> None:
        for process in self.started:  # with its children (a supervisor's workers, runners)
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGKILL)
        for process in self.started:
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.wait(10)


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Processes]:
    """Start subprocesses; every one is killed when the test ends."""
    processes = Processes(logs=tmp_path)
    yield processes
    processes.stop_all()


def module_server(backend: Backend, logs: Path, **env: str) -> Iterator[str]:
    """The body of a module-scoped server fixture: a server over ``backend`` with ``env``
    (``yield from``), stopped when the module's tests are done."""
    processes = Processes(logs=logs)
    try:
        yield processes.server(backend, **env)
    finally:
        processes.stop_all()


def reset_client(backend: Backend, url: str) -> Iterator[httpx.Client]:
    """The body of a per-test client fixture on a module's server: the backend emptied first."""
    backend.reset()
    with httpx.Client(base_url=url, timeout=60) as http:
        yield http


@pytest.fixture(scope="session")
def session_procs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Processes]:
    """Subprocesses that live for the whole session (the shared API servers)."""
    processes = Processes(logs=tmp_path_factory.mktemp("servers"))
    yield processes
    processes.stop_all()


@pytest.fixture(scope="session")
def api_urls(session_procs: Processes) -> dict[str, str]:
    """One shared API server per backend database (keyed by its URL), started on first use."""
    return {}


@pytest.fixture
def api(
    clean: Backend, session_procs: Processes, api_urls: dict[str, str]
) -> Iterator[httpx.Client]:
    """An httpx client on a real uvicorn server over a clean backend."""
    if clean.url not in api_urls:  # by URL: a backend set up again is a new database
        api_urls[clean.url] = session_procs.server(clean)
    with httpx.Client(base_url=api_urls[clean.url], timeout=30) as client:
        yield client


def wait_for(predicate: Any, timeout_s: float = 60.0, every_s: float = 0.05) -> Any:
    """Poll until ``predicate()`` is truthy; its value. Fails the test on timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s} s waiting for {predicate}")
        time.sleep(every_s)


def wait_status(client: httpx.Client, job_id: int, statuses: tuple[str, ...] = (
        "succeeded", "failed", "cancelled"), timeout_s: float = 60.0) -> dict[str, Any]:
    """Poll GET /jobs/{id} until its status is one of ``statuses``."""
    def done() -> dict[str, Any] | None:
        body: dict[str, Any] = client.get(f"/jobs/{job_id}").json()
        return body if body["status"] in statuses else None
    result: dict[str, Any] = wait_for(done, timeout_s)
    return result


def job_status(backend: Backend, job_id: int) -> str:
    """A job's status, read from the database."""
    return str(backend.rows("SELECT status FROM jobs WHERE id = :i", i=job_id)[0][0])
