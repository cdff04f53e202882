"""One worker process: claim, run in the runner child, heartbeat, store, repeat."""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import random
import signal
import socket
import threading
import time
import uuid
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from types import FrameType

import sqlalchemy as sa

from store import queue
from store.db import Database, error_message, is_transient
from store.migrate import upgrade
from store.models import JOBS, JobStatus, RunOutcome
from store.settings import Settings
from store.testing import heartbeats_disabled
from worker.messages import Cancelled, Done, Exit, Failed, Progress, Ready, Run
from worker.runner import runner_main
from worker.storage import WriteHealth

log = logging.getLogger("worker")

STARTUP_S = 300.0
"""How long a new engine process may take to import the engine, load (on a fresh install:
compile) its kernels and say it is ready."""
STOP_GRACE_S = 30.0
"""How long a runner asked to stop may take to reach its next frame before it is killed."""
SEEN_EVERY_S = 5.0
"""An idle worker writes its row (seen, write error) and requeues expired leases this often
(at most every half lease)."""
RETRY_FIRST_S = 0.05
RETRY_MAX_S = 2.0
"""Backoff between retries of a run's end that the database did not take (doubling)."""
REPORT_EVERY_S = 1.0
"""How often a worker tries to write its latest write error into its row while writes fail."""


@dataclass(frozen=True)
class RunEnd:
    """How a run ended, as the worker will record it: the outcome, the failure's message
    (``FAILED``, ``CRASHED``), the result (``SUCCEEDED``)."""

    outcome: RunOutcome
    message: str = ""
    result: Done | None = None


@dataclass
class RunState:
    """What the heartbeat thread and the main loop share about the current run."""

    progress: float = 0.0
    cancel_requested: bool = False
    lease_lost: bool = False
    done: threading.Event = field(default_factory=threading.Event)


class RunnerError(Exception):
    """The engine process could not be started."""


class Runner:
    """The engine's child process (spawned, kept between jobs, replaced when killed)."""

    def __init__(self) -> None:
        self.context = multiprocessing.get_context("spawn")
        self.stop = self.context.Event()
        self.process: BaseProcess | None = None
        self.connection: Connection | None = None

    def ensure(self) -> Connection:
        """A live runner's connection, once it is ready (the engine imported)."""
        if self.process is None or not self.process.is_alive() or self.connection is None:
            self.kill()
            ours, theirs = self.context.Pipe()
            self.process = self.context.Process(
                target=runner_main, args=(theirs, self.stop, os.getpid()), daemon=True,
                name="mocap-runner",
            )
            self.process.start()
            theirs.close()
            self.connection = ours
            try:
                ready = ours.poll(STARTUP_S) and isinstance(ours.recv(), Ready)
            except (EOFError, OSError):
                ready = False
            if not ready:
                code = self.process.exitcode
                self.kill()
                raise RunnerError(f"the engine process did not start (exit code {code})")
        return self.connection

    def alive(self) -> bool:
        """Whether the child still runs."""
        return self.process is not None and self.process.is_alive()

    def exitcode(self) -> int | None:
        """The child's exit code, once it has exited."""
        return None if self.process is None else self.process.exitcode

    def kill(self) -> None:
        """Kill the child (SIGKILL) and forget it."""
        if self.process is not None:
            if self.process.is_alive():
                self.process.kill()
            self.process.join(5)
        if self.connection is not None:
            self.connection.close()
        self.process = None
        self.connection = None

    def close(self) -> None:
        """Ask the child to exit, then make sure it did."""
        if self.connection is not None and self.alive():
            with contextlib.suppress(OSError):
                self.connection.send(Exit())
            if self.process is not None:
                self.process.join(5)
        self.kill()


