"""Specifications of a run: the scene, the filter and the seed, as validated pydantic models.

A scene is either built from parts (cameras, obstacles, a rigid body and its motion) or given
as a recording (measured bearings and optionally the truth). ``{"preset": NAME, ...}`` starts
from a named preset (``engine.presets``) and overrides its fields. Every field carries its unit.
Validation errors name the field (pydantic's ``loc``) and the rule broken.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Union

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    GetJsonSchemaHandler,
    SerializerFunctionWrapHandler,
    Strict,
    TypeAdapter,
    ValidationError,
    ValidatorFunctionWrapHandler,
    WrapValidator,
    create_model,
    field_validator,
    model_serializer,
    model_validator,
)
from pydantic.json_schema import JsonSchemaValue
from pydantic_core import CoreSchema, PydanticCustomError

from engine.errors import SpecError
from engine.limits import (
    FULL_TURN_RAD,
    MAX_ACCELERATION_M_S2,
    MAX_ANGLE_RAD,
    MAX_ANGULAR_ACCELERATION_RAD_S2,
    MAX_ANGULAR_RATE_RAD_S,
    MAX_BEARING_NOISE_STD_RAD,
    MAX_CAMERAS,
    MAX_DISTANCE_M,
    MAX_FACTOR,
    MAX_FRAME_PERIOD_S,
    MAX_FRAMES,
    MAX_MARKERS,
    MAX_OBSTACLES,
    MAX_RADII,
    MAX_RADIUS_MM,
    MAX_SPEED_M_S,
    MAX_WAYPOINTS,
    MIN_FRAME_PERIOD_S,
    MIN_FRAMES,
)
from engine.methods import CAPABILITIES, METHOD_NAMES
from engine.methods import MethodName as _MethodLiteral
from engine.methods import MotionModelName as _MotionModelLiteral

MAX_SEED = 2**63 - 1
"""Seeds are 63-bit: every JSON stack (and the API's) carries them exactly."""


def _exactly(kind: type, name: str) -> WrapValidator:
    """Accept only a value of exactly ``kind`` (no "5000", True or 1000.0 for an integer, no 1
    or "true" for a boolean), with the message "integer expected, got str"."""

    def check(value: Any, handler: ValidatorFunctionWrapHandler) -> Any:
        if type(value) is not kind:
            raise PydanticCustomError(
                f"{kind.__name__}_type", f"{name} expected, got {{got}}",
                {"got": type(value).__name__},
            )
        return handler(value)

    return WrapValidator(check)


INTEGER_EXPECTED = _exactly(int, "integer")
BOOLEAN_EXPECTED = _exactly(bool, "boolean")
Integer = Annotated[int, Strict(), INTEGER_EXPECTED]
"""Every integer of a spec: strict (a JSON integer; floats, booleans and strings are errors).
Bounds go inside the ``Annotated`` when the field is nullable or a list item (``Annotated[int,
Strict(), Field(ge=1), INTEGER_EXPECTED]``) so that the JSON schema keeps them."""
Boolean = Annotated[bool, Strict(), BOOLEAN_EXPECTED]
"""Every boolean of a spec: strict (true or false; 1 and "true" are errors)."""
Coordinate = Annotated[float, Field(ge=-MAX_DISTANCE_M, le=MAX_DISTANCE_M)]
Point = tuple[Coordinate, Coordinate]
PositiveFloat = Annotated[float, Field(gt=0)]
Length = Annotated[float, Field(gt=0, le=MAX_DISTANCE_M)]
"""A length or a per-frame std in metres: positive, at most ``MAX_DISTANCE_M``."""
Angle = Annotated[float, Field(ge=-MAX_ANGLE_RAD, le=MAX_ANGLE_RAD)]
Factor = Annotated[float, Field(ge=-MAX_FACTOR, le=MAX_FACTOR)]
BearingNoise = Annotated[float, Field(gt=0, le=MAX_BEARING_NOISE_STD_RAD)]


def _one_of(
    field: str, template: str = "unknown {field} {got}; expected one of {expected}"
) -> WrapValidator:
    """The error of a name outside its Literal, by default "unknown {field} 'x'; expected one
    of 'a', 'b' or 'c'"."""

    def check(value: Any, handler: ValidatorFunctionWrapHandler) -> Any:
        try:
            return handler(value)
        except ValidationError as error:
            expected = [e["ctx"]["expected"] for e in error.errors() if "ctx" in e]
            raise PydanticCustomError(
                "literal_error", template,
                {"field": field, "got": repr(value), "expected": ", ".join(expected)},
            ) from None

    return WrapValidator(check)


METHODS = METHOD_NAMES
"""The estimators' names (``engine.methods``; the keys of ``engine.filters.FILTERS``)."""
MethodName = Annotated[_MethodLiteral, _one_of("method")]
DEFAULT_METHOD: Literal["bootstrap"] = "bootstrap"
ResamplerName = Annotated[
    Literal["multinomial", "residual", "stratified", "systematic"], _one_of("resampling")
]
"""The keys of ``engine.resampling.RESAMPLERS`` (a test keeps them equal)."""
MotionModelName = Annotated[_MotionModelLiteral, _one_of("motion_model")]
"""The keys of ``engine.motion_models.MOTION_MODELS`` (``engine.methods``)."""


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class CameraSpec(_Spec):
    """A camera measuring bearings in the plane."""

    position_m: Point
    heading_rad: Angle = Field(0.0, description="Direction the camera looks at.")
    fov_rad: float = Field(
        FULL_TURN_RAD, gt=0, le=FULL_TURN_RAD,
        description="Full field of view; 2 pi (default) sees all around.",
    )
    max_range_m: Length | None = None
    noise_std_rad: BearingNoise | None = Field(
        None, description="This camera's bearing noise; default: the scene's noise_std_rad."
    )


class ObstacleSpec(_Spec):
    """An opaque line segment."""

    start_m: Point
    end_m: Point

    @model_validator(mode="after")
    def _has_length(self) -> ObstacleSpec:
        if self.start_m == self.end_m:
            raise ValueError("an obstacle must have non-zero length (start_m != end_m)")
        return self


class CubeBody(_Spec):
    """The thesis' cube: 8 vertices of an axis-aligned cube drawn in oblique projection."""

    kind: Literal["cube"] = "cube"
    edge_m: Length = 2.1
    projection_scale: float = Field(
        0.5, ge=0, le=MAX_FACTOR, description="Depth scale of the projection."
    )
    projection_angle_rad: Angle = math.pi / 6


class MarkersBody(_Spec):
    """Any rigid marker layout, as offsets from the body centre in the body frame."""

    kind: Literal["markers"] = "markers"
    offsets_m: list[Point] = Field(min_length=1, max_length=MAX_MARKERS)


BodySpec = Annotated[CubeBody | MarkersBody, Field(discriminator="kind")]


class _Rotating(_Spec):
    rotation_rad: Angle = Field(0.0, description="Body rotation at t = 0.")
    rotation_rate_rad_s: float = Field(
        0.0, ge=-MAX_ANGULAR_RATE_RAD_S, le=MAX_ANGULAR_RATE_RAD_S,
        description="Body rotation speed.",
    )


class ReferenceMotion(_Spec):
    """The thesis' path: centre (-10 + 20 t, 1.5 sin(2 pi t)) m, rotation (pi/2) t, t in s."""

    kind: Literal["reference"] = "reference"


class LineMotion(_Rotating):
    """Straight line from start to end at constant speed over the run."""

    kind: Literal["line"] = "line"
    start_m: Point
    end_m: Point


class CircleMotion(_Rotating):
    """Constant-speed circle."""

    kind: Literal["circle"] = "circle"
    centre_m: Point = (0.0, 0.0)
    radius_m: Length
    revolutions: Factor = Field(1.0, description="Turns over the whole run.")
    start_angle_rad: Angle = 0.0


class WaypointsMotion(_Rotating):
    """Smooth (cubic spline) interpolation through waypoints reached at evenly spaced times."""

    kind: Literal["waypoints"] = "waypoints"
    points_m: list[Point] = Field(min_length=2, max_length=MAX_WAYPOINTS)


class RandomWalkMotion(_Spec):
    """Every marker moves as its own random walk, the per-marker filters' model exactly:
    x_0 = start_m + offset_m (the body's layout), x_k = x_{k-1} + step_std_m w_k, w_k ~ N(0, I_2).

    The walk is drawn from a Generator seeded by ``seed`` (part of the scene, so the truth is a
    function of the scene spec alone and the same truth can be filtered with many run seeds).
    With ``step_std_m`` equal to the filter's ``process_noise_m`` the posterior Cramér-Rao bound
    of the run is a strict lower bound.
    """

    kind: Literal["random_walk"] = "random_walk"
    start_m: Point = (0.0, 0.0)
    step_std_m: Length = Field(0.1, description="Step std per frame of every marker.")
    seed: Integer = Field(0, ge=0, le=MAX_SEED, description="Seed of the walk's Generator.")


class ExplicitMotion(_Spec):
    """Uploaded truth: per-frame marker positions ``(T, M, 2)``; null where not recorded."""

    kind: Literal["explicit"] = "explicit"
    positions_m: list[
        Annotated[list[tuple[Coordinate | None, Coordinate | None]], Field(max_length=MAX_MARKERS)]
    ] = Field(min_length=MIN_FRAMES, max_length=MAX_FRAMES)

    @field_validator("positions_m")
    @classmethod
    def _rectangular(
        cls, value: list[list[tuple[float | None, float | None]]]
    ) -> list[list[tuple[float | None, float | None]]]:
        markers = len(value[0])
        path = "scene.motion.positions_m"
        if markers == 0:
            raise SpecError(f"{path}.0", "expected (T, M, 2) positions with M >= 1 markers")
        for k, frame in enumerate(value):
            if len(frame) != markers:
                raise SpecError(
                    f"{path}.{k}",
                    f"expected (T, M, 2) positions: frame {k} has {len(frame)} markers, "
                    f"frame 0 has {markers}",
                )
        return value


MotionSpec = Annotated[
    ReferenceMotion
    | LineMotion
    | CircleMotion
    | WaypointsMotion
    | ExplicitMotion
    | RandomWalkMotion,
    Field(discriminator="kind"),
]


class RecordingSpec(_Spec):
    """Measured bearings ``(T, M, C)`` in radians (null = not observed) and optional truth."""

    bearings_rad: list[
        Annotated[
            list[Annotated[list[Angle | None], Field(max_length=MAX_CAMERAS)]],
            Field(max_length=MAX_MARKERS),
        ]
    ] = Field(min_length=MIN_FRAMES, max_length=MAX_FRAMES)
    truth_m: (
        list[
            Annotated[
                list[tuple[Coordinate | None, Coordinate | None]], Field(max_length=MAX_MARKERS)
            ]
        ]
        | None
    ) = Field(None, max_length=MAX_FRAMES)


SIMULATION_ONLY_FIELDS = ("body", "motion", "frames", "obstacles", "dropout_p")
"""Scene fields a recording replaces (its bearings are the capture, its length the frames)."""
EXPLICIT_MOTION_REPLACES = ("body", "frames")
"""Scene fields an explicit motion replaces (its positions are the truth, its length the
frames)."""


class SceneSpec(_Spec):
    """A 2D capture scene: ``body`` + ``motion`` to simulate, or ``recording`` to filter data.

    With a recording or an explicit motion, ``frames`` comes from the data (given, it must be
    equal), and the fields the data replaces (``SIMULATION_ONLY_FIELDS``,
    ``EXPLICIT_MOTION_REPLACES``) are errors rather than silently ignored; a preset's values of
    those fields simply do not apply.
    """

    cameras: list[CameraSpec] = Field(min_length=1, max_length=MAX_CAMERAS)
    obstacles: list[ObstacleSpec] = Field(default_factory=list, max_length=MAX_OBSTACLES)
    body: BodySpec | None = None
    motion: MotionSpec | None = None
    frames: Integer = Field(
        201, ge=MIN_FRAMES, le=MAX_FRAMES,
        description="Number of frames T (a recording or an explicit motion: its length).",
    )
    frame_period_s: float = Field(1 / 200, ge=MIN_FRAME_PERIOD_S, le=MAX_FRAME_PERIOD_S)
    noise_std_rad: BearingNoise = math.pi / 180
    dropout_p: float = Field(0.0, ge=0, lt=1, description="Chance a visible marker is missed.")
    recording: RecordingSpec | None = None

    @model_validator(mode="before")
    @classmethod
    def _apply_preset(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        if "preset" in data:
            from engine.presets import preset_scene

            overrides = {k: v for k, v in data.items() if k != "preset"}
            base = preset_scene(data["preset"])
            for key in _replaced_by_data(overrides):
                base.pop(key, None)
            data = _deep_merge(base, overrides)
        return _frames_from_data(data)

    @model_validator(mode="after")
    def _consistent(self) -> SceneSpec:
        if self.recording is not None:
            self._nothing_simulated()
            _check_recording(self.recording, len(self.cameras))
        elif self.motion is None:
            raise ValueError("a scene needs a motion (with a body) or a recording")
        elif self.motion.kind == "explicit":
            if self.body is not None:
                raise SpecError(
                    "scene.body",
                    "a body is not used with an explicit motion (scene.motion.positions_m are "
                    "the markers' positions): leave scene.body out",
                )
        elif self.body is None:
            raise ValueError(f"motion '{self.motion.kind}' needs a body (cube or markers)")
        return self

    def _nothing_simulated(self) -> None:
        """SpecError for a field that only shapes a simulated capture, beside a recording."""
        why = "scene.recording's bearings are the capture"
        for name in ("body", "motion"):
            if getattr(self, name) is not None:
                raise SpecError(f"scene.{name}", f"not used with a recording ({why}): leave "
                                f"scene.{name} out")
        if self.obstacles:
            raise SpecError("scene.obstacles", f"not used with a recording ({why}: its "
                            "occlusions are already in it): leave scene.obstacles out")
        if self.dropout_p:
            raise SpecError("scene.dropout_p", f"not used with a recording ({why}: missing "
                            "bearings are null): leave scene.dropout_p out")
        for c, camera in enumerate(self.cameras):
            if camera.fov_rad != FULL_TURN_RAD or camera.max_range_m is not None:
                field = "fov_rad" if camera.fov_rad != FULL_TURN_RAD else "max_range_m"
                raise SpecError(f"scene.cameras.{c}.{field}", f"not used with a recording "
                                f"({why}: what a camera did not see is null): leave it out")


def _data_rows(value: Any, field: str) -> list[Any] | None:
    rows = value.get(field) if isinstance(value, dict) else getattr(value, field, None)
    return rows if isinstance(rows, list) else None


def _kind(value: Any) -> Any:
    return value.get("kind") if isinstance(value, dict) else getattr(value, "kind", None)


def _replaced_by_data(scene: dict[str, Any]) -> tuple[str, ...]:
    """The scene fields that the data given in ``scene`` replaces (a recording or an explicit
    motion): a preset's values of those do not apply."""
    if scene.get("recording") is not None:
        return SIMULATION_ONLY_FIELDS
    if _kind(scene.get("motion")) == "explicit":
        return EXPLICIT_MOTION_REPLACES
    return ()


def _frames_from_data(scene: dict[str, Any]) -> dict[str, Any]:
    """``frames`` of a scene with data: the data's length when not given; a SpecError naming
    both fields when given and different."""
    rows, source = None, ""
    if scene.get("recording") is not None:
        source = "scene.recording.bearings_rad"
        rows = _data_rows(scene["recording"], "bearings_rad")
    elif _kind(scene.get("motion")) == "explicit":
        rows, source = _data_rows(scene["motion"], "positions_m"), "scene.motion.positions_m"
    if rows is None:
        return scene
    if "frames" not in scene:
        if MIN_FRAMES <= len(rows) <= MAX_FRAMES:  # else the data's own length rule reports
            return {**scene, "frames": len(rows)}
        return scene
    given = scene["frames"]
    if type(given) is int and given != len(rows):
        raise SpecError(
            "scene.frames",
            f"{given} contradicts {source}, which has {len(rows)} frames: leave scene.frames "
            "out (it is the data's length) or make them equal",
        )
    return scene


def _check_recording(recording: RecordingSpec, cameras: int) -> None:
    """SpecError naming the first row of the recording whose shape is wrong."""
    bearings = recording.bearings_rad
    frames, markers = len(bearings), len(bearings[0])
    path = "scene.recording.bearings_rad"
    expected = f"expected shape (T, M, C) = ({frames}, {markers}, {cameras}) (C = the cameras)"
    if markers == 0:
        raise SpecError(f"{path}.0", "expected (T, M, C) bearings with M >= 1 markers")
    for k, frame in enumerate(bearings):
        if len(frame) != markers:
            raise SpecError(f"{path}.{k}", f"{expected}: frame {k} has {len(frame)} markers, "
                            f"frame 0 has {markers}")
        for m, row in enumerate(frame):
            if len(row) != cameras:
                raise SpecError(f"{path}.{k}.{m}", f"{expected}: frame {k}, marker {m + 1} has "
                                f"{len(row)} bearings for {cameras} cameras")
    truth = recording.truth_m
    if truth is None:
        return
    path = "scene.recording.truth_m"
    expected = (
        f"expected shape (T, M, 2) = ({frames}, {markers}, 2) to match "
        "scene.recording.bearings_rad"
    )
    if len(truth) != frames:
        raise SpecError(path, f"{expected}: it has {len(truth)} frames")
    for k, positions in enumerate(truth):
        if len(positions) != markers:
            raise SpecError(f"{path}.{k}", f"{expected}: frame {k} has {len(positions)} markers")


def _deep_merge(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in overrides.items():
        current = merged.get(key)
        same_kind = isinstance(current, dict) and isinstance(value, dict) and (
            value.get("kind", current.get("kind")) == current.get("kind")
        )
        if same_kind:
            value = _deep_merge(current, value)  # type: ignore[arg-type]
        merged[key] = value
    return merged


class FilterSpec(_Spec):
    """The estimator and its parameters: every field of every method, with its default.

    Input is validated by the chosen method's own model (``FILTER_METHOD_SPECS``): a field the
    method does not take is an error naming it (rule ``not_used_by_method``), and the JSON
    schema is the union of those models, discriminated by ``method`` (default ``bootstrap``).
    The validated record carries every field (the unused ones at their defaults), so the
    engine reads ``spec.particles`` etc. without caring which model checked it; it serialises
    to its method's fields only, so a dumped spec validates again.
    """

    method: MethodName = Field(
        DEFAULT_METHOD, description="The estimator (engine.filters.FILTERS)."
    )
    particles: Integer = Field(5000, gt=0, description="Number of particles N.")
    resampling: ResamplerName = Field(
        "multinomial", description="The resampling scheme (engine.resampling.RESAMPLERS)."
    )
    ess_threshold: float = Field(
        0.5, gt=0, le=1, description="SIS resamples when ESS < ess_threshold * N."
    )
    motion_model: MotionModelName = Field(
        "random_walk", description="The motion model (engine.motion_models.MOTION_MODELS)."
    )
    process_noise_m: Length = Field(0.1, description="Random-walk step std per frame.")
    prior_std_m: Length = 0.05
    prior_offset_m: Point = (0.0, 0.0)
    prior_mean_m: list[Point] | None = Field(
        None, max_length=MAX_MARKERS,
        description="Per-marker prior mean when no truth is known at frame 0.",
    )
    accel_noise_m_s2: PositiveFloat = Field(
        150.0, le=MAX_ACCELERATION_M_S2,
        description="Constant-velocity models: white-noise acceleration std.",
    )
    prior_velocity_std_m_s: PositiveFloat = Field(
        10.0, le=MAX_SPEED_M_S,
        description="Constant-velocity models: prior std of each velocity component.",
    )
    angular_accel_noise_rad_s2: PositiveFloat = Field(
        20.0, le=MAX_ANGULAR_ACCELERATION_RAD_S2,
        description="Rigid filter: white-noise angular acceleration std of the body.",
    )
    prior_angular_velocity_std_rad_s: PositiveFloat = Field(
        2.0, le=MAX_ANGULAR_RATE_RAD_S,
        description="Rigid filter: prior std of the body's angular velocity.",
    )
    rigid_noise: Literal["adaptive", "fixed"] = Field(
        "adaptive", description="Rigid filter: 'adaptive' (default) makes accel_noise_m_s2, "
        "angular_accel_noise_rad_s2 and prior_angular_velocity_std_rad_s base levels that "
        "every particle scales by its own self-tuning multiplier (engine.filters."
        "adaptive_noise) and re-initialises a lost filter; 'fixed' uses them as given (the "
        "filter before issue 15, bit for bit)."
    )
    rigid_layout: Literal["auto", "learned", "fixed"] = Field(
        "auto", description="Rigid filter: 'fixed' freezes the body-frame marker offsets at the "
        "prior's frame-0 configuration; 'learned' re-estimates them from every frame's "
        "triangulated markers (engine.filters.layout; summary.rigid.layout); 'auto' (default): "
        "fixed when the layout is known (truth at frame 0, or prior_mean_m), else learned."
    )
    rigid_markers: list[Annotated[int, Strict(), Field(ge=1), INTEGER_EXPECTED]] | None = Field(
        None,
        min_length=2,
        max_length=MAX_MARKERS,
        description="Rigid filter: 1-based markers on the rigid body (default all); the "
        "others are tracked one by one.",
    )
    layout_jitter_m: float = Field(
        0.0, ge=0, le=MAX_DISTANCE_M,
        description="Rigid filter: per-frame random-walk std of each marker's "
        "offset in the body frame (markers slipping on skin); 0 = exactly rigid."
    )
    bandwidth_scale: PositiveFloat = Field(
        1.0, le=MAX_FACTOR,
        description="Regularised filter: multiplier of the optimal Gaussian-kernel bandwidth."
    )
    ukf_alpha: PositiveFloat = Field(
        1e-3, le=1, description="UKF sigma-point spread alpha (dimensionless; Wan & van der "
        "Merwe's default 1e-3)."
    )
    ukf_beta: float = Field(
        2.0, ge=0, le=MAX_FACTOR,
        description="UKF prior-distribution parameter beta (dimensionless; 2 is "
        "optimal for a Gaussian prior)."
    )
    ukf_kappa: float = Field(
        0.0, gt=-1, le=MAX_FACTOR,
        description="UKF secondary scaling kappa (dimensionless; default 0; "
        "alpha^2 (D + kappa) must stay > 0)."
    )
    iekf_iterations: Integer = Field(
        10, ge=1, le=100, description="Most Gauss-Newton iterations of one iterated-EKF update "
        "(1 = the EKF)."
    )
    iekf_tolerance_m: Length = Field(
        1e-9, description="The iterated EKF stops once no marker's iterate moves more than this."
    )
    gaussian_samples: Integer = Field(
        1000, gt=0, le=100_000, description="Kalman-family methods: draws from each posterior "
        "handed to observers per frame (posterior mass, clouds); reported as their ESS."
    )
    smoother: Literal["none", "ffbsi", "fixed_lag", "rts"] = Field(
        "none", description="Offline smoother run after the filter (engine.smoothing): 'ffbsi' "
        "(forward filtering, backward simulation) or 'fixed_lag' for the particle methods, "
        "'rts' (Rauch-Tung-Striebel) for the Kalman family; results then carry both."
    )
    smoother_trajectories: (
        Annotated[int, Strict(), Field(gt=0, le=100_000), INTEGER_EXPECTED] | None
    ) = Field(
        None, description="FFBSi: backward trajectories drawn (default max(1, particles // 10))."
    )
    smoother_lag_frames: Integer = Field(
        20, ge=1, le=10_000, description="Fixed-lag smoother: frames of lag L."
    )
    ffbsi_algorithm: Literal["auto", "exact", "rejection"] = Field(
        "auto", description="FFBSi backward draw: 'exact' O(N M) per frame and column, "
        "'rejection' (O(M) proposals, falling back on Metropolis-Hastings from the particle's "
        "ancestor), 'auto' exact while N M K <= 5e4."
    )
    ffbsi_tries: Integer = Field(
        10, ge=1, le=1000, description="FFBSi rejection: proposals per trajectory and frame "
        "before the Metropolis-Hastings fallback (which takes as many steps)."
    )

    @model_validator(mode="wrap")
    @classmethod
    def _by_method(cls, data: Any, handler: ValidatorFunctionWrapHandler) -> FilterSpec:
        """Validate ``data`` with its method's model first (fields it does not take are
        errors), then build the full record."""
        if isinstance(data, dict):
            method = data.get("method", DEFAULT_METHOD)
            if isinstance(method, str) and method in FILTER_METHOD_SPECS:
                _validate_for(method, data)
        result: FilterSpec = handler(data)
        return result

    @model_serializer(mode="wrap")
    def _method_fields(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        """The method's fields only: what its model accepts back."""
        dumped: dict[str, Any] = handler(self)
        taken = METHOD_FIELDS[self.method]
        return {key: value for key, value in dumped.items() if key in taken}

    @classmethod
    def __get_pydantic_json_schema__(
        cls, core_schema: CoreSchema, handler: GetJsonSchemaHandler
    ) -> JsonSchemaValue:
        """The union of the per-method models, discriminated by ``method``."""
        union = handler(_FILTER_UNION.core_schema)
        union["description"] = (
            "The estimator and its parameters: the fields of the chosen method (default "
            f"'{DEFAULT_METHOD}'); a field the method does not take is an error."
        )
        return union


def _validate_for(method: str, data: dict[str, Any]) -> None:
    """ValidationError naming every FilterSpec field in ``data`` that ``method`` does not take
    (rule ``not_used_by_method``) and every error of the others under ``method``'s model, in
    the order of ``data``."""
    taken = METHOD_FIELDS[method]
    unused = [key for key in data if key in FilterSpec.model_fields and key not in taken]
    fields = ", ".join(name for name in FilterSpec.model_fields if name in taken)
    errors: list[Any] = [
        {
            "type": PydanticCustomError(
                "not_used_by_method",
                "not used by method '{method}': leave {field} out (method '{method}' takes: "
                "{fields})",
                {"method": method, "field": key, "fields": fields},
            ),
            "loc": (key,),
            "input": data[key],
        }
        for key in unused
    ]
    try:
        FILTER_METHOD_SPECS[method].model_validate(
            {key: value for key, value in data.items() if key not in unused}
        )
    except ValidationError as error:
        errors += [_line_error(e) for e in error.errors()]
    if errors:
        order = {key: i for i, key in enumerate(data)}
        errors.sort(key=lambda e: order.get(e["loc"][0] if e["loc"] else "", len(order)))
        raise ValidationError.from_exception_data("FilterSpec", errors)


def _line_error(error: Any) -> Any:
    """One error of ``ValidationError.errors()`` as it was raised (its type, message, place and
    context), to raise again beside others."""
    message = str(error["msg"]).replace("{", "{{").replace("}", "}}")
    return {
        "type": PydanticCustomError(error["type"], message, error.get("ctx")),
        "loc": tuple(error["loc"]),
        "input": error.get("input"),
    }


_COMMON = ("method", "prior_std_m", "prior_offset_m", "prior_mean_m", "smoother")
_MOTION = ("motion_model", "process_noise_m", "accel_noise_m_s2", "prior_velocity_std_m_s")
_PARTICLE = ("particles", "resampling", "smoother_trajectories", "smoother_lag_frames",
             "ffbsi_algorithm", "ffbsi_tries")
_GAUSSIAN = ("gaussian_samples",)
_RIGID = ("ess_threshold", "angular_accel_noise_rad_s2", "prior_angular_velocity_std_rad_s",
          "rigid_noise", "rigid_layout", "rigid_markers", "layout_jitter_m")
_BY_KIND = {"particle": _PARTICLE, "gaussian": _GAUSSIAN, "grid": ()}
_OWN_FIELDS: dict[str, tuple[str, ...]] = {
    "sis": ("ess_threshold",),
    "regularized": ("bandwidth_scale",),
    "rigid": _RIGID,
    "iekf": ("iekf_iterations", "iekf_tolerance_m"),
    "ukf": ("ukf_alpha", "ukf_beta", "ukf_kappa"),
}
METHOD_FIELDS: dict[str, frozenset[str]] = {
    method: frozenset(
        _COMMON
        + (_MOTION if capabilities.kind != "grid" else ())
        + _BY_KIND[capabilities.kind]
        + _OWN_FIELDS.get(method, ())
    )
    for method, capabilities in CAPABILITIES.items()
}
"""The FilterSpec fields each method takes (by its kind, ``engine.methods``, and its own): the
one definition behind the per-method models, their errors and the serialised spec
(``method_fields`` drops the others from a dict)."""


def _literal(values: tuple[str, ...]) -> Any:
    """``Literal[values]`` for values known at import time."""
    return Literal.__getitem__(values)


def _method_model(method: str) -> type[BaseModel]:
    """The pydantic model of ``method``'s fields, each as FilterSpec defines it; ``method`` is
    its Literal (required but for the default method), ``smoother`` the Literal of the
    smoothers it supports."""
    fields: dict[str, Any] = {
        name: (info.annotation, info)
        for name, info in FilterSpec.model_fields.items()
        if name in METHOD_FIELDS[method] and name not in ("method", "smoother")
    }
    method_field = FilterSpec.model_fields["method"]
    method_default = DEFAULT_METHOD if method == DEFAULT_METHOD else ...
    smoothers = ("none", *CAPABILITIES[method].smoothers)
    if "motion_model" in fields:
        models = CAPABILITIES[method].motion_models
        fields["motion_model"] = (
            Annotated[_literal(models), _one_of("motion_model")],
            fields["motion_model"][1],
        )
    smoother_type: Any = Annotated[
        _literal(smoothers),
        _one_of(method, "smoother {got} does not work with method '{field}'; expected one of "
                "{expected}"),
    ]
    return create_model(
        f"{method.capitalize()}FilterSpec",
        __config__=_Spec.model_config,
        __doc__=f"method '{method}' and the FilterSpec fields it takes.",
        method=(_literal((method,)), Field(method_default, description=method_field.description)),
        smoother=(smoother_type, Field("none", description=(
            f"Offline smoother run after the filter (engine.smoothing); method '{method}' "
            f"supports {list(smoothers)}."))),
        **fields,
    )


FILTER_METHOD_SPECS: dict[str, type[BaseModel]] = {
    method: _method_model(method) for method in METHODS
}
"""Each method's own model (the members of FilterSpec's JSON-schema union)."""
_UNION: Any = Union.__getitem__(tuple(FILTER_METHOD_SPECS.values()))
_FILTER_UNION: TypeAdapter[Any] = TypeAdapter(Annotated[_UNION, Field(discriminator="method")])


def method_fields(filter_fields: dict[str, Any]) -> dict[str, Any]:
    """``filter_fields`` without the FilterSpec fields its method (default ``bootstrap``) does
    not take: for callers that share one base filter across methods (a study sweeping
    ``method``, the CLI's flags). An unknown method is left for validation to report."""
    method = filter_fields.get("method", DEFAULT_METHOD)
    taken = METHOD_FIELDS.get(method) if isinstance(method, str) else None
    if taken is None:
        return dict(filter_fields)
    return {
        key: value for key, value in filter_fields.items()
        if key in taken or key not in FilterSpec.model_fields
    }


class RunSpec(_Spec):
    """One run: a scene, a filter, the seed of every random draw, and what to report."""

    scene: SceneSpec
    filter: FilterSpec = Field(default_factory=FilterSpec)
    seed: Integer = Field(
        0, ge=0, le=MAX_SEED, description="Seed of every random draw of the run."
    )
    radii_mm: list[Annotated[float, Field(gt=0, le=MAX_RADIUS_MM)]] = Field(
        default_factory=lambda: [100.0], min_length=1, max_length=MAX_RADII
    )
    min_crossing_angle_deg: float = Field(
        5.0, gt=0, le=90, strict=True, description="Observability check: a marker is observable "
        "in a frame when the lines of sight of two cameras that see it cross at this angle or "
        "more (degrees, in (0, 90])."
    )
    cloud_every_frames: Integer = Field(
        10, ge=1, description="Keep a particle-cloud sample every this many frames."
    )
    cloud_particles: Integer = Field(
        200, ge=0, le=2000, description="Particles kept per marker per sampled frame (0: none)."
    )

