"""Reading the CLI's printed tables back in tests."""

import re


def printed_table(text: str, first: str) -> tuple[list[str], list[list[str]]]:
    """The header cells and the rows of the table whose header starts with ``first``."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.split()[:1] == [first])
    header = re.split(r"\s{2,}", lines[start].strip())
    rows = []
    for line in lines[start + 1:]:
        cells = line.split()
        if not cells or not re.fullmatch(r"[0-9.]+|-", cells[0]):
            break
        rows.append(cells)
    return header, rows
