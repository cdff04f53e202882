"""Command-line client of the HTTP API.

    python -m api.client submit spec.json [--wait [--json]]
    python -m api.client batch sweep.json [--wait] [--format csv]
    python -m api.client result ID [--series errors|occlusions|trajectories|ess] [--format csv]
    python -m api.client status ID
    python -m api.client cancel-batch ID

``--url`` (or ``MOCAP_API_URL``, default http://127.0.0.1:8000) and ``--token`` (or
``MOCAP_API_TOKEN``) pick the server. Waiting shows a progress bar on stderr; ``submit --wait``
then prints the per-marker table and the hypothesis checks that ``python -m engine run``
prints (``--json``: the raw result). A job that did not succeed exits 1; every error (a bad
argument, an unreadable file, a problem answer, an unreachable server) exits 2 with one line
on stderr; a closed stdout (``| head``) ends the output quietly, as ``cat`` does.

The client is an HTTP client: it imports httpx, tqdm and the standard library only. The
engine (numba, scipy, ezc3d: seconds of imports) is imported when ``submit --wait`` prints
the engine's table (``engine.cli.print_run_summary``), and only then.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, NoReturn

import httpx
from tqdm import tqdm

TERMINAL = ("succeeded", "failed", "cancelled")


# engine.cli's command-line conventions (one-line errors, 141 on a closed pipe, 130 on
# Ctrl-C), repeated here because importing anything from the engine package loads the engine.
def one_line(text: str) -> str:
    """``text`` with its line breaks folded into '; ' (as ``engine.cli.one_line``)."""
    return "; ".join(part.strip() for part in str(text).splitlines() if part.strip())


class OneLineParser(argparse.ArgumentParser):
    """argparse reporting a bad argument as one line, exit status 2 (as
    ``engine.cli.OneLineParser``); ``--help`` still prints the full usage."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {one_line(message)}\n")


def closed_pipe() -> int:
    """stdout was closed early (`| head`): stop quietly, as cat does (141 = 128 + SIGPIPE);
    stdout goes to /dev/null so that the interpreter's final flush cannot complain."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 141


def interrupted() -> int:
    """Ctrl-C: one line, the shell's 130 (128 + SIGINT)."""
    print("interrupted", file=sys.stderr)
    return 130


class ClientError(Exception):
    """A problem answer or an unreachable server."""


def _check(response: httpx.Response) -> httpx.Response:
    if response.status_code >= 400:
        try:
            problem = response.json()
            detail = problem.get("detail") or problem.get("title")
        except ValueError:
            detail = response.text[:500]
        raise ClientError(f"{response.status_code} {response.reason_phrase}: {detail}")
    return response


def _load(path: str) -> Any:
    """The JSON in file ``path`` (``-``: stdin); a ClientError naming the file otherwise."""
    name = "stdin" if path == "-" else path
    try:
        data = sys.stdin.buffer.read() if path == "-" else Path(path).read_bytes()
    except OSError as error:
        raise ClientError(f"cannot read {name}: {error.strerror or error}") from None
    try:
        return json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as error:
        raise ClientError(f"{name} is not UTF-8 text ({error.reason} at byte {error.start})"
                          ) from None
    except json.JSONDecodeError as error:
        raise ClientError(f"{name} is not valid JSON: {error.msg} at line {error.lineno} "
                          f"column {error.colno}") from None
    except RecursionError:
        raise ClientError(f"{name} is not valid JSON here: nested too deeply") from None


def wait_job(client: httpx.Client, job_id: int, poll_s: float = 0.2) -> dict[str, Any]:
    """Poll a job with a progress bar (fraction of frames done) until it finishes."""
    with tqdm(total=100, desc=f"job {job_id}", unit="%", file=sys.stderr,
              bar_format="{l_bar}{bar}| {n:.0f}% [{elapsed}]") as bar:
        while True:
            job: dict[str, Any] = _check(client.get(f"/jobs/{job_id}")).json()
            bar.set_postfix_str(job["status"])
            bar.update(round(job["progress"] * 100) - bar.n)
            if job["status"] in TERMINAL:
                return job
            time.sleep(poll_s)


def wait_batch(client: httpx.Client, batch_id: int, poll_s: float = 0.5) -> dict[str, Any]:
    """Poll a batch with a progress bar (jobs finished) until every job has finished."""
    batch: dict[str, Any] = _check(client.get(f"/batches/{batch_id}")).json()
    with tqdm(total=batch["job_count"], desc=f"batch {batch_id}", unit="job",
              file=sys.stderr) as bar:
        while True:
            finished = sum(n for s, n in batch["counts"].items() if s in TERMINAL)
            bar.update(finished - bar.n)
            if batch["done"]:
                return batch
            time.sleep(poll_s)
            batch = _check(client.get(f"/batches/{batch_id}")).json()


def _print(data: Any) -> None:
    if isinstance(data, str):
        sys.stdout.write(data)
    else:
        json.dump(data, sys.stdout, indent=2)
        sys.stdout.write("\n")


