"""``python -m worker [--concurrency N]``: N worker processes on MOCAP_DATABASE_URL.

Each worker claims jobs from the database queue and runs them in a child process. SIGTERM
(or Ctrl-C) drains: a worker finishes its job if it is almost done, else stops it at its next
frame and gives it back to the queue, then exits.
"""

from __future__ import annotations

import argparse
import ctypes
import logging
import signal
import subprocess
import sys
import time
from types import FrameType

from store.settings import get_settings
from worker.loop import Worker

PR_SET_PDEATHSIG = 1


def _drain_when_parent_dies() -> None:
    """Linux: the child gets SIGTERM (drain) if the supervisor dies, even by SIGKILL."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def supervise(concurrency: int) -> int:
    """Run ``concurrency`` single workers as child processes; restart one that crashes;
    forward SIGTERM/SIGINT (drain) and wait for them."""
    command = [sys.executable, "-m", "worker", "--concurrency", "1"]

    def start() -> subprocess.Popen[bytes]:
        return subprocess.Popen(command, preexec_fn=_drain_when_parent_dies)

    children = [start() for _ in range(concurrency)]
    draining = False

    def forward(signum: int, _frame: FrameType | None) -> None:
        nonlocal draining
        draining = True
        for child in children:
            if child.poll() is None:
                child.send_signal(signal.SIGTERM)

    signal.signal(signal.SIGTERM, forward)
    signal.signal(signal.SIGINT, forward)
    while True:
        for i, child in enumerate(children):
            code = child.poll()
            if code is not None and code != 0 and not draining:
                logging.warning("worker %d exited with %d; restarting it", child.pid, code)
                children[i] = start()
        if all(child.poll() is not None for child in children):
            break
        time.sleep(0.5)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(prog="python -m worker", description=__doc__)
    parser.add_argument("--concurrency", type=int, default=1, help="worker processes (1)")
    parser.add_argument("--max-jobs", type=int, default=None,
                        help="exit after this many jobs (single worker only)")
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s %(name)s[%(process)d] %(levelname)s %(message)s")
    if args.concurrency > 1:
        return supervise(args.concurrency)
    worker = Worker(get_settings(), max_jobs=args.max_jobs)
    worker.install_signal_handlers()
    logging.getLogger("worker").info("worker %s serving %s", worker.id,
                                     worker.db.write.url.render_as_string(hide_password=True))
    worker.serve()
    return 0


if __name__ == "__main__":
    sys.exit(main())
