"""engine.sweeps: the one dotted-path setter, the sweep expansion and the one aggregation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.sweeps import apply_overrides, expand, mean_std, set_path, sweep_points


def test_set_path_creates_objects_and_replaces_a_non_object() -> None:
    body: dict = {"scene": {"preset": "seed-cube"}, "filter": 3}
    set_path(body, "scene.noise_std_rad", 0.01)
    set_path(body, "filter.particles", 100)  # 3 is not an object: replaced
    assert body == {"scene": {"preset": "seed-cube", "noise_std_rad": 0.01},
                    "filter": {"particles": 100}}


def test_apply_overrides_copies_deeply() -> None:
    base = {"scene": {"preset": "seed-cube", "body": {"edge_m": 2.0}}, "filter": {"particles": 10}}
    value = {"edge_m": 1.0}
    spec = apply_overrides(base, {"filter.particles": 50, "scene.body": value, "seed": 3})
    assert spec == {"scene": {"preset": "seed-cube", "body": {"edge_m": 1.0}},
                    "filter": {"particles": 50}, "seed": 3}
    spec["scene"]["body"]["edge_m"] = 9.0
    assert value == {"edge_m": 1.0}
    assert base == {"scene": {"preset": "seed-cube", "body": {"edge_m": 2.0}},
                    "filter": {"particles": 10}}


def test_expand_is_the_product_in_key_order_with_seeds_per_repeat() -> None:
    jobs = expand({"seed": 7, "filter": {}}, {"a.x": [1, 2], "b": ["u", "v", "w"]}, 2)
    assert [j.params for j in jobs[::2]] == sweep_points({"a.x": [1, 2], "b": ["u", "v", "w"]})
    assert [(j.point, j.repeat, j.body["seed"]) for j in jobs[:4]] == [
        (0, 0, 7), (0, 1, 8), (1, 0, 7), (1, 1, 8)]
    assert jobs[5].body == {"seed": 8, "filter": {}, "a": {"x": 1}, "b": "w"}


def test_mean_std_is_the_sample_std_of_the_finite_values() -> None:
    mean, std = mean_std([1.0, 2.0, None, 4.0, math.nan, math.inf])
    assert mean == pytest.approx(7 / 3)
    assert std == pytest.approx(float(np.std([1.0, 2.0, 4.0], ddof=1)))
    assert std == pytest.approx(math.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2
                                           + (4 - 7 / 3) ** 2) / 2))
    assert mean_std([10.0, 20.0]) == (15.0, math.sqrt(50.0))  # n - 1 = 1, not n = 2
    assert mean_std([5.0]) == (5.0, None)  # one run: no spread to estimate
    assert mean_std([None, math.nan]) == (None, None)
    assert mean_std([3, 5]) == (4.0, math.sqrt(2.0))  # integer counts (frames) too
