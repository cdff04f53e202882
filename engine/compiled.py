"""How the engine's hot loops are compiled: numba, with one set of options for every kernel.

The per-frame work of the particle filters (bearing likelihood, propagation, weighting,
resampling) is a few passes over ``(N, M)`` arrays. As numpy expressions each pass allocates
and re-reads its operands; compiled, they fuse into one loop per pass. ``bench/bench_engine.py``
measures what that buys (README, "Performance").

Options, and why:

- ``cache=True``: compiled code is kept in ``__pycache__`` beside the source, so a new process
  (a worker's engine child, the CLI) loads it instead of compiling again. The cache is keyed
  on the kernel's own file, so kernels call helpers from their own file only: an edit there
  recompiles everything that inlined it.
- ``error_model="numpy"``: a float division by zero gives inf/NaN as in numpy instead of
  raising; without it every division carries a branch that stops the loop vectoriser.
- ``fastmath``: only contraction into fused multiply-adds and division by multiplying with a
  reciprocal. Not ``nnan``/``ninf`` (NaN is the engine's "not observed" and must be testable),
  not ``nsz`` (the arctangent reads the sign of -0) and not ``reassoc``: sums keep their order,
  so results do not depend on how the compiler vectorised a loop.
- ``nogil=True``: a kernel releases the GIL, so a worker's heartbeat thread keeps running.

Random draws inside a kernel come from the numpy ``Generator`` passed to it: numba's Generator
support runs numpy's own algorithms on the same bit generator, so a kernel draws exactly the
numbers numpy would, in the same order, and leaves the Generator where numpy would
(``tests/engine/test_compiled.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])

FASTMATH = frozenset({"contract", "arcp"})

_OPTIONS: dict[str, Any] = {
    "cache": True,
    "nogil": True,
    "error_model": "numpy",
    "fastmath": set(FASTMATH),
}


def kernel(function: F) -> F:
    """Compile ``function`` with the engine's options (see the module docstring)."""
    compiled: F = numba.njit(**_OPTIONS)(function)
    return compiled


def inline_kernel(function: F) -> F:
    """Like ``kernel``, for a small scalar function inlined into its callers' loops."""
    compiled: F = numba.njit(inline="always", **_OPTIONS)(function)
    return compiled
