"""Service benchmark: prints numbers (no pass/fail).

- tiny-job overhead: submit -> claim -> run -> stored, minus the engine's own runtime, from
  the database's timestamps (created_at is the submit commit, finished_at the result commit);
- jobs per second with 1 and 2 workers on a 100-job sweep of small jobs;
- storing and serving the error series of a 50-marker x 10 000-frame result;
- GET /jobs/{id} latency p50/p99 under 50 concurrent clients;

each on SQLite and on PostgreSQL (a scratch database on MOCAP_TEST_POSTGRES_URL's server,
default postgresql://postgres@127.0.0.1:5432/test, dropped afterwards).

    python bench/bench_service.py [--backends sqlite postgresql] [--jobs 100]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psycopg
import sqlalchemy as sa

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from store import queue  # noqa: E402
from store.arrays import encode_all  # noqa: E402
from store.db import Database  # noqa: E402
from store.migrate import upgrade  # noqa: E402

TINY = {"scene": {"preset": "seed-cube", "frames": 20}, "filter": {"particles": 200}, "seed": 1}
SMALL = {"scene": {"preset": "seed-cube", "frames": 50}, "filter": {"particles": 500}, "seed": 1}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@contextmanager
def database(kind: str) -> Iterator[str]:
    """A fresh, migrated database URL."""
    if kind == "sqlite":
        with tempfile.TemporaryDirectory() as tmp:
            url = f"sqlite:///{tmp}/bench.db"
            db = Database(url)
            upgrade(db)
            db.dispose()
            yield url
        return
    admin_url = os.environ.get("MOCAP_TEST_POSTGRES_URL",
                               "postgresql://postgres@127.0.0.1:5432/test")
    name = f"mocap_bench_{uuid.uuid4().hex[:8]}"
    with psycopg.connect(admin_url.replace("+psycopg", ""), autocommit=True) as admin:
        admin.execute(f'CREATE DATABASE "{name}"')
        parsed = sa.engine.make_url(admin_url).set(drivername="postgresql+psycopg",
                                                   database=name)
        rendered = parsed.render_as_string(hide_password=False)
        db = Database(rendered)
        upgrade(db)
        db.dispose()
        try:
            yield rendered
        finally:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


class Service:
    """An API server and workers as subprocesses."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.env = {**os.environ, "MOCAP_DATABASE_URL": url, "PYTHONPATH": str(REPO)}
        self.processes: list[subprocess.Popen[bytes]] = []
        self.db = Database(url)

    def api(self) -> str:
        port = free_port()
        self.processes.append(subprocess.Popen(
            [sys.executable, "-m", "api", "--port", str(port), "--log-level", "warning"],
            cwd=REPO, env=self.env, start_new_session=True))
        base = f"http://127.0.0.1:{port}"
        for _ in range(600):
            try:
                if httpx.get(base + "/health").status_code == 200:
                    return base
            except httpx.HTTPError:
                time.sleep(0.1)
        raise RuntimeError("API did not start")

    def workers(self, n: int) -> None:
        for _ in range(n):
            self.processes.append(subprocess.Popen(
                [sys.executable, "-m", "worker", "--log-level", "WARNING"],
                cwd=REPO, env=self.env, start_new_session=True))
        deadline = time.monotonic() + 120
        while self.scalar("SELECT count(*) FROM workers") < n:
            if time.monotonic() > deadline:
                raise RuntimeError("workers did not start")
            time.sleep(0.1)

    def stop_workers(self) -> None:
        for process in self.processes[1:]:
            os.killpg(process.pid, signal.SIGTERM)
            process.wait(60)
        self.processes = self.processes[:1]
        with self.db.writing() as connection:
            connection.exec_driver_sql("DELETE FROM workers")

    def scalar(self, sql: str) -> Any:
        with self.db.reading() as connection:
            return connection.exec_driver_sql(sql).scalar()

    def close(self) -> None:
        for process in self.processes:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGTERM)
        for process in self.processes:
            process.wait(60)
        self.db.dispose()


