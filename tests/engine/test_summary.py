"""The typed result (issue 12 item 4): ``RunSummary`` / ``MarkerStats`` round-trip through
JSON, carry the per-radius values under the flat names users see and the smoothed statistics
as a nested object, and read summaries stored before they existed."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from engine import RunSpec, run
from engine.result import RunResult
from engine.summary import ErrorStats, MarkerStats, RunSummary, flat_name

SMOOTHED_SPEC: dict[str, Any] = {
    "scene": {"preset": "corridor-5-cams", "frames": 30},
    "filter": {"particles": 200, "smoother": "ffbsi", "smoother_trajectories": 20},
    "seed": 3,
    "radii_mm": [50, 100, 12.5],
    "cloud_particles": 0,
}


@pytest.fixture(scope="module")
def smoothed() -> RunResult:
    return run(RunSpec.model_validate(SMOOTHED_SPEC))


@pytest.fixture(scope="module")
def plain() -> RunResult:
    return run(RunSpec.model_validate({**SMOOTHED_SPEC, "filter": {"particles": 200}}))


def legacy(summary: dict[str, Any]) -> dict[str, Any]:
    """A summary as stored before the typed model: flat ``smoothed_*`` keys, and none of the
    fields added since the first results (observability, consistency, PCRB, rigid)."""
    old = {k: v for k, v in summary.items() if k not in (
        "observable_holds", "observability_violations", "min_crossing_angle_deg",
        "inconsistent_frames", "inconsistent_frame_count", "consistency", "pcrb", "rigid")}
    rows = []
    for row in summary["markers"]:
        flat = {k: v for k, v in row.items() if k != "smoothed"}
        flat |= {f"smoothed_{k}": v for k, v in (row["smoothed"] or {}).items()}
        rows.append(flat)
    return old | {"markers": rows}


def test_the_summary_round_trips_through_json(smoothed: RunResult) -> None:
    text = json.dumps(smoothed.summary, allow_nan=False)
    back = RunSummary.model_validate_json(text)
    assert back == smoothed.run_summary
    assert back.to_json() == json.loads(text) == smoothed.summary
    assert smoothed.to_json(include_arrays=False) == smoothed.summary


def test_a_rigid_summary_round_trips_with_its_block() -> None:
    spec = {"scene": {"preset": "seed-cube", "frames": 20},
            "filter": {"method": "rigid", "particles": 200, "rigid_layout": "learned"},
            "seed": 1, "cloud_particles": 0}
    result = run(RunSpec.model_validate(spec))
    rigid = result.run_summary.rigid
    assert rigid is not None and rigid.rigid_layout == "learned" and rigid.layout
    assert rigid.accel_noise_m_s2 is not None
    assert rigid.accel_noise_m_s2.median <= rigid.accel_noise_m_s2.max
    assert any(row.samples > 0 for row in rigid.layout)
    text = json.dumps(result.summary, allow_nan=False)
    assert RunSummary.model_validate_json(text).to_json() == json.loads(text)


def test_per_radius_values_keep_their_flat_names(smoothed: RunResult) -> None:
    row = smoothed.summary["markers"][0]
    for radius in (50, 100, 12.5):
        assert f"p_within_{radius:g}mm" in row and f"posterior_mass_within_{radius:g}mm" in row
        assert f"p_within_{radius:g}mm" in row["smoothed"]
    assert not any(key.startswith("smoothed_") and key != "smoothed_pcrb_rmse_mm" for key in row)
    typed = smoothed.run_summary.markers[0]
    assert set(typed.p_within) == {50.0, 100.0, 12.5}
    errors = smoothed.arrays["errors_mm"][:, 0]
    for radius in (50.0, 100.0, 12.5):
        assert typed.p_within_at(radius) == float(np.mean(errors <= radius))
        assert row[flat_name("p_within", radius)] == typed.p_within[radius]


def test_a_result_with_a_smoother_has_the_nested_object(
    smoothed: RunResult, plain: RunResult
) -> None:
    errors = smoothed.arrays["smoothed_errors_mm"]
    for m, row in enumerate(smoothed.run_summary.markers):
        assert isinstance(row.smoothed, ErrorStats)
        e = errors[:, m]
        assert row.smoothed.mean_error_mm == float(e.mean())
        assert row.smoothed.max_error_mm == float(e.max())
        assert row.smoothed.rmse_mm == float(np.sqrt(np.mean(e * e)))
        assert row.smoothed.p_within_at(100) == float(np.mean(e <= 100))
        assert smoothed.summary["markers"][m]["smoothed"]["mean_error_mm"] == float(e.mean())
    assert all(row.smoothed is None for row in plain.run_summary.markers)
    assert all(row["smoothed"] is None for row in plain.summary["markers"])
    # The smoother changes nothing of the filtered statistics (same filter stream).
    assert [m.mean_error_mm for m in plain.run_summary.markers] == [
        m.mean_error_mm for m in smoothed.run_summary.markers
    ]


def test_a_summary_stored_before_the_model_still_reads(smoothed: RunResult) -> None:
    old = legacy(smoothed.summary)
    assert "smoothed_mean_error_mm" in old["markers"][0] and "pcrb" not in old
    typed = RunSummary.model_validate(json.loads(json.dumps(old)))
    for then, now in zip(typed.markers, smoothed.run_summary.markers, strict=True):
        assert then.smoothed == now.smoothed
        assert then.p_within == now.p_within
        assert then.posterior_mass_within == now.posterior_mass_within
        assert then.smoothed_pcrb_rmse_mm == now.smoothed_pcrb_rmse_mm
    assert typed.observable_holds is None and typed.consistency is None and typed.pcrb is None
    served = typed.to_json()
    assert served["markers"][0]["smoothed"] == smoothed.summary["markers"][0]["smoothed"]
    assert served["markers"][0]["p_within_100mm"] == smoothed.summary["markers"][0][
        "p_within_100mm"]


def test_the_json_schema_names_the_flat_fields() -> None:
    schema = RunSummary.model_json_schema(mode="serialization")
    marker = schema["$defs"]["MarkerStats"]
    assert "p_within" not in marker["properties"]
    assert "posterior_mass_within" not in marker["properties"]
    patterns = marker["patternProperties"]
    assert set(patterns) == {r"^p_within_[0-9.eE+-]+mm$",
                             r"^posterior_mass_within_[0-9.eE+-]+mm$"}
    assert "smoothed" in marker["properties"]
    assert "patternProperties" in schema["$defs"]["ErrorStats"]
    for name in ("markers", "hypothesis_holds", "observable_holds", "consistency", "rigid"):
        assert name in schema["properties"], name


def test_an_unknown_key_is_an_error_not_dropped(smoothed: RunResult) -> None:
    summary = json.loads(json.dumps(smoothed.summary))
    for where in (summary, summary["markers"][0], summary["markers"][0]["smoothed"],
                  summary["consistency"]):
        where["made_up_mm"] = 1.0
        with pytest.raises(ValidationError, match="made_up_mm"):
            RunSummary.model_validate(summary)
        del where["made_up_mm"]
    RunSummary.model_validate(summary)


def test_explicit_mappings_and_flat_names_agree() -> None:
    base = {"marker": 1, "mean_error_mm": 1.0, "std_error_mm": 0.0, "max_error_mm": 1.0,
            "rmse_mm": 1.0}
    flat = MarkerStats.model_validate(base | {"p_within_100mm": 0.5,
                                              "posterior_mass_within_100mm": 0.25})
    nested = MarkerStats(**base, p_within={100.0: 0.5}, posterior_mass_within={100.0: 0.25})
    assert flat == nested
    dumped = nested.model_dump(mode="json")
    assert dumped["p_within_100mm"] == 0.5 and dumped["posterior_mass_within_100mm"] == 0.25
    assert "p_within" not in dumped and dumped["smoothed"] is None
