"""``python -m api [--host H] [--port P] [--workers N]`` serves the API (uvicorn);
``python -m api migrate`` applies the migrations. Both read MOCAP_DATABASE_URL.

With ``--workers N`` it also starts ``python -m worker --concurrency N`` beside the server
(the one-command laptop setup); Ctrl-C stops both.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import signal
import subprocess
import sys

import uvicorn
from pydantic import ValidationError

from store.db import Database
from store.migrate import upgrade
from store.settings import ConfigurationError, get_settings

PR_SET_PDEATHSIG = 1


def _drain_when_parent_dies() -> None:
    """Linux: the workers get SIGTERM (drain) if this process dies, even by SIGKILL."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(prog="python -m api", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("command", nargs="?", choices=["serve", "migrate"], default="serve")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument("--workers", type=int, default=0,
                        help="also run this many worker processes (default 0)")
    parser.add_argument("--log-level", default="info")
    args = parser.parse_args(argv)
    try:
        settings = get_settings()
        settings.check_secrets()
    except ValidationError as error:  # a MOCAP_* variable that does not parse
        first = error.errors()[0]
        variable = "MOCAP_" + "_".join(str(p) for p in first["loc"]).upper()
        print(f"mocap-pf API: configuration error: {variable}: {first['msg']}", file=sys.stderr)
        return 2
    except ConfigurationError as error:
        print(f"mocap-pf API: configuration error: {error}", file=sys.stderr)
        return 2
    if args.command == "migrate":
        database = Database(settings.database_url)
        upgrade(database)
        database.dispose()
        print(f"migrated {database.write.url.render_as_string(hide_password=True)}")
        return 0

    worker: subprocess.Popen[bytes] | None = None
    if args.workers > 0:
        database = Database(settings.database_url)
        upgrade(database)  # before the workers poll
        database.dispose()
        worker = subprocess.Popen(
            [sys.executable, "-m", "worker", "--concurrency", str(args.workers)],
            start_new_session=True,  # Ctrl-C reaches it through us, after the server stops
            preexec_fn=_drain_when_parent_dies,
        )
    print(f"mocap-pf API on http://{args.host}:{args.port}  (docs: /docs)", flush=True)
    try:
        uvicorn.run("api.main:app", host=args.host, port=args.port, log_level=args.log_level)
    finally:
        if worker is not None:
            worker.send_signal(signal.SIGTERM)
            try:
                worker.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(worker.pid, signal.SIGKILL)
    return 0


if __name__ == "__main__":
    sys.exit(main())
