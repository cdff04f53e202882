"""The typed summary of a run: ``RunSummary`` with one ``MarkerStats`` per marker.

One definition: the engine builds it (``engine.run``), the API serves it as the response
model of ``GET /jobs/{id}/result``, the CLI prints it, the store, the batches, the studies and
the figures read it.

Per-radius values are mappings keyed by the radius in mm (``p_within[100.0]``), serialised
to the flat names users see (``p_within_100mm``, ``posterior_mass_within_100mm``; the suffix
is ``engine.metrics.radius_key``). The smoothed statistics are the nested ``smoothed`` object
(``markers[m].smoothed.mean_error_mm``; null without a smoother). Summaries stored before
these models existed still validate: their ``smoothed_*`` keys are folded into ``smoothed``
and the fields added since default to null.
"""

from __future__ import annotations

import re
from typing import Any, ClassVar

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    GetJsonSchemaHandler,
    SerializerFunctionWrapHandler,
    model_serializer,
    model_validator,
)
from pydantic.json_schema import JsonSchemaValue
from pydantic_core import CoreSchema

from engine.metrics import radius_key

_RADIUS = re.compile(r"^(?P<radius>[0-9.eE+-]+)mm$")
_NULLABLE_NUMBER: dict[str, Any] = {"anyOf": [{"type": "number"}, {"type": "null"}]}
_RADIUS_PATTERN = "[0-9.eE+-]+mm"


def flat_name(prefix: str, radius_mm: float) -> str:
    """The user-visible name of a per-radius value: ('p_within', 100.0) -> 'p_within_100mm'."""
    return f"{prefix}_{radius_key(radius_mm)}"


def normal_radius(radius_mm: float) -> float:
    """The key of a radius in the per-radius mappings: the radius its flat name reads back as
    (``radius_key`` rounds to 6 significant digits)."""
    return float(radius_key(radius_mm).removesuffix("mm"))


def _radius_of(suffix: str) -> float | None:
    match = _RADIUS.match(suffix)
    if match is None:
        return None
    try:
        return float(match["radius"])
    except ValueError:
        return None


class SummaryModel(BaseModel):
    """The summary models' base: an unknown key is an error, so a field the engine adds to
    the summary is a field of these models (one definition), never silently dropped."""

    model_config = ConfigDict(extra="forbid")


class _RadiusKeyed(SummaryModel):
    """A model whose ``RADIUS_FIELDS`` (mappings radius_mm -> value) serialise to flat
    ``{field}_{r}mm`` keys and validate from them."""

    RADIUS_FIELDS: ClassVar[tuple[str, ...]] = ()
    LEADING_FIELDS: ClassVar[tuple[str, ...]] = ()
    """Fields serialised first (a subclass's identifiers before the inherited statistics)."""

    @model_validator(mode="before")
    @classmethod
    def _fold_radii(cls, data: Any) -> Any:
        if not isinstance(data, dict) or not cls.RADIUS_FIELDS:
            return data
        out: dict[str, Any] = {}
        folded: dict[str, dict[float, Any]] = {}
        # Longest prefix first: 'posterior_mass_within' before a shorter one it contains.
        prefixes = sorted(cls.RADIUS_FIELDS, key=len, reverse=True)
        for key, value in data.items():
            for prefix in prefixes:
                if key.startswith(prefix + "_"):
                    radius = _radius_of(key[len(prefix) + 1:])
                    if radius is not None:
                        folded.setdefault(prefix, {})[radius] = value
                        break
            else:
                out[key] = value
        for prefix, values in folded.items():
            given = out.get(prefix)
            out[prefix] = {**values, **given} if isinstance(given, dict) else values
        return out

    @model_serializer(mode="wrap")
    def _flatten_radii(self, handler: SerializerFunctionWrapHandler):  # type: ignore[no-untyped-def]
        # No return annotation on purpose: the JSON schema stays the fields' one (patched
        # by __get_pydantic_json_schema__ to the flat names).
        data = handler(self)
        if not isinstance(data, dict) or not self.RADIUS_FIELDS:
            return data
        out: dict[str, Any] = {key: data[key] for key in self.LEADING_FIELDS if key in data}
        for key, value in data.items():
            if key in out:
                continue
            if key in self.RADIUS_FIELDS:
                for radius, item in getattr(self, key).items():
                    out[flat_name(key, radius)] = item
            else:
                out[key] = value
        return out

    @classmethod
    def __get_pydantic_json_schema__(
        cls, core_schema: CoreSchema, handler: GetJsonSchemaHandler
    ) -> JsonSchemaValue:
        schema = handler(core_schema)
        target = handler.resolve_ref_schema(schema)
        properties = target.get("properties", {})
        patterns: dict[str, Any] = {}
        for name in cls.RADIUS_FIELDS:
            field = properties.pop(name, None)
            described = dict(_NULLABLE_NUMBER)
            if field is not None and "description" in field:
                described["description"] = field["description"]
            patterns[f"^{name}_{_RADIUS_PATTERN}$"] = described
            if name in target.get("required", []):
                target["required"].remove(name)
        if patterns:
            target["patternProperties"] = patterns
        return schema