class Worker:
    """Claims and runs jobs until drained (SIGTERM/SIGINT) or ``max_jobs`` are done."""

    def __init__(self, settings: Settings, *, max_jobs: int | None = None) -> None:
        self.settings = settings
        self.db = Database(settings.database_url, busy_timeout_s=settings.sqlite_busy_timeout_s)
        # The heartbeat thread has its own engine (own connections), never waiting on ours.
        self.heartbeat_db = Database(settings.database_url,
                                     busy_timeout_s=settings.sqlite_busy_timeout_s)
        self.hostname = socket.gethostname()
        self.id = f"{self.hostname}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        self.started_at = queue.now()
        self.max_jobs = max_jobs
        self.draining = threading.Event()
        self.runner = Runner()
        self.state: RunState | None = None
        self._last_requeue = 0.0
        self._last_report = 0.0
        self.storage = WriteHealth(self.id)
        self.heartbeats = not heartbeats_disabled()
        """Renew leases while running (off only under the test-only MOCAP_TEST_NO_HEARTBEATS)."""

    # -- signals --------------------------------------------------------------------------
    def install_signal_handlers(self) -> None:
        """SIGTERM and SIGINT drain: finish or release the current job, then exit."""
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        log.info("worker %s: signal %d, draining", self.id, signum)
        self.draining.set()

    # -- main loop ------------------------------------------------------------------------
    def serve(self) -> int:
        """Run until drained; returns the number of jobs run."""
        done = 0
        if self.settings.auto_migrate and self.db.is_sqlite and not self._migrate():
            self.db.dispose()
            self.heartbeat_db.dispose()
            return done
        try:
            self.runner.ensure()  # start the engine process before the first claim
        except RunnerError:
            log.exception("the engine process did not start; retrying with the first job")
        failures = 0
        try:
            while not self.draining.is_set():
                try:
                    self._housekeeping()
                    lease = self._claim()
                    failures = 0
                except sa.exc.SQLAlchemyError as error:
                    failures += 1
                    self.storage.failed(error)
                    log.warning("database error (%s); retrying", error_message(error),
                                exc_info=not is_transient(error))
                    self._report_storage()
                    self.draining.wait(min(30.0, self.settings.poll_s * 2 ** min(failures, 16)))
                    continue
                self._report_storage()
                if lease is None:
                    self.draining.wait(self.settings.poll_s * random.uniform(0.5, 1.5))
                    continue
                self.execute(lease)
                done += 1
                if self.max_jobs is not None and done >= self.max_jobs:
                    break
        finally:
            self.runner.close()
            try:
                queue.worker_gone(self.db, self.id)
            except sa.exc.SQLAlchemyError:
                log.exception("could not deregister worker %s", self.id)
            self.db.dispose()
            self.heartbeat_db.dispose()
        return done

    def _migrate(self) -> bool:
        """Apply the migrations, waiting out a storage outage (a full disk at start must not
        make the worker crash in a loop); False when drained meanwhile."""
        delay_s = RETRY_FIRST_S
        while True:
            try:
                upgrade(self.db)
                return True
            except sa.exc.SQLAlchemyError as error:
                if not is_transient(error):
                    raise
                self.storage.failed(error)
                log.warning("cannot migrate the database (%s); retrying", error_message(error))
            if self.draining.wait(delay_s):
                return False
            delay_s = min(2 * delay_s, RETRY_MAX_S)

    def _housekeeping(self) -> None:
        at = time.monotonic()
        if at - self._last_requeue < min(SEEN_EVERY_S, self.settings.lease_s / 2):
            return
        self._last_requeue = at
        # A real row write (an UPDATE that matches nothing commits even on a full disk), so
        # it also tells whether writes work; it clears the row's write error, if any.
        queue.worker_seen(self.db, self.id, self.hostname, os.getpid(), self.started_at)
        self.storage.succeeded(clears_error=True)
        self.storage.reported = None
        # Leases that expired while nobody could write are left to their owners for a lease
        # after writes work again (see worker.storage).
        if self.storage.working_for_s() >= self.settings.lease_s:
            touched = queue.requeue_expired(self.db)
            if touched:
                log.info("requeued or failed %d job(s) with expired leases", touched)

    def _claim(self) -> queue.Lease | None:
        # A cheap read first, so idle workers do not take SQLite's write lock for nothing.
        with self.db.reading() as connection:
            waiting = connection.execute(
                sa.select(JOBS.c.id).where(JOBS.c.status == JobStatus.QUEUED).limit(1)
            ).first()
        if waiting is None:
            return None
        lease = queue.claim(self.db, self.id, self.settings.lease_s)
        if lease is not None:
            self.storage.succeeded(clears_error=True)
        return lease

    def _report_storage(self) -> None:
        """Write this worker's latest write error (or its end) into its row, when that differs
        from what the row holds; best effort (while nothing can be written, /health sees the
        outage through its own probe write)."""
        error = self.storage.error
        if error == self.storage.reported:
            return
        at = time.monotonic()
        if error is not None and at - self._last_report < REPORT_EVERY_S:
            return
        self._last_report = at
        try:
            queue.worker_seen(self.db, self.id, self.hostname, os.getpid(), self.started_at,
                              error)
        except sa.exc.SQLAlchemyError as failure:
            log.debug("could not report the write error: %s", error_message(failure))
            return
        self.storage.reported = error

    # -- one job --------------------------------------------------------------------------
    def execute(self, lease: queue.Lease) -> None:
        """Run one claimed job to its end: stored, failed, cancelled, released or lost."""
        state = RunState()
        self.state = state
        beat = threading.Thread(target=self._heartbeat, args=(lease, state), daemon=True,
                                name="heartbeat")
        beat.start()
        try:
            end = self._run(lease, state)
            # The heartbeat keeps renewing the lease until the run's end is stored.
            self._finish_with_retries(lease, state, end)
        finally:
            state.done.set()
            beat.join()
            self.state = None

    def _finish_with_retries(self, lease: queue.Lease, state: RunState, end: RunEnd) -> None:
        """Record the run's end. A transient database error (a full disk, a read-only or
        locked SQLite file, PostgreSQL unreachable) is retried with backoff for as long as it
        lasts: the outcome, a finished result included, stays in this process's memory, and
        the heartbeat thread renews the lease whenever a write gets through, so a storage
        outage costs the job neither its result nor an attempt. Every write is guarded by the
        lease owner and claim number: a retry after a commit whose answer was lost stores
        nothing twice, and once another worker has put the job back in the queue the write is
        rejected (the run ends as ``rejected`` or ``lost``). A write the database will always
        refuse (a value it cannot hold) fails the job with the reason instead."""
        delay_s = RETRY_FIRST_S
        failures = 0
        while True:
            try:
                self._finish(lease, state, end)
            except sa.exc.SQLAlchemyError as error:
                failures += 1
                self.storage.failed(error)
                if not is_transient(error):
                    if end.outcome == RunOutcome.FAILED:
                        log.exception("job %d: the database refused to record its end; its "
                                      "lease will expire", lease.job_id)
                        return
                    log.error("job %d: the database refused to store the run's end (%s): %s",
                              lease.job_id, end.outcome, error_message(error))
                    end = RunEnd(RunOutcome.FAILED,
                                 f"the run's end could not be stored: {error_message(error)}")
                    continue
                if failures == 1:
                    log.warning("job %d: the run's end (%s) could not be stored (%s); kept in "
                                "memory, retrying while the heartbeat holds the lease",
                                lease.job_id, end.outcome, error_message(error))
                self._report_storage()
                time.sleep(delay_s)
                delay_s = min(2 * delay_s, RETRY_MAX_S)
                continue
            if failures:
                log.info("job %d: its end was stored after %d failed writes", lease.job_id,
                         failures)
            self.storage.succeeded(clears_error=True)
            self._report_storage()
            return

    def _run(self, lease: queue.Lease, state: RunState) -> RunEnd:
        """Drive the runner until the run ends."""
        self.runner.stop.clear()
        try:
            connection = self.runner.ensure()
        except RunnerError as error:
            return RunEnd(RunOutcome.CRASHED, str(error))
        connection.send(Run(lease.spec, self.settings.max_work_units))
        started = time.monotonic()
        stop_asked_at: float | None = None
        why_stop: RunOutcome | None = None
        while True:
            try:
                ready = connection.poll(0.05)
                message = connection.recv() if ready else None
            except (EOFError, OSError):
                message = None
                if self.runner.process is not None:
                    self.runner.process.join(1)
            if isinstance(message, Progress):
                state.progress = message.fraction
                continue
            if isinstance(message, Done):
                return RunEnd(RunOutcome.SUCCEEDED, result=message)
            if isinstance(message, Failed):
                return RunEnd(RunOutcome.FAILED, message.message)
            if isinstance(message, Cancelled):
                return RunEnd(why_stop or RunOutcome.CANCELLED)
            if not self.runner.alive():
                code = self.runner.exitcode()
                self.runner.kill()
                if why_stop is not None:
                    return RunEnd(why_stop)
                return RunEnd(RunOutcome.CRASHED, f"the run's process died (exit code {code})")
            # Why to stop, in order of precedence.
            if stop_asked_at is None:
                if state.lease_lost:
                    why_stop = RunOutcome.LOST
                elif state.cancel_requested:
                    why_stop = RunOutcome.CANCELLED
                elif (self.draining.is_set()
                      and state.progress < self.settings.drain_finish_fraction):
                    why_stop = RunOutcome.RELEASED
                if why_stop is not None:
                    self.runner.stop.set()
                    stop_asked_at = time.monotonic()
            elif why_stop is not None and time.monotonic() - stop_asked_at > STOP_GRACE_S:
                self.runner.kill()
                return RunEnd(why_stop)
            if time.monotonic() - started > self.settings.job_timeout_s:
                self.runner.kill()
                return RunEnd(RunOutcome.FAILED, f"the run exceeded the time limit of "
                              f"{self.settings.job_timeout_s:g} s (MOCAP_JOB_TIMEOUT_S)")

    def _finish(self, lease: queue.Lease, state: RunState, end: RunEnd) -> None:
        outcome = end.outcome
        if state.lease_lost and outcome != RunOutcome.SUCCEEDED:
            outcome = RunOutcome.LOST
        if outcome == RunOutcome.SUCCEEDED and end.result is not None:
            if not queue.complete(self.db, lease, end.result.summary, end.result.arrays):
                log.warning("job %d: lease lost; result discarded", lease.job_id)
        elif outcome == RunOutcome.FAILED:
            queue.fail(self.db, lease, end.message)
        elif outcome == RunOutcome.CANCELLED:
            queue.mark_cancelled(self.db, lease)
        elif outcome == RunOutcome.RELEASED:
            queue.release(self.db, lease)
        elif outcome == RunOutcome.CRASHED:
            queue.retry_or_fail(self.db, lease, end.message)
        else:  # lost: another worker owns the job now; write nothing but the run's end
            queue.end_run(self.db, lease, RunOutcome.LOST)
        log.info("job %d attempt %d: %s", lease.job_id, lease.attempt, outcome)

    def _heartbeat(self, lease: queue.Lease, state: RunState) -> None:
        """Write progress every ``progress_s``; renew the lease every ``heartbeat_s`` (unless
        heartbeats are switched off for a test); notice cancellation and a lost lease."""
        settings = self.settings
        next_renewal = time.monotonic() + settings.heartbeat_s
        failures = 0
        while not state.done.wait(settings.progress_s):
            renew = self.heartbeats and time.monotonic() >= next_renewal
            try:
                answer = queue.touch(self.heartbeat_db, lease, progress=state.progress,
                                     lease_s=settings.lease_s if renew else None)
            except sa.exc.SQLAlchemyError as error:
                self.storage.failed(error)
                if not failures:
                    log.warning("job %d: heartbeat failed (%s); retrying every %g s",
                                lease.job_id, error_message(error), settings.progress_s)
                failures += 1
                continue
            if failures:
                log.info("job %d: heartbeat written again after %d failures", lease.job_id,
                         failures)
                failures = 0
            self.storage.succeeded(clears_error=False)
            if renew:
                next_renewal = time.monotonic() + settings.heartbeat_s
            if answer is None:
                state.lease_lost = True
                return
            if answer:
                state.cancel_requested = True
