"""FilterSpec as a union of per-method models, discriminated by ``method`` (issue 12, point 3):
each method takes its own fields, a field it does not take is an error naming it, the JSON
schema is the union, the Literal names are the registries' keys, and a study or a sweep that
shares one base filter across methods sends each method only what it takes."""

from __future__ import annotations

import json
from typing import Any, get_args

import pytest
from pydantic import ValidationError

from engine.filters import FILTERS
from engine.methods import CAPABILITIES
from engine.motion_models import MOTION_MODELS
from engine.resampling import RESAMPLERS
from engine.spec import (
    DEFAULT_METHOD,
    FILTER_METHOD_SPECS,
    METHOD_FIELDS,
    METHODS,
    FilterSpec,
    ResamplerName,
    RunSpec,
    method_fields,
)
from engine.studies import STUDIES, check_study
from engine.sweeps import expand

SCENE = {"preset": "seed-cube", "frames": 20}
ALL_FIELDS = tuple(FilterSpec.model_fields)


def _errors(filt: dict[str, Any]) -> list[Any]:
    with pytest.raises(ValidationError) as info:
        RunSpec.model_validate({"scene": SCENE, "filter": filt})
    return info.value.errors()


def _a_value(field: str) -> Any:
    """A valid value of ``field`` (its default, or one where the default is null)."""
    default = FilterSpec.model_fields[field].get_default(call_default_factory=True)
    return {"prior_mean_m": [[0.0, 0.0]], "rigid_markers": [1, 2],
            "smoother_trajectories": 5}.get(field, default)


def test_the_literal_names_are_the_registries_keys() -> None:
    assert set(METHODS) == set(FILTERS) == set(CAPABILITIES) == set(FILTER_METHOD_SPECS)
    assert set(get_args(get_args(ResamplerName)[0])) == set(RESAMPLERS)
    motion_models = FilterSpec.model_json_schema()["$defs"]["BootstrapFilterSpec"][
        "properties"]["motion_model"]["enum"]
    assert set(motion_models) == set(MOTION_MODELS)


def test_a_body_without_method_validates_as_before() -> None:
    assert DEFAULT_METHOD == "bootstrap"
    spec = FilterSpec.model_validate({})
    assert spec == FilterSpec() and spec.method == "bootstrap"
    assert (spec.particles, spec.resampling, spec.motion_model) == (5000, "multinomial",
                                                                     "random_walk")
    assert RunSpec.model_validate({"scene": SCENE}).filter == spec
    given = RunSpec.model_validate({"scene": SCENE, "filter": {"particles": 100}}).filter
    assert given == FilterSpec(method="bootstrap", particles=100)


@pytest.mark.parametrize("method", METHODS)
def test_each_method_takes_its_fields_and_each_model_has_exactly_them(method: str) -> None:
    model = FILTER_METHOD_SPECS[method]
    assert set(model.model_fields) == METHOD_FIELDS[method]
    taken = {f: _a_value(f) for f in METHOD_FIELDS[method] if f != "method"}
    spec = RunSpec.model_validate({"scene": SCENE, "filter": {"method": method, **taken}}).filter
    assert spec.method == method
    dumped = spec.model_dump(mode="json")
    for field, value in taken.items():
        assert dumped[field] == json.loads(json.dumps(value)), field


@pytest.mark.parametrize("method", METHODS)
def test_a_field_the_method_does_not_take_is_an_error_naming_it(method: str) -> None:
    unused = [f for f in ALL_FIELDS if f not in METHOD_FIELDS[method]]
    assert unused, method  # no method takes everything
    for field in unused:
        errors = _errors({"method": method, field: _a_value(field)})
        assert [(e["loc"], e["type"]) for e in errors] == [
            (("filter", field), "not_used_by_method")], errors
        assert f"not used by method '{method}'" in errors[0]["msg"]
        assert f"leave {field} out" in errors[0]["msg"]


def test_the_issue_example_ekf_with_particles() -> None:
    (error,) = _errors({"method": "ekf", "particles": 500})
    assert error["loc"] == ("filter", "particles")
    assert error["type"] == "not_used_by_method"
    assert "method 'ekf' takes: method, motion_model" in error["msg"]


def test_every_error_of_a_filter_is_reported_at_once_in_its_order() -> None:
    errors = _errors({"method": "ekf", "smoother": "ffbsi", "particles": 500,
                      "gaussian_samples": "9"})
    assert [(e["loc"], e["type"]) for e in errors] == [
        (("filter", "smoother"), "literal_error"),
        (("filter", "particles"), "not_used_by_method"),
        (("filter", "gaussian_samples"), "int_type"),
    ]
    assert errors[2]["msg"] == "integer expected, got str"  # the field's own message kept


def test_unknown_names_and_unknown_fields_are_still_named() -> None:
    (error,) = _errors({"method": "magic"})
    assert error["loc"] == ("filter", "method") and "unknown method 'magic'" in error["msg"]
    (error,) = _errors({"resampling": "best"})
    assert error["loc"] == ("filter", "resampling") and "unknown resampling 'best'" in error["msg"]
    (error,) = _errors({"method": "ekf", "motion_model": "jump"})
    assert error["loc"] == ("filter", "motion_model") and "unknown motion_model" in error["msg"]
    (error,) = _errors({"method": "ekf", "bogus": 1})
    assert error["loc"] == ("filter", "bogus") and error["type"] == "extra_forbidden"
    (error,) = _errors({"method": "ukf", "ukf_alpha": 2})
    assert error["loc"] == ("filter", "ukf_alpha") and error["type"] == "less_than_equal"


