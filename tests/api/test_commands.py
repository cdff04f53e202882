"""``python -m api migrate`` and ``python -m api --workers 1`` (the one-command setup)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import sqlalchemy as sa

from tests.service.fixtures import REPO, TINY_JOB, Backend, free_port, wait_for


def test_migrate_command(clean: Backend, tmp_path: Path) -> None:
    fresh = f"sqlite:///{tmp_path / 'fresh.sqlite'}"
    for url in (fresh, clean.url):  # a new database, then an up-to-date one
        done = subprocess.run([sys.executable, "-m", "api", "migrate"], cwd=REPO, timeout=120,
                              env={**os.environ, "MOCAP_DATABASE_URL": url},
                              capture_output=True, text=True, check=False)
        assert done.returncode == 0, done.stderr
        assert "migrated" in done.stdout
    engine = sa.create_engine(fresh)
    with engine.connect() as connection:
        assert connection.exec_driver_sql("SELECT version_num FROM alembic_version").all() == [
            ("0003",)]
    engine.dispose()


def test_api_with_a_worker_runs_jobs_and_stops_cleanly(tmp_path: Path) -> None:
    port = free_port()
    env = {**os.environ, "MOCAP_DATABASE_URL": f"sqlite:///{tmp_path / 'm.sqlite'}"}
    server = subprocess.Popen([sys.executable, "-m", "api", "--port", str(port), "--workers", "1"],
                              cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              start_new_session=True)
    try:
        assert server.stdout is not None
        assert f"http://127.0.0.1:{port}" in server.stdout.readline().decode()
        url = f"http://127.0.0.1:{port}"

        def up() -> bool:
            try:
                return httpx.get(url + "/health").status_code == 200
            except httpx.HTTPError:
                return False

        wait_for(up, 60)
        job_id = httpx.post(url + "/jobs", json=TINY_JOB).json()["id"]
        wait_for(lambda: httpx.get(f"{url}/jobs/{job_id}").json()["status"] == "succeeded", 60)
        engine = sa.create_engine(env["MOCAP_DATABASE_URL"])
        with engine.connect() as connection:
            assert connection.exec_driver_sql("SELECT count(*) FROM workers").scalar() == 1
        os.killpg(server.pid, signal.SIGINT)  # Ctrl-C
        assert server.wait(60) == 0

        def workers() -> int:
            with engine.connect() as connection:
                return int(connection.exec_driver_sql("SELECT count(*) FROM workers").scalar())

        wait_for(lambda: workers() == 0, 30)  # the worker drained and signed off
        engine.dispose()
    finally:
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGKILL)
