"""Contract (issue 13): every registered method on every 3D preset either runs and gives
finite estimates of shape (T, M, 3), or refuses with a ``SpecError`` (or the spec's validation
error) naming the offending field -- never another exception.

Runs are cut short (20 frames; the gait trial's explicit positions cut to frames 50-69, where
every marker has a recorded position at the first frame to start from) with 50 particles, so
the whole grid stays within a few seconds.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from engine import RunSpec, run
from engine.errors import SpecError
from engine.filters import FILTERS
from engine.run import check_runnable
from engine.spec import method_fields_in

PRESETS_3D = ("lab-8-cams", "lab-8-cams-occluded", "seed-cube-3d", "gait-lab")
FRAMES = 20
GAIT_START = 50
PARTICLES = 50
REFUSED = {"grid": "filter.method"}
"""Methods that refuse a 3D scene, and the field their SpecError names (the point-mass grid
filter is one-dimensional)."""
CRASHING: dict[str, str] = {}
"""Methods that crash today on 3D scenes, with the owner's open work (strict xfail)."""


@cache
def _scene(preset: str) -> dict[str, Any]:
    """The preset's scene cut to ``FRAMES`` frames (an explicit motion: its first positions)."""
    if preset != "gait-lab":
        return {"preset": preset, "frames": FRAMES}
    scene = RunSpec.model_validate({"scene": {"preset": preset}}).model_dump(mode="json")["scene"]
    positions = scene["motion"]["positions_m"]
    scene["motion"]["positions_m"] = positions[GAIT_START:GAIT_START + FRAMES]
    scene["frames"] = FRAMES
    return dict(scene)


def _cases() -> list[Any]:
    cases = []
    for preset in PRESETS_3D:
        for method in FILTERS:
            marks = [pytest.mark.xfail(strict=True, reason=CRASHING[method])] \
                if method in CRASHING else []
            cases.append(pytest.param(preset, method, marks=marks, id=f"{preset}-{method}"))
    return cases


@pytest.mark.parametrize(("preset", "method"), _cases())
def test_method_runs_or_names_the_field(preset: str, method: str) -> None:
    filter_spec: dict[str, Any] = {"method": method}
    if "particles" in method_fields_in(method, 3):
        filter_spec["particles"] = PARTICLES
    body = {"scene": _scene(preset), "filter": filter_spec, "seed": 1}
    try:
        result = run(RunSpec.model_validate(body))
    except SpecError as error:
        assert method in REFUSED, f"{method} refused {preset}: {error}"
        assert error.field == REFUSED[method] and error.message
        return
    except ValidationError as error:  # the spec's own validation: it names its location
        assert method in REFUSED, f"{method} refused {preset}: {error}"
        assert any(".".join(map(str, e["loc"])) for e in error.errors())
        return
    assert method not in REFUSED, f"{method} was expected to refuse a 3D scene"
    estimates = result.arrays["estimates_m"]
    markers = result.arrays["truth_m"].shape[1]
    assert estimates.shape == (FRAMES, markers, 3)
    assert np.isfinite(estimates).all()
    assert np.isfinite(result.arrays["errors_mm"][np.isfinite(
        result.arrays["truth_m"][..., 0])]).all()


@pytest.mark.parametrize(
    ("method", "smoother"),
    [(name, s) for name, record in sorted(FILTERS.items()) if name != "grid"
     for s in record.capabilities.any_smoothers],
)
def test_smoothers_by_dimension(method: str, smoother: str) -> None:
    """A smoother the method declares for 3D runs there (finite smoothed (T, M, 3)); one it
    declares only for planar scenes is refused before anything runs, naming filter.smoother
    (the rigid filter: particle smoothers in 2D, its own RTS on SE(3) in 3D)."""
    filter_spec: dict[str, Any] = {"method": method, "smoother": smoother}
    if "particles" in method_fields_in(method, 3):
        filter_spec["particles"] = PARTICLES
    spec = RunSpec.model_validate(
        {"scene": _scene("lab-8-cams"), "filter": filter_spec, "seed": 1})
    if smoother not in FILTERS[method].capabilities.smoothers_in(3):
        with pytest.raises(SpecError) as caught:
            check_runnable(spec)
        assert caught.value.field == "filter.smoother" and "3D" in caught.value.message
        return
    check_runnable(spec)
    smoothed = run(spec).arrays["smoothed_estimates_m"]
    assert smoothed.shape == (FRAMES, 8, 3) and np.isfinite(smoothed).all()
