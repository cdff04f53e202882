"""A run without a particle cloud has no effective sample size: its ``ess`` array is NaN
(null in JSON) wherever the result goes (the API's /ess series, the ESS figure), not the
filters' made-up constant (1000.0 for ekf and the 3D rigid filter, 1.0 for triangulate)."""

from __future__ import annotations

import numpy as np
import pytest

from engine import RunSpec, run
from engine.result import ran_particles, to_jsonable

LAB = {"preset": "lab-8-cams", "frames": 8}


@pytest.mark.parametrize("filter_", [
    {"method": "ekf"}, {"method": "rigid"}, {"method": "triangulate", "gap_fill": "spline"}])
def test_a_3d_run_without_particles_has_no_ess(filter_):
    result = run(RunSpec.model_validate({"scene": LAB, "filter": filter_, "seed": 0}))
    assert not ran_particles(result.run_summary)
    assert result.summary["particles"] is None
    assert np.isnan(result.arrays["ess"]).all() and result.arrays["ess"].shape == (8, 8)
    assert to_jsonable(result.arrays["ess"])[0] == [None] * 8
    assert result.arrays["degenerate"].dtype == np.bool_  # the other flags stay


def test_a_particle_run_keeps_its_ess():
    for scene in (LAB, {"preset": "seed-cube", "frames": 8}):
        result = run(RunSpec.model_validate({
            "scene": scene, "filter": {"method": "bootstrap", "particles": 64}, "seed": 0}))
        assert ran_particles(result.run_summary)
        ess = result.arrays["ess"]
        assert np.isfinite(ess).all() and (ess > 0).all() and (ess <= 64 + 1e-9).all()