def wait_done(service: Service, count: int) -> None:
    while service.scalar("SELECT count(*) FROM jobs WHERE status IN "
                         "('succeeded', 'failed', 'cancelled')") < count:
        time.sleep(0.02)


def tiny_overhead(service: Service, base: str, samples: int = 30) -> list[float]:
    """Per tiny job: (stored - submitted) - engine runtime, in ms. One job at a time."""
    out = []
    with httpx.Client(base_url=base) as client:
        for i in range(samples):
            job_id = client.post("/jobs", json={**TINY, "seed": i}).json()["id"]
            while client.get(f"/jobs/{job_id}").json()["status"] != "succeeded":
                time.sleep(0.005)
            created, finished = (float(v) for v in service.db.read.connect().exec_driver_sql(
                f"SELECT created_at, finished_at FROM jobs WHERE id = {int(job_id)}").one())
            runtime = client.get(f"/jobs/{job_id}/result").json()["runtime_s"]
            out.append((finished - created - runtime) * 1000)
    return out


def throughput(service: Service, base: str, workers: int, jobs: int) -> tuple[float, float]:
    """(jobs per second, mean engine runtime s) for a sweep of ``jobs`` small jobs."""
    service.workers(workers)
    with service.db.writing() as connection:
        before = connection.exec_driver_sql("SELECT count(*) FROM jobs").scalar() or 0
    started = time.time()
    response = httpx.post(base + "/batches", json={"base": SMALL, "repeats": jobs})
    assert response.status_code == 202, response.text
    wait_done(service, before + jobs)
    batch = response.json()["id"]
    last = service.scalar(f"SELECT max(finished_at) FROM jobs WHERE batch_id = {int(batch)}")
    runtimes = [float(r["runtime_s_mean"]) for r in httpx.get(
        f"{base}/batches/{batch}").json()["table"]]
    service.stop_workers()
    return jobs / (float(last) - started), statistics.mean(runtimes)


async def _one_client(host: str, port: int, path: str, requests: int,
                      latencies: list[float]) -> None:
    """A keep-alive HTTP/1.1 client on a raw socket: as little client CPU as possible, so
    that the numbers are the server's (client and server share this machine)."""
    reader, writer = await asyncio.open_connection(host, port)
    request = f"GET {path} HTTP/1.1\r\nHost: {host}\r\n\r\n".encode()
    try:
        for _ in range(requests):
            started = time.perf_counter()
            writer.write(request)
            head = await reader.readuntil(b"\r\n\r\n")
            assert head.startswith(b"HTTP/1.1 200"), head[:40]
            length = next(int(line.split(b":")[1]) for line in head.split(b"\r\n")
                          if line.lower().startswith(b"content-length:"))
            await reader.readexactly(length)
            latencies.append((time.perf_counter() - started) * 1000)
    finally:
        writer.close()


async def get_latencies(base: str, job_id: int, clients: int, requests: int) -> list[float]:
    """Latency (ms) of GET /jobs/{id} with ``clients`` concurrent keep-alive clients, each
    sending its next request as soon as the previous answer is in."""
    url = httpx.URL(base)
    host, port = str(url.host), int(url.port or 80)
    path = f"/jobs/{job_id}"
    warmup: list[float] = []
    await asyncio.gather(*(_one_client(host, port, path, 20, warmup) for _ in range(5)))
    latencies: list[float] = []
    await asyncio.gather(*(_one_client(host, port, path, requests, latencies)
                           for _ in range(clients)))
    return latencies