def print_summary(job_id: int, result: dict[str, Any], dimension: int) -> None:
    """A finished job's result as ``python -m engine run`` prints it, after 'job ID (DD):'.
    ``dimension``: the scene's D (``GET /jobs/{id}/scene``); the header names what the method
    is there (``engine.cli.method_header``): a particle method with its resampling and
    particle count, a Kalman-family, rigid-in-3D or triangulation method by its kind, with
    no particle count."""
    from api.schemas import ResultOut  # the engine: loaded only to print its table
    from engine.cli import print_run_summary

    print(f"job {job_id} ({dimension}D): ", end="")
    print_run_summary(ResultOut.model_validate(result), dimension)


def run(args: argparse.Namespace) -> int:
    """Carry out one command."""
    headers = {"Authorization": f"Bearer {args.token}"} if args.token else {}
    with httpx.Client(base_url=args.url, headers=headers, timeout=60) as client:
        if args.command == "submit":
            extra = {"Idempotency-Key": args.idempotency_key} if args.idempotency_key else {}
            accepted = _check(client.post("/jobs", json=_load(args.spec), headers=extra)).json()
            if not args.wait:
                _print(accepted)
                return 0
            job = wait_job(client, accepted["id"])
            if job["status"] != "succeeded":
                print(one_line(f"job {job['id']} {job['status']}"
                               + (f": {job['error']}" if job.get("error") else "")),
                      file=sys.stderr)
                return 1
            result = _check(client.get(f"/jobs/{job['id']}/result")).json()
            if args.json:
                _print(result)
            else:
                scene = _check(client.get(f"/jobs/{job['id']}/scene")).json()
                print_summary(job["id"], result, int(scene["dimension"]))
            return 0
        if args.command == "batch":
            accepted = _check(client.post("/batches", json=_load(args.sweep))).json()
            if not args.wait:
                _print(accepted)
                return 0
            batch = wait_batch(client, accepted["id"])
            if args.format == "csv":
                _print(_check(client.get(f"/batches/{batch['id']}?format=csv")).text)
            else:
                _print(batch)
            return 0 if batch["counts"].get("succeeded", 0) == batch["job_count"] else 1
        if args.command == "status":
            _print(_check(client.get(f"/jobs/{args.id}")).json())
            return 0
        if args.command == "cancel-batch":
            _print(_check(client.post(f"/batches/{args.id}/cancel")).json())
            return 0
        # result
        path = f"/jobs/{args.id}/" + ("result" if args.series == "summary" else args.series)
        if args.format == "csv":
            if args.series == "summary":
                raise ClientError("the summary is JSON only; use --series for CSV")
            _print(_check(client.get(path, params={"format": "csv"})).text)
        else:
            _print(_check(client.get(path)).json())
        return 0


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = OneLineParser(prog="python -m api.client", description=__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--url", default=os.environ.get("MOCAP_API_URL", "http://127.0.0.1:8000"))
    parser.add_argument("--token", default=os.environ.get("MOCAP_API_TOKEN"))
    commands = parser.add_subparsers(dest="command", required=True)
    submit = commands.add_parser("submit", help="submit a job body (JSON file, - for stdin)")
    submit.add_argument("spec")
    submit.add_argument("--wait", action="store_true",
                        help="wait, then print the per-marker table and hypothesis checks")
    submit.add_argument("--json", action="store_true", help="with --wait: the raw result JSON")
    submit.add_argument("--idempotency-key")
    batch = commands.add_parser("batch", help="submit a batch {base, sweep, repeats}")
    batch.add_argument("sweep")
    batch.add_argument("--wait", action="store_true", help="wait and print the table")
    batch.add_argument("--format", choices=["json", "csv"], default="json")
    result = commands.add_parser("result", help="a finished job's summary or series")
    result.add_argument("id", type=int)
    result.add_argument("--series", default="summary",
                        choices=["summary", "errors", "occlusions", "trajectories", "ess"])
    result.add_argument("--format", choices=["json", "csv"], default="json")
    status = commands.add_parser("status", help="a job's status")
    status.add_argument("id", type=int)
    cancel = commands.add_parser("cancel-batch", help="cancel every unfinished job of a batch")
    cancel.add_argument("id", type=int)
    args = parser.parse_args(argv)
    try:
        code = run(args)
        sys.stdout.flush()
        return code
    except BrokenPipeError:
        return closed_pipe()
    except KeyboardInterrupt:
        return interrupted()
    except httpx.TransportError as error:
        return _report(f"cannot reach {args.url}: {type(error).__name__}: {error}")
    except json.JSONDecodeError as error:
        return _report(f"the server at {args.url} did not answer JSON ({error})")
    except Exception as error:  # a problem answer, a bad reply: one line, no traceback
        return _report(str(error) if isinstance(error, ClientError)
                       else f"{type(error).__name__}: {error}")


def _report(message: str) -> int:
    print(f"error: {one_line(message)}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
