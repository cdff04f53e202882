"""The child process that runs the engine, one job at a time, for a worker.

Keeping the engine out of the worker process makes cancellation and kill-on-timeout clean:
the worker can always kill this process without losing its own database state. The runner
stops between frames when asked (``stop``) or when its worker is gone (orphaned).
"""

from __future__ import annotations

import os
import signal
import time
from multiprocessing.connection import Connection
from multiprocessing.synchronize import Event

from worker.messages import Cancelled, Done, Failed, FromRunner, Progress, Ready, Run, ToRunner

PROGRESS_EVERY_S = 0.1


def runner_main(connection: Connection, stop: Event, parent_pid: int) -> None:
    """Serve ``Run`` requests until ``Exit`` or EOF (``worker.messages``).

    Says ``Ready`` once the engine is imported and its kernels loaded. Answers ``Progress``
    while running, then one of ``Done`` (arrays already encoded for storage), ``Cancelled``,
    ``Failed`` (deterministic: the same spec fails the same way)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the worker decides how to stop
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    from pydantic import ValidationError

    from engine import Cancelled as EngineCancelled
    from engine import SpecError, run, warm_up
    from engine.spec import stored_run_spec
    from store import recordings
    from store.arrays import encode_all
    from store.db import Database
    from store.settings import get_settings

    database: Database | None = None

    def repair_db() -> Database:
        """The database a repair job reads its recording from: the worker's own
        (``MOCAP_DATABASE_URL``, inherited by this process), opened on first use."""
        nonlocal database
        if database is None:
            settings = get_settings()
            database = Database(settings.database_url,
                                busy_timeout_s=settings.sqlite_busy_timeout_s)
        return database

    warm_up()  # the first job should not pay for loading the compiled kernels
    connection.send(Ready())  # imports done: run times start from here

    def orphaned() -> bool:
        return os.getppid() != parent_pid

    while True:
        try:
            message: ToRunner = connection.recv()
        except (EOFError, OSError):
            return
        if not isinstance(message, Run):
            return
        last = 0.0

        def progress(done: int, total: int) -> None:
            nonlocal last
            at = time.monotonic()
            if at - last >= PROGRESS_EVERY_S or done == total:
                last = at
                connection.send(Progress(done, total))

        def should_stop() -> bool:
            return stop.is_set() or orphaned()

        reply: FromRunner
        try:
            if "repair" in message.spec:  # a repair job (store.recordings): no frames
                reply = Done(*recordings.repair_job(repair_db(), message.spec))
            else:
                spec = stored_run_spec(message.spec)
                result = run(spec, progress=progress, should_stop=should_stop,
                             max_work_units=message.max_work_units)
                reply = Done(result.summary, encode_all(result.arrays))
        except EngineCancelled:
            reply = Cancelled()
        except (BrokenPipeError, EOFError):
            return
        except SpecError as error:
            reply = Failed(f"invalid spec: {error.field}: {error.message}")
        except ValidationError as error:
            reply = Failed(f"invalid spec: {error}")
        except Exception as error:  # deterministic engine failure (numerical, ...)
            reply = Failed(f"{type(error).__name__}: {error}")
        try:
            connection.send(reply)
        except (BrokenPipeError, OSError):
            return