@pytest.mark.parametrize("method", METHODS)
def test_the_smoothers_a_method_supports_are_its_schema(method: str) -> None:
    # The schema takes a smoother the method supports in some dimension; the planar-only or
    # 3D-only ones are refused when the scene is known (test_filters_contract).
    supported = ("none", *CAPABILITIES[method].any_smoothers)
    for smoother in ("none", "ffbsi", "fixed_lag", "rts"):
        filt = {"method": method, "smoother": smoother}
        if smoother in supported:
            assert RunSpec.model_validate({"scene": SCENE, "filter": filt}).filter.smoother == (
                smoother)
        else:
            (error,) = _errors(filt)
            assert error["loc"] == ("filter", "smoother") and error["type"] == "literal_error"
            assert f"does not work with method '{method}'" in error["msg"]


@pytest.mark.parametrize("method", METHODS)
def test_a_dumped_spec_has_its_methods_fields_and_validates_again(method: str) -> None:
    spec = RunSpec.model_validate({"scene": SCENE, "filter": {"method": method}})
    dumped = spec.model_dump(mode="json")
    assert set(dumped["filter"]) == METHOD_FIELDS[method]
    assert RunSpec.model_validate(dumped) == spec
    assert RunSpec.model_validate_json(spec.model_dump_json()) == spec


def test_the_json_schema_is_the_union_discriminated_by_method() -> None:
    schema = RunSpec.model_json_schema()
    defs = schema["$defs"]
    union = defs["FilterSpec"]
    assert union["discriminator"]["propertyName"] == "method"
    mapping = union["discriminator"]["mapping"]
    assert set(mapping) == set(METHODS)
    assert sorted(m["$ref"] for m in union["oneOf"]) == sorted(mapping.values())
    for method, ref in mapping.items():
        member = defs[ref.rsplit("/", 1)[1]]
        assert set(member["properties"]) == METHOD_FIELDS[method]
        assert member["additionalProperties"] is False
        assert member["properties"]["method"]["const"] == method
        # method may be left out only for the default method (the union stays one-of)
        assert ("method" in member.get("required", [])) == (method != DEFAULT_METHOD)
    assert "particles" not in defs["EkfFilterSpec"]["properties"]
    assert defs["EkfFilterSpec"]["properties"]["smoother"]["enum"] == ["none", "rts"]
    assert "ukf_alpha" in defs["UkfFilterSpec"]["properties"]


def test_method_fields_drops_what_the_method_does_not_take() -> None:
    shared = {"particles": 500, "prior_std_m": 0.1, "ukf_alpha": 0.5}
    assert method_fields({**shared, "method": "ekf"}) == {"method": "ekf", "prior_std_m": 0.1}
    assert method_fields(shared) == {"particles": 500, "prior_std_m": 0.1}
    assert method_fields({**shared, "method": "ukf"}) == {
        "method": "ukf", "prior_std_m": 0.1, "ukf_alpha": 0.5}
    # an unknown method or field is kept, for validation to name
    assert method_fields({"method": "magic", "particles": 1}) == {"method": "magic",
                                                                 "particles": 1}
    assert method_fields({"method": "ekf", "bogus": 1}) == {"method": "ekf", "bogus": 1}


def test_a_sweep_over_methods_drops_the_base_fields_a_method_does_not_take() -> None:
    base = {"scene": SCENE, "filter": {"particles": 300, "resampling": "systematic"}, "seed": 1}
    jobs = expand(base, {"filter.method": ["bootstrap", "ekf"]}, 1)
    assert [job.body["filter"] for job in jobs] == [
        {"particles": 300, "resampling": "systematic", "method": "bootstrap"},
        {"method": "ekf"},
    ]
    for job in jobs:
        RunSpec.model_validate(job.body)
    # a field the point itself sets stays, and is an error for a method that does not take it
    jobs = expand(base, {"filter.method": ["ekf"], "filter.particles": [100]}, 1)
    assert jobs[0].body["filter"] == {"method": "ekf", "particles": 100}
    with pytest.raises(ValidationError, match="not used by method 'ekf'"):
        RunSpec.model_validate(jobs[0].body)
    # a point that does not set the method keeps the base as it is
    jobs = expand({**base, "filter": {"method": "ekf", "particles": 3}},
                  {"scene.noise_std_rad": [0.01]}, 1)
    assert jobs[0].body["filter"] == {"method": "ekf", "particles": 3}


def test_the_studies_that_sweep_methods_validate_with_a_shared_particle_count() -> None:
    for name in ("compare", "beyond"):
        check_study(STUDIES[name], particles=100)  # raises on any invalid point
    bodies = [job.body["filter"] for job in STUDIES["compare"].as_sweep().jobs(1)]
    assert {"method": "ekf"} in bodies
    assert all("particles" not in b for b in bodies if b.get("method") in ("ekf", "ukf"))
    assert all(b.get("particles") == 5000 for b in bodies if b.get("method") == "bootstrap")