def large_result(service: Service, base: str, frames: int = 10_000, markers: int = 50,
                 cameras: int = 5) -> str:
    """Store a synthetic result of ``markers`` x ``frames`` (every array of a run, NaN where no
    truth) and time storing it and serving its error series."""
    rng = np.random.default_rng(0)
    t, m, c = frames, markers, cameras
    arrays = {
        "truth_m": rng.random((t, m, 2)), "estimates_m": rng.random((t, m, 2)),
        "covariances_m2": rng.random((t, m, 2, 2)), "errors_mm": rng.random((t, m)) * 100,
        "bearings_rad": rng.random((t, m, c)), "visible": rng.random((t, m, c)) < 0.8,
        "occluded": rng.random((t, m, c)) < 0.1, "cameras_not_seeing": rng.integers(0, c, (t, m)),
        "ess": rng.random((t, m)) * 1000, "resampled": rng.random((t, m)) < 0.5,
        "degenerate": np.zeros((t, m), dtype=bool), "posterior_mass": rng.random((1, t, m)),
        "cloud_frames": np.arange(0, t, 100), "cloud_m": rng.random((t // 100, 200, m, 2)),
    }
    arrays["errors_mm"][::10, 0] = np.nan
    job_id, _ = queue.submit(service.db, queue.NewJob(spec={}, work_units=0), max_attempts=1)
    lease = queue.claim(service.db, "bench", 60)
    assert lease is not None and lease.job_id == job_id
    started = time.perf_counter()
    encoded = encode_all(arrays)
    assert queue.complete(service.db, lease, {"markers": []}, encoded)
    stored_s = time.perf_counter() - started
    size_mb = sum(len(data) for _, _, data in encoded.values()) / 1e6
    timings = {}
    with httpx.Client(base_url=base, timeout=60) as client:
        for fmt in ("json", "csv"):
            samples = []
            for _ in range(3):
                t0 = time.perf_counter()
                response = client.get(f"/jobs/{job_id}/errors", params={"format": fmt})
                samples.append(time.perf_counter() - t0)
                assert response.status_code == 200
            timings[fmt] = statistics.median(samples)
    return (f"{markers} markers x {frames} frames: stored in {stored_s * 1000:.0f} ms "
            f"({size_mb:.1f} MB of arrays), GET /errors JSON {timings['json'] * 1000:.0f} ms, "
            f"CSV {timings['csv'] * 1000:.0f} ms")


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q / 100 * (len(ordered) - 1)))]


def bench(kind: str, jobs: int) -> None:
    with database(kind) as url:
        service = Service(url)
        try:
            base = service.api()
            service.workers(1)
            overhead = tiny_overhead(service, base)
            service.stop_workers()
            print(f"[{kind}] tiny-job overhead (submit->claim->run->stored minus engine time):"
                  f" median {statistics.median(overhead):.1f} ms, p90 {pct(overhead, 90):.1f} ms"
                  f" over {len(overhead)} jobs", flush=True)
            rates = {}
            for n in (1, 2):
                rate, runtime = throughput(service, base, n, jobs)
                rates[n] = rate
                print(f"[{kind}] {jobs}-job sweep, {n} worker(s): {rate:.1f} jobs/s "
                      f"(engine time {runtime * 1000:.0f} ms per job)", flush=True)
            print(f"[{kind}] speed-up 2 vs 1 workers: {rates[2] / rates[1]:.2f}x", flush=True)
            print(f"[{kind}] {large_result(service, base)}", flush=True)
            job_id = httpx.post(base + "/jobs", json=TINY).json()["id"]
            latencies = asyncio.run(get_latencies(base, job_id, clients=50, requests=40))
            print(f"[{kind}] GET /jobs/{{id}}, 50 concurrent clients, {len(latencies)} requests:"
                  f" p50 {pct(latencies, 50):.1f} ms, p99 {pct(latencies, 99):.1f} ms",
                  flush=True)
        finally:
            service.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--backends", nargs="+", default=["sqlite", "postgresql"],
                        choices=["sqlite", "postgresql"])
    parser.add_argument("--jobs", type=int, default=100)
    args = parser.parse_args()
    print(f"cpus: {os.cpu_count()}, load average: {os.getloadavg()[0]:.1f}")
    for kind in args.backends:
        bench(kind, args.jobs)


if __name__ == "__main__":
    main()
