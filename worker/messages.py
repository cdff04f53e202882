"""The messages on the pipe between a worker and its engine process (pickled dataclasses).

Worker to runner: ``Run`` (one job), ``Exit``. Runner to worker: ``Ready`` once, when the
engine is imported and its kernels are loaded; then for each ``Run`` some ``Progress`` and
one ending: ``Done``, ``Failed`` or ``Cancelled``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from store.queue import EncodedArrays


@dataclass(frozen=True)
class Run:
    """Run one job: its spec (JSON, validated again by the runner) within the work budget."""

    spec: dict[str, Any]
    max_work_units: int


@dataclass(frozen=True)
class Exit:
    """Exit (the worker is stopping)."""


@dataclass(frozen=True)
class Ready:
    """The engine is imported and its compiled kernels are loaded."""


@dataclass(frozen=True)
class Progress:
    """``done`` of ``total`` frames filtered."""

    done: int
    total: int

    @property
    def fraction(self) -> float:
        """Between 0 and 1."""
        return self.done / max(self.total, 1)


@dataclass(frozen=True)
class Done:
    """The run succeeded: its summary and its arrays, already encoded for storage."""

    summary: dict[str, Any]
    arrays: EncodedArrays


@dataclass(frozen=True)
class Failed:
    """The run failed deterministically (the same spec fails the same way)."""

    message: str


@dataclass(frozen=True)
class Cancelled:
    """The run stopped between frames because it was asked to (or its worker is gone)."""


ToRunner = Run | Exit
FromRunner = Ready | Progress | Done | Failed | Cancelled
