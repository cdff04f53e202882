"""The README's shell examples, run as a new user pastes them (issue 11 item 15).

The quick start's and the Service section's ("Run it", with the command-line client) blocks
run in order in one bash, in the repository, against an API + worker started by the test on a
free port over a new SQLite database. What the test changes, and only that:

- ``make run`` (and the other blocks that start the service) is not pasted: the test runs the
  command ``make -n run PORT=<free port>`` prints, with ``MOCAP_DATABASE_URL`` on a scratch
  SQLite file, and checks that it prints the banner the README quotes;
- ``localhost:8000`` / ``127.0.0.1:8000`` in the commands become that port, and the client
  gets it from ``MOCAP_API_URL`` (which the README documents);
- the venv is not on ``PATH`` (the README activates it where it needs ``python``).

Every command must exit 0 and print every ``# ->`` text under it (see tests/docs/readme.py).
The engine section's ``python -m engine run`` examples run one by one in a scratch folder
holding ``examples/``, with the venv's python first on ``PATH`` (the README's "after ``make
setup``").
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shlex
import signal
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from tests.docs.readme import (
    README,
    REPO,
    Block,
    Command,
    blocks,
    report,
    run_in_one_shell,
    section_blocks,
)
from tests.service.fixtures import free_port, wait_for

SECTIONS = ("Quick start", "Run it")  # pasted in this order
VENV_BIN = Path(sys.executable).parent
MARKDOWN = README.read_text()


def _tested_blocks() -> list[Block]:
    return [block for title in SECTIONS for block in section_blocks(MARKDOWN, title)]


def _engine_runs() -> list[Command]:
    pasted = {block.line for block in _tested_blocks()}
    return [command for block in blocks(MARKDOWN) if block.line not in pasted
            for command in block.commands if re.match(r"python -m engine run\b", command.text)]


def _user_env(**extra: str) -> dict[str, str]:
    """This environment without the project's settings and without the venv on PATH."""
    env = {key: value for key, value in os.environ.items()
           if not key.startswith("MOCAP_") and key not in ("VIRTUAL_ENV", "HOST", "PORT")}
    venv_bins = {str(VENV_BIN), str(REPO / ".venv" / "bin")}
    env["PATH"] = os.pathsep.join(
        entry for entry in env.get("PATH", "/usr/bin:/bin").split(os.pathsep)
        if entry.rstrip("/") not in venv_bins)
    return {**env, **extra}


@dataclass(frozen=True)
class Service:
    """The API + worker that ``make run`` would start."""

    url: str
    port: int
    banner: str


@pytest.fixture
def service(tmp_path: Path) -> Iterator[Service]:
    """What ``make run PORT=<free port>`` runs, on a new SQLite file; stopped with Ctrl-C."""
    port = free_port()
    planned = subprocess.run(["make", "-s", "-n", "run", f"PORT={port}"], cwd=REPO,
                             env=_user_env(), capture_output=True, text=True, check=True,
                             timeout=60)
    argv = shlex.split(planned.stdout.strip().splitlines()[-1])  # after setup's, if any
    assert Path(argv[0]).name.startswith("python") and argv[1:3] == ["-m", "api"], argv
    log_path = tmp_path / "make-run.log"
    env = _user_env(MOCAP_DATABASE_URL=f"sqlite:///{tmp_path / 'readme.sqlite'}")
    with log_path.open("wb") as log:
        process = subprocess.Popen([sys.executable, *argv[1:]], cwd=REPO, env=env, stdout=log,
                                   stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"

    def up() -> bool:
        if process.poll() is not None:
            pytest.fail(f"the API exited with {process.returncode}: {log_path.read_text()}")
        try:
            return httpx.get(url + "/health", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    try:
        wait_for(up, 90, 0.1)
        banner = [line for line in log_path.read_text().splitlines()
                  if line.startswith("mocap-pf API on")]
        assert banner, log_path.read_text()
        yield Service(url, port, banner[0])
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGINT)  # Ctrl-C: the API stops, the worker drains
        try:
            process.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(10)


def _normal(text: str) -> str:
    return " ".join(text.split())


def test_the_readme_sections_have_examples_to_paste() -> None:
    for title in SECTIONS:
        found = section_blocks(MARKDOWN, title)
        assert any(block.long_running and block.commands[0].text.startswith("make run")
                   for block in found), f"{title}: the `make run` block the test stands in for"
        pasted = [block for block in found if not block.long_running]
        assert pasted, f"{title}: no block to paste"
        for block in pasted:  # each says what it prints, so the test can check it
            assert any(command.expected for command in block.commands), (
                f"README line {block.line}: a block without a '# ->' line")


def test_quick_start_and_service_examples_work_when_pasted_in_order(
    service: Service, tmp_path: Path
) -> None:
    banners = re.findall(r"prints `(mocap-pf API on [^`]+)`", MARKDOWN)
    assert banners, "the README says what `make run` prints"
    for banner in banners:
        quoted = _normal(banner.replace(":8000", f":{service.port}"))
        assert _normal(service.banner).startswith(quoted), (service.banner, banner)

    commands = [command for block in _tested_blocks() if not block.long_running
                for command in block.commands]
    address = f"127.0.0.1:{service.port}"
    outcomes = run_in_one_shell(
        commands, cwd=REPO, env=_user_env(MOCAP_API_URL=service.url),
        substitutions={"localhost:8000": address, "127.0.0.1:8000": address}, timeout_s=300)
    assert len(outcomes) == len(commands)
    failed = report(outcomes)
    assert not failed, failed

    # The pasted jobs are all there and succeeded: the ids the README names are the real ones.
    jobs = httpx.get(service.url + "/jobs", params={"limit": 100}).json()["items"]
    named = {int(n) for n in re.findall(r"/jobs/(\d+)", " ".join(c.text for c in commands))}
    statuses = {job["id"]: job["status"] for job in jobs}
    assert named <= set(statuses), (named, statuses)
    assert set(statuses.values()) == {"succeeded"}, statuses


ENGINE_RUNS = _engine_runs()


def test_the_engine_section_has_run_examples() -> None:
    assert ENGINE_RUNS, "no `python -m engine run` example outside the pasted sections"


@pytest.mark.parametrize("command", ENGINE_RUNS, ids=lambda c: f"README-line-{c.line}")
def test_engine_run_example(command: Command, tmp_path: Path) -> None:
    (tmp_path / "examples").symlink_to(REPO / "examples")
    env = _user_env(PATH=f"{VENV_BIN}{os.pathsep}{_user_env()['PATH']}")
    (outcome,) = run_in_one_shell([command], cwd=tmp_path, env=env, substitutions={},
                                  timeout_s=300)
    assert not outcome.problems(), report([outcome])
    # "`run` prints the per-marker table (ERM, ...) and the 2-camera hypothesis check"
    assert "ERM" in outcome.output and "hypothesis" in outcome.output, outcome.output
    written = re.search(r"--json +(\S+)", command.text)
    if written:  # "--json writes the full result with the API's field names"
        result = json.loads((tmp_path / written.group(1)).read_text())
        errors = [marker["mean_error_mm"] for marker in result["markers"]]
        assert errors and all(math.isfinite(error) for error in errors), errors
