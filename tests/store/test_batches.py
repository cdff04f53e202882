"""Sweep expansion and aggregation (pure functions)."""

from __future__ import annotations

import math

from engine.summary import RunSummary
from store.batches import (
    aggregate,
    expand,
    point_indices,
    set_path,
    sweep_key_problem,
    sweep_points,
)


def test_set_path_creates_objects() -> None:
    body: dict = {"scene": {"preset": "seed-cube"}}
    set_path(body, "scene.noise_std_rad", 0.01)
    set_path(body, "filter.particles", 100)
    assert body == {"scene": {"preset": "seed-cube", "noise_std_rad": 0.01},
                    "filter": {"particles": 100}}


def test_cartesian_product_times_repeats_with_distinct_seeds() -> None:
    base = {"scene": {"preset": "seed-cube"}, "filter": {"particles": 10}, "seed": 5}
    jobs = expand(base, {"filter.particles": [100, 200, 300], "scene.frames": [20, 30]}, 2)
    assert len(jobs) == 12
    assert sweep_points({"a": [1, 2], "b": [3]}) == [{"a": 1, "b": 3}, {"a": 2, "b": 3}]
    assert {(j.point, j.repeat) for j in jobs} == {(p, r) for p in range(6) for r in range(2)}
    for job in jobs:
        assert job.body["seed"] == 5 + job.repeat
        assert job.body["filter"]["particles"] == job.params["filter.particles"]
        assert job.body["scene"]["frames"] == job.params["scene.frames"]
    assert base == {"scene": {"preset": "seed-cube"}, "filter": {"particles": 10}, "seed": 5}


def _summary(error: float, p: float, runtime: float) -> RunSummary:
    return RunSummary.model_validate({
        "runtime_s": runtime, "hypothesis_holds": True, "hypothesis_violations": [],
        "markers": [{"marker": 1, "mean_error_mm": error, "std_error_mm": 0.0,
                     "max_error_mm": error, "rmse_mm": error, "p_within_100mm": p}]})


def test_aggregate_means_and_stds_across_repeats() -> None:
    points = [{"filter.particles": 100}, {"filter.particles": 200}]
    jobs = [(0, "succeeded", _summary(10.0, 0.5, 1.0)), (0, "succeeded", _summary(20.0, 0.7, 3.0)),
            (1, "succeeded", _summary(5.0, 0.9, 2.0)), (1, "failed", None)]
    rows = aggregate(points, jobs)
    assert rows[0]["params"] == {"filter.particles": 100}
    assert rows[0]["jobs"] == 2 and rows[0]["succeeded"] == 2
    marker = rows[0]["markers"][0]
    assert marker["mean_error_mm_mean"] == 15.0
    assert math.isclose(marker["mean_error_mm_std"], math.sqrt(50.0))
    assert math.isclose(marker["p_within_100mm_mean"], 0.6)
    assert rows[0]["runtime_s_mean"] == 2.0
    assert rows[1]["succeeded"] == 1 and rows[1]["markers"][0]["mean_error_mm_std"] is None


def test_a_swept_seed_still_differs_across_repeats() -> None:
    from store.batches import expand

    jobs = expand({"seed": 5}, {"seed": [1, 2]}, 3)
    assert [j.body["seed"] for j in jobs] == [1, 2, 3, 2, 3, 4]


def test_point_indices_follow_the_sweep_order() -> None:
    sweep = {"a": [1, 1, 2], "b": ["x", "y"], "c": [None]}
    for point, params in enumerate(sweep_points(sweep)):
        indices = point_indices(sweep, point)
        assert {key: sweep[key][i] for key, i in indices.items()} == params
    # A value that appears twice is told apart by its position, not its value.
    assert [point_indices(sweep, p)["a"] for p in range(6)] == [0, 0, 1, 1, 2, 2]


def test_sweep_keys_are_paths_that_do_not_overlap() -> None:
    keys = ["scene", "scene.frames", "filter.particles", "seed"]
    for key in ("", ".", "filter.", ".filter", "filter..particles", "filter.parti\x00cles",
                "seed.x"):
        problem = sweep_key_problem(key, [key])
        assert problem is not None and problem[0] == "sweep_path", key
    assert sweep_key_problem("scene.frames", keys) == (
        "sweep_overlap", 'overlaps the sweep key "scene", which replaces it')
    for key in ("scene", "filter.particles", "seed"):
        assert sweep_key_problem(key, keys) is None, key
    assert sweep_key_problem("scenery", ["scene", "scenery"]) is None