class ErrorStats(_RadiusKeyed):
    """Error statistics of one marker's estimates over its evaluated frames (frames with a
    truth); null for a marker without any."""

    RADIUS_FIELDS: ClassVar[tuple[str, ...]] = ("p_within",)

    mean_error_mm: float | None = Field(description="Mean Euclidean error (the thesis' ERM).")
    std_error_mm: float | None = Field(description="Population std of the error.")
    max_error_mm: float | None = Field(description="Largest error.")
    rmse_mm: float | None = Field(description="Root mean square error.")
    p_within: dict[float, float | None] = Field(
        default_factory=dict,
        description="p_within_{r}mm: fraction of the evaluated frames whose error is at most "
        "r mm, one per radius of the spec's radii_mm (e.g. p_within_100mm).",
    )

    def p_within_at(self, radius_mm: float) -> float | None:
        """P(error <= radius_mm) (None: no evaluated frame, or not a radius of the run)."""
        return self.p_within.get(normal_radius(radius_mm))


class MarkerStats(ErrorStats):
    """One marker's metrics (``p_within_{r}mm`` and ``posterior_mass_within_{r}mm`` per
    radius; ``smoothed``: the smoother's statistics)."""

    RADIUS_FIELDS: ClassVar[tuple[str, ...]] = ("p_within", "posterior_mass_within")
    LEADING_FIELDS: ClassVar[tuple[str, ...]] = ("marker", "frames_evaluated")

    marker: int = Field(description="1-based marker number.")
    frames_evaluated: int | None = Field(None, description="Frames with a truth.")
    posterior_mass_within: dict[float, float | None] = Field(
        default_factory=dict,
        description="posterior_mass_within_{r}mm: posterior probability within r mm of the "
        "truth, averaged over the evaluated frames (null without truth), one per radius.",
    )
    max_occluded_cameras: int | None = Field(
        None, description="Most cameras not seeing the marker in an evaluated frame."
    )
    unobservable_frames: int | None = Field(
        None, description="Evaluated frames in which the marker is not observable (no two "
        "seeing cameras' lines of sight cross at min_crossing_angle_deg or more).",
    )
    degenerate_frames: int | None = Field(None, description="Frames of degenerate updates.")
    mean_ess: float | None = Field(None, description="Mean effective sample size.")
    pcrb_rmse_mm: float | None = Field(
        None, description="Posterior Cramer-Rao bound on the RMS error (filtering)."
    )
    smoothed_pcrb_rmse_mm: float | None = Field(
        None, description="The same bound for smoothing (all frames' bearings); computed "
        "with or without a smoother.",
    )
    smoothed: ErrorStats | None = Field(
        None, description="The smoothed estimates' statistics (null without a smoother)."
    )

    @model_validator(mode="before")
    @classmethod
    def _nest_smoothed(cls, data: Any) -> Any:
        """A summary stored before the nested object: its ``smoothed_{key}`` fields (but the
        smoothing bound, which stays) become ``smoothed``."""
        if not isinstance(data, dict) or "smoothed" in data:
            return data
        flat = {
            key: value
            for key, value in data.items()
            if key.startswith("smoothed_") and key != "smoothed_pcrb_rmse_mm"
        }
        if not flat:
            return data
        out = {key: value for key, value in data.items() if key not in flat}
        out["smoothed"] = {key.removeprefix("smoothed_"): value for key, value in flat.items()}
        return out


class UndefinedBearing(SummaryModel):
    """A bearing that could not be computed (the marker on a camera's centre)."""

    frame: int
    marker: int = Field(description="1-based.")
    camera: int = Field(description="1-based.")


class PcrbInfo(SummaryModel):
    """What the posterior Cramer-Rao bound was computed under (``engine.pcrb``)."""

    motion_model: str
    strict_bound: bool = Field(
        description="The truth follows the filter's motion model: a strict lower bound."
    )
    note: str


class ConsistencyInfo(SummaryModel):
    """The filter's consistency test (``engine.consistency``)."""

    statistic: str
    alpha: float
    inconsistent_fraction: float
    reinitialised_frames: list[int] = Field(
        default_factory=list,
        description="Frames where the rigid filter re-initialised from triangulation.",
    )


class NoiseLevel(SummaryModel):
    """A noise level the rigid filter's posterior used, over the frames."""

    median: float
    max: float


class LayoutOffset(SummaryModel):
    """One rigid marker's body-frame offset (learnt or fixed)."""

    marker: int = Field(description="1-based.")
    offset_m: list[float]
    std_mm: float | None = Field(
        None, description="The offset's standard error (null when fixed or seen fewer than "
        "twice)."
    )
    samples: int = Field(0, description="Frames the offset was learnt from.")


class RigidInfo(SummaryModel):
    """The rigid filter's ``summary.rigid`` (``engine.filters.rigid``)."""

    rigid_noise: str
    accel_noise_m_s2: NoiseLevel | None = None
    angular_accel_noise_rad_s2: NoiseLevel | None = None
    rigid_layout: str | None = Field(None, description="learned or fixed.")
    layout: list[LayoutOffset] | None = None
    reinitialised_frames: list[int] = Field(
        default_factory=list, description="Frames re-initialised from triangulation."
    )
    note: str | None = Field(
        None, description="3D: set when the body failed the consistency test in most frames "
        "(not one rigid body under the model)."
    )


