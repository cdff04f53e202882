"""Test-only switches, read from ``MOCAP_TEST_*`` environment variables. They are not
settings: production never sets them, and they exist only so that the tests can show that
they catch what the switch breaks.

- ``MOCAP_TEST_NO_HEARTBEATS=1``: workers do not renew their leases while running (the chaos
  test must then see jobs run twice).
- ``MOCAP_TEST_CLOCK_SKEW_S=S``: this process's clock (``store.queue.now``) runs ``S`` seconds
  ahead (negative: behind), as on a host whose clock is not synchronised. On PostgreSQL the
  queue's lease times come from the database's clock, so a skewed worker still respects
  every lease.
"""

from __future__ import annotations

import os
from functools import cache

NO_HEARTBEATS_VARIABLE = "MOCAP_TEST_NO_HEARTBEATS"
CLOCK_SKEW_VARIABLE = "MOCAP_TEST_CLOCK_SKEW_S"


@cache
def heartbeats_disabled() -> bool:
    """Whether this process must not renew leases (``MOCAP_TEST_NO_HEARTBEATS``)."""
    return os.environ.get(NO_HEARTBEATS_VARIABLE, "").strip().lower() in ("1", "true", "yes")


@cache
def clock_skew_s() -> float:
    """Seconds added to this process's clock (``MOCAP_TEST_CLOCK_SKEW_S``; 0 when unset)."""
    value = os.environ.get(CLOCK_SKEW_VARIABLE, "").strip()
    if not value:
        return 0.0
    try:
        return float(value)
    except ValueError:
        raise ValueError(f"{CLOCK_SKEW_VARIABLE}={value!r}: expected a number of seconds") from None
