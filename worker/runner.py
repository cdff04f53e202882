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
from typing import Any

PROGRESS_EVERY_S = 0.1


def runner_main(connection: Connection, stop: Event, parent_pid: int) -> None:
    """Serve ``("run", spec_json, max_work_units)`` requests until ``("exit",)`` or EOF.

    Says ``("ready",)`` once the engine is imported and its kernels loaded. Answers
    ``("progress", done, total)`` while running, then one of ``("done", summary, arrays)``
    (arrays already encoded for storage), ``("cancelled",)``, ``("failed", message)``
    (deterministic: the same spec fails the same way)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the worker decides how to stop
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    from pydantic import ValidationError

    from engine import Cancelled, RunSpec, SpecError, run, warm_up
    from store.arrays import encode_all

    warm_up()  # the first job should not pay for loading the compiled kernels
    connection.send(("ready",))  # imports done: run times start from here

    def orphaned() -> bool:
        return os.getppid() != parent_pid

    while True:
        try:
            message: tuple[Any, ...] = connection.recv()
        except (EOFError, OSError):
            return
        if message[0] != "run":
            return
        _, spec_json, max_work_units = message
        last = 0.0

        def progress(done: int, total: int) -> None:
            nonlocal last
            at = time.monotonic()
            if at - last >= PROGRESS_EVERY_S or done == total:
                last = at
                connection.send(("progress", done, total))

        def should_stop() -> bool:
            return stop.is_set() or orphaned()

        try:
            spec = RunSpec.model_validate(spec_json)
            result = run(spec, progress=progress, should_stop=should_stop,
                         max_work_units=max_work_units)
            reply: tuple[Any, ...] = ("done", result.summary, encode_all(result.arrays))
        except Cancelled:
            reply = ("cancelled",)
        except (BrokenPipeError, EOFError):
            return
        except SpecError as error:
            reply = ("failed", f"invalid spec: {error.field}: {error.message}")
        except ValidationError as error:
            reply = ("failed", f"invalid spec: {error}")
        except Exception as error:  # deterministic engine failure (numerical, ...)
            reply = ("failed", f"{type(error).__name__}: {error}")
        try:
            connection.send(reply)
        except (BrokenPipeError, OSError):
            return
