"""What a worker knows about its database writes: the latest failure, and how long writes
have worked since (shared by the main loop and the heartbeat thread).

Two uses. The worker reports its latest failed write in its ``workers`` row (when that small
write gets through) so that ``/health`` says ``degraded``. And a worker puts other workers'
expired leases back in the queue only once its own writes have worked for a whole lease: a
lease that expired during a storage outage expired because nobody could renew it, and its
owner, alive and holding a finished result, gets that long to renew it and store the result.
"""

from __future__ import annotations

import threading
import time

from store.db import error_message
from store.queue import WriteError, now


class WriteHealth:
    """Thread-safe record of a worker's database writes."""

    def __init__(self, source: str) -> None:
        self.source = source
        self._lock = threading.Lock()
        self._error: WriteError | None = None
        # A new worker has seen no outage: its writes count as working since "ever".
        self._ok_since_s: float | None = float("-inf")
        self.reported: WriteError | None = None
        """The error the worker's row holds, as far as this worker knows (None: no error)."""

    def failed(self, error: BaseException) -> WriteError:
        """A write (or a read: the database was unreachable) failed."""
        with self._lock:
            self._error = WriteError(self.source, error_message(error), now())
            self._ok_since_s = None
            return self._error

    def succeeded(self, *, clears_error: bool) -> None:
        """A write went through. ``clears_error``: and nothing this worker still has to store
        is waiting (a small heartbeat getting through while a result cannot be stored does not
        clear the error)."""
        with self._lock:
            if self._ok_since_s is None:
                self._ok_since_s = time.monotonic()
            if clears_error:
                self._error = None

    @property
    def error(self) -> WriteError | None:
        """The latest failed write, until writes work again."""
        with self._lock:
            return self._error

    def working_for_s(self) -> float:
        """Seconds since writes last started working again (0 while they fail)."""
        with self._lock:
            return 0.0 if self._ok_since_s is None else time.monotonic() - self._ok_since_s
