"""Read the README's shell examples and run them as a user pasting them would.

The README's fenced blocks are the source: nothing here copies a command. A block's commands
are its lines, a line ending in ``\\`` continuing onto the next; ``#`` lines are comments,
except ``# -> TEXT``, which says that the command above prints TEXT (a substring of its
output, stdout and stderr together). The commands of several blocks run in one ``bash``
process, in order, as pasted into one terminal: what a command sets (``. .venv/bin/activate``,
variables) holds for the next ones; each command's exit status and output are recorded
separately. Like an interactive shell, ``pipefail`` is off (``curl ... | head`` is fine).
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
EXPECT = "# -> "

_HEADING = re.compile(r"^(#{1,6}) +(.+?) *$")
_FENCE = "```"
# A command that runs until stopped (the service, the whole suite): the test starts the API
# and worker itself instead. `python -m api migrate` and `python -m api.client` do not match.
_LONG_RUNNING = re.compile(
    r"^(make +(run|test)\b|(\S*/)?python3? +-m +(api|worker)( +--|\s*$))")
_BEGIN = "@@readme-begin"
_END = "@@readme-end"


@dataclass(frozen=True)
class Command:
    """One pasted command and the texts the README says it prints."""

    text: str
    line: int
    expected: tuple[str, ...]


@dataclass(frozen=True)
class Block:
    """One fenced block of the README."""

    heading: str
    line: int
    commands: tuple[Command, ...]

    @property
    def long_running(self) -> bool:
        """Whether the block starts the service or the suite (run by hand, not pasted)."""
        return any(_LONG_RUNNING.match(command.text) for command in self.commands)


@dataclass(frozen=True)
class Outcome:
    """What one command did."""

    command: Command
    returncode: int | None  # None: it never finished (timeout, or bash died)
    output: str

    def problems(self) -> list[str]:
        """What differs from the README: a non-zero exit or an expected text missing."""
        found = []
        if self.returncode != 0:
            found.append(f"exit status {self.returncode}")
        found += [f"no {text!r} in the output" for text in self.command.expected
                  if text not in self.output]
        return found


def parse_commands(lines: Sequence[str], first_line: int) -> tuple[Command, ...]:
    """The commands of a block's lines (``first_line``: the README line of ``lines[0]``)."""
    commands: list[Command] = []
    current: list[str] = []
    start = 0
    for number, raw in enumerate(lines, first_line):
        line = raw.rstrip()
        if current:
            current.append(line)
        elif line.startswith(EXPECT):
            if not commands:
                raise ValueError(f"README line {number}: '# ->' before any command")
            last = commands[-1]
            commands[-1] = Command(last.text, last.line,
                                   (*last.expected, line.removeprefix(EXPECT)))
            continue
        elif not line.strip() or line.lstrip().startswith("#"):
            continue
        else:
            current, start = [line], number
        if not line.endswith("\\"):
            commands.append(Command("\n".join(current), start, ()))
            current = []
    if current:
        raise ValueError(f"README line {start}: the block ends inside a continued command")
    return tuple(commands)


def blocks(markdown: str) -> list[Block]:
    """Every fenced block, with the heading it sits under."""
    found: list[Block] = []
    heading = ""
    body: list[str] | None = None
    opened = 0
    for number, line in enumerate(markdown.splitlines(), 1):
        if body is not None:
            if line.strip() == _FENCE:
                found.append(Block(heading, opened, parse_commands(body, opened + 1)))
                body = None
            else:
                body.append(line)
        elif line.startswith(_FENCE):
            body, opened = [], number
        elif match := _HEADING.match(line):
            heading = match.group(2)
    if body is not None:
        raise ValueError(f"README line {opened}: unclosed code fence")
    return found


def section_blocks(markdown: str, title: str) -> list[Block]:
    """The blocks under the heading ``title`` (and its subheadings), up to the next heading of
    the same or a higher level."""
    first = last = 0
    level = 0
    fenced = False
    for number, line in enumerate(markdown.splitlines(), 1):
        if line.startswith(_FENCE):
            fenced = not fenced
        match = None if fenced else _HEADING.match(line)
        if match is None:
            continue
        depth = len(match.group(1))
        if level and depth <= level:
            last = number
            break
        if not level and match.group(2) == title:
            first, level = number, depth
    if not level:
        raise ValueError(f"README has no heading {title!r}")
    return [block for block in blocks(markdown)
            if block.line > first and (not last or block.line < last)]


def run_in_one_shell(commands: Sequence[Command], cwd: Path, env: Mapping[str, str],
                     substitutions: Mapping[str, str], timeout_s: float) -> list[Outcome]:
    """Run ``commands`` in order in one bash (``substitutions`` applied to their text); one
    outcome per command, those never reached or cut by the timeout with returncode None."""
    script = ["exec 2>&1"]
    for index, command in enumerate(commands):
        text = command.text
        for old, new in substitutions.items():
            text = text.replace(old, new)
        script += [f"printf '\\n{_BEGIN} {index}@@\\n'", text,
                   f"printf '\\n{_END} {index} %d@@\\n' \"$?\""]
    process = subprocess.Popen(["bash", "-c", "\n".join(script)], cwd=cwd, env=dict(env),
                               stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, start_new_session=True)
    try:
        raw, _ = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        raw, _ = process.communicate()
    output = raw.decode(errors="replace")
    outcomes = []
    for index, command in enumerate(commands):
        begin = output.find(f"\n{_BEGIN} {index}@@\n")
        if begin < 0:
            outcomes.append(Outcome(command, None, ""))
            continue
        begin = output.index("\n", begin + 1) + 1
        end = re.compile(rf"\n{_END} {index} (\d+)@@\n").search(output, begin)
        if end is None:
            outcomes.append(Outcome(command, None, output[begin:]))
        else:
            outcomes.append(Outcome(command, int(end.group(1)), output[begin:end.start()]))
    return outcomes


def report(outcomes: Sequence[Outcome]) -> str:
    """The failed commands, with their output, for an assertion message."""
    parts = []
    for outcome in outcomes:
        problems = outcome.problems()
        if problems:
            tail = outcome.output[-1500:]
            parts.append(f"README line {outcome.command.line}: {outcome.command.text}\n"
                         f"  {'; '.join(problems)}\n  output: {tail}")
    return "\n\n".join(parts)
