"""The job and batch bodies in ``examples/`` (issue 11 item 15): each is referenced by the
README, each is valid as the API validates it (every job of a batch included), and the job
example runs in the engine and tracks its target."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import pytest

from api.schemas import BatchBody, JobBody
from api.services import validate_job
from engine import RunSpec, run
from store.batches import expand
from store.settings import Settings
from tests.docs.readme import README, REPO

EXAMPLES = REPO / "examples"
FILES = sorted(EXAMPLES.glob("*.json"))


def _load(path: Path) -> dict[str, Any]:
    data = json.loads(path.read_text())
    assert isinstance(data, dict), f"{path.name}: a JSON object"
    return data


def _is_batch(data: dict[str, Any]) -> bool:
    return "base" in data


JOBS = [path for path in FILES if not _is_batch(_load(path))]
BATCHES = [path for path in FILES if _is_batch(_load(path))]


def test_the_readme_uses_every_example_and_every_example_it_uses_exists() -> None:
    assert JOBS and BATCHES
    named = {name.rstrip(".") for name in re.findall(r"\bexamples/([\w.-]+)", README.read_text())}
    present = {path.name for path in EXAMPLES.iterdir()}
    assert named - present == set(), "the README names examples that do not exist"
    assert present - named == set(), "examples the README does not mention"


@pytest.mark.parametrize("path", JOBS, ids=lambda p: p.name)
def test_job_example_is_valid(path: Path) -> None:
    body = JobBody.model_validate(_load(path))
    spec, units = validate_job(body.run_spec_input(), Settings())
    assert units > 0 and spec["scene"]["cameras"]


@pytest.mark.parametrize("path", BATCHES, ids=lambda p: p.name)
def test_batch_example_is_valid_in_every_job(path: Path) -> None:
    batch = BatchBody.model_validate(_load(path))
    base = batch.base.model_dump(mode="json", exclude_none=True)
    base.pop("name", None)
    jobs = expand(base, batch.sweep, batch.repeats)
    assert len(jobs) == math.prod(len(v) for v in batch.sweep.values()) * batch.repeats
    assert len(jobs) <= 10, "README examples stay small"
    seeds = set()
    for job in jobs:
        spec, _ = validate_job(job.body, Settings())
        seeds.add((job.point, spec["seed"]))
    assert len(seeds) == len(jobs)  # repeats differ


@pytest.mark.parametrize("path", JOBS, ids=lambda p: p.name)
def test_job_example_runs_and_tracks(path: Path) -> None:
    """What the README says of spec.json: the rigid filter follows the cube (worst marker's
    mean error under 100 mm; about 30 mm when written)."""
    spec = RunSpec.model_validate(JobBody.model_validate(_load(path)).run_spec_input())
    summary = run(spec).summary
    errors = [marker["mean_error_mm"] for marker in summary["markers"]]
    assert len(errors) == 8 and all(e is not None and e < 100 for e in errors), errors
