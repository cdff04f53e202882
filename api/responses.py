"""OpenAPI documentation of the problem+json and CSV responses."""

from __future__ import annotations

from http import HTTPStatus
from typing import Any

from api.problems import PROBLEM_MEDIA_TYPE

PROBLEM_REF = {"$ref": "#/components/schemas/Problem"}


def problems(*codes: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` entries for problem+json answers."""
    return {code: {"description": HTTPStatus(code).phrase,
                   "content": {PROBLEM_MEDIA_TYPE: {"schema": PROBLEM_REF}}} for code in codes}


CSV_200: dict[int | str, dict[str, Any]] = {
    200: {"content": {"text/csv": {"schema": {"type": "string"}}},
          "description": "JSON, or CSV with `Accept: text/csv` or `?format=csv`."},
}