class MotionCandidate(SummaryModel):
    """One candidate motion model of the selection and its marginal log-likelihood."""

    motion_model: str
    level: float = Field(description="Its noise level, in the selection's level_unit for "
                         "its model (random walk: process_noise_m, m per frame; constant "
                         "velocity: accel_noise_m_s2, m/s^2; Ornstein-Uhlenbeck: "
                         "velocity_std_m_s, m/s).")
    time_constant_s: float | None = Field(None, description="Ornstein-Uhlenbeck: its "
                                          "velocity_time_constant_s (null for the others).")
    log_likelihood: float | None = Field(description="log p(measurements | model), nats, "
                                         "summed over markers (the evaluator's prediction "
                                         "errors); null if not finite.")


class MotionSelectionInfo(SummaryModel):
    """``filter.motion_noise`` 'selected': the motion model and noise level the data chose
    (maximum marginal likelihood, ``engine.motion_selection``)."""

    evaluator: str = Field(description="The filter whose prediction errors gave the "
                           "likelihoods (engine.motion_selection.EVALUATORS).")
    pooling: str = Field(description="How markers were combined: one model for all.")
    motion_model: str = Field(description="The chosen model (the run's).")
    level: float = Field(description="The chosen noise level, in level_unit.")
    level_field: str = Field(description="The FilterSpec field the level sets.")
    level_unit: str
    time_constant_s: float | None = Field(None, description="The chosen Ornstein-Uhlenbeck "
                                          "model's velocity_time_constant_s (null otherwise).")
    at_grid_edge: bool = Field(description="The chosen level is the smallest or largest "
                               "candidate of its model: the maximum may lie beyond the grid.")
    runtime_s: float = Field(description="The selection's time (part of filter_runtime_s).")
    candidates: list[MotionCandidate]


class RunSummary(SummaryModel):
    """A finished run's summary: per-marker metrics, the checks, runtimes. Fields added after
    the first stored results default to null (``observable_holds``, ``consistency``, ...)."""

    method: str | None = None
    particles: int | None = None
    resampling: str | None = None
    seed: int | None = None
    frames: int | None = None
    marker_count: int | None = None
    camera_count: int | None = None
    radii_mm: list[float] = Field(default_factory=lambda: [100.0])
    has_truth: bool | None = None
    markers: list[MarkerStats]
    hypothesis_holds: bool = Field(
        description="The thesis' count check: every marker seen by >= 2 cameras in every "
        "evaluated frame (it counts cameras; observable_holds checks their geometry)."
    )
    hypothesis_violations: list[int] = Field(
        description="Frames where the thesis' count check fails (some marker seen by fewer "
        "than 2 cameras)."
    )
    observable_holds: bool | None = Field(
        None, description="The geometric check: in every evaluated frame, every marker is seen "
        "by two cameras whose lines of sight cross at min_crossing_angle_deg or more (the "
        "truth's geometry, else the estimates'). None for results stored before it existed."
    )
    observability_violations: list[int] | None = Field(
        None, description="Frames where some marker is not observable."
    )
    min_crossing_angle_deg: float | None = Field(
        None, description="The spec's crossing-angle threshold of the observability check."
    )
    degenerate_frames: list[int] = Field(
        default_factory=list, description="Frames with a degenerate update of some marker."
    )
    undefined_bearings: list[UndefinedBearing] = Field(default_factory=list)
    simulation_runtime_s: float | None = None
    filter_runtime_s: float | None = None
    runtime_s: float | None = Field(None, description="simulation + filter.")
    pcrb: PcrbInfo | None = Field(None, description="Null without truth.")
    smoother: str = "none"
    smoother_info: dict[str, Any] | None = Field(
        None, description="The smoother's memory and settings (null without a smoother)."
    )
    smoother_runtime_s: float | None = None
    inconsistent_frames: list[int] | None = Field(
        None, description="Frames whose bearings failed the filter's consistency test (the "
        "normalised innovation squared against the filter's prediction, chi-square tail below "
        "consistency.alpha; engine.consistency). None for results stored before it existed."
    )
    inconsistent_frame_count: int | None = Field(
        None, description="len(inconsistent_frames); many: motion faster than the model?"
    )
    consistency: ConsistencyInfo | None = None
    rigid: RigidInfo | None = Field(
        None, description="Rigid filter: rigid_noise and the noise levels its posterior used "
        "(median, max), rigid_layout and the layout (per marker: offset_m, std_mm, samples), "
        "reinitialised_frames."
    )
    motion_selection: MotionSelectionInfo | None = Field(
        None, description="filter.motion_noise 'selected': the chosen motion model and level "
        "and every candidate's log-likelihood (null otherwise)."
    )

    @property
    def smoother_ran(self) -> bool:
        return self.smoother != "none"

    def to_json(self) -> dict[str, Any]:
        """The JSON users see (flat per-radius names, nested ``smoothed``)."""
        return self.model_dump(mode="json")
