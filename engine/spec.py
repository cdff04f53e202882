"""Specifications of a run: the scene, the filter and the seed, as validated pydantic models.

A scene is either built from parts (cameras, obstacles, a rigid body and its motion) or given
as a recording (measured bearings and optionally the truth). ``{"preset": NAME, ...}`` starts
from a named preset (``engine.presets``) and overrides its fields. Every field carries its unit.
Validation errors name the field (pydantic's ``loc``) and the rule broken.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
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
    COPLANAR_TOLERANCE,
    FULL_TURN_RAD,
    MAX_ACCELERATION_M_S2,
    MAX_ANGLE_RAD,
    MAX_ANGULAR_ACCELERATION_RAD_S2,
    MAX_ANGULAR_RATE_RAD_S,
    MAX_BEARING_NOISE_STD_RAD,
    MAX_CAMERAS,
    MAX_DISTANCE_M,
    MAX_DISTORTION,
    MAX_FACTOR,
    MAX_FOCAL_PX,
    MAX_FRAME_PERIOD_S,
    MAX_FRAMES,
    MAX_IMAGE_SIZE_PX,
    MAX_MARKERS,
    MAX_OBSTACLES,
    MAX_OCCLUDERS,
    MAX_PIXEL_NOISE_STD_PX,
    MAX_POLYGON_VERTICES,
    MAX_RADII,
    MAX_RADIUS_MM,
    MAX_SPEED_M_S,
    MAX_TIME_CONSTANT_S,
    MAX_WAYPOINTS,
    MIN_FRAME_PERIOD_S,
    MIN_FRAMES,
)
from engine.methods import CAPABILITIES, METHOD_NAMES
from engine.methods import MethodName as _MethodLiteral
from engine.methods import MotionModelName as _MotionModelLiteral
from engine.occluders import polygon_plane_error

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
Point3 = tuple[Coordinate, Coordinate, Coordinate]
AnyPoint = Annotated[tuple[Coordinate, ...], Field(min_length=2, max_length=3)]
"""A point of a body or a motion: (x, y) in a planar scene, (x, y, z) in a 3D one (the scene
checks that every point has its dimension D)."""
PositiveFloat = Annotated[float, Field(gt=0)]
Length = Annotated[float, Field(gt=0, le=MAX_DISTANCE_M)]
"""A length or a per-frame std in metres: positive, at most ``MAX_DISTANCE_M``."""
Angle = Annotated[float, Field(ge=-MAX_ANGLE_RAD, le=MAX_ANGLE_RAD)]
Factor = Annotated[float, Field(ge=-MAX_FACTOR, le=MAX_FACTOR)]
BearingNoise = Annotated[float, Field(gt=0, le=MAX_BEARING_NOISE_STD_RAD)]
PixelNoise = Annotated[float, Field(gt=0, le=MAX_PIXEL_NOISE_STD_PX)]
Pixel = Annotated[float, Field(ge=-MAX_IMAGE_SIZE_PX, le=MAX_IMAGE_SIZE_PX)]
PixelCount = Annotated[int, Strict(), Field(ge=1, le=MAX_IMAGE_SIZE_PX), INTEGER_EXPECTED]
FocalLength = Annotated[float, Field(gt=0, le=MAX_FOCAL_PX)]
Distortion = Annotated[float, Field(ge=-MAX_DISTORTION, le=MAX_DISTORTION)]
HalfAngle = Annotated[float, Field(gt=0, le=180)]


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


MIN_DIRECTION_LENGTH = 1e-9
"""The shortest ``up`` (and ``look_at_m - position_m``, in m) a camera takes: shorter ones
underflow the norms of its look-at rotation (``engine.sensors.pinhole.look_at_rotation``)."""


def _field_error(model: str, field: str, value: Any, message: str) -> None:
    """Raise the ValidationError of ``message`` at ``field`` of ``model`` (from an
    after-validator, whose own errors name the model, not the field)."""
    error = ValueError(message)
    raise ValidationError.from_exception_data(model, [{
        "type": "value_error", "loc": (field,), "input": value, "ctx": {"error": error},
    }])


class CameraSpec(_Spec):
    """A camera measuring bearings in the plane (``kind`` "bearing", the default)."""

    kind: Literal["bearing"] = "bearing"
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


class PinholeCameraSpec(_Spec):
    """A pinhole camera reporting marker centroids in pixels, with OpenCV's conventions.

    Pose: either ``position_m`` + ``look_at_m`` (+ ``up``, default z up; the camera's x axis
    points right, y down, z forward), or OpenCV extrinsics ``rotation_rodrigues`` +
    ``translation_m`` (world to camera: x_cam = R(rvec) x_world + t). Intrinsics: ``focal_px``
    (fx = fy) or ``fx_px`` + ``fy_px``, ``principal_point_px`` (default the image centre
    (w / 2, h / 2)), ``image_size_px`` (width, height), Brown-Conrady distortion ``k1, k2, p1,
    p2, k3`` (OpenCV's order). A marker is seen when it is in front of the camera, projects inside
    the image, is within ``max_range_m`` and no occluder cuts the line of sight.
    """

    kind: Literal["pinhole"]
    position_m: Point3 | None = Field(None, description="Camera centre (with look_at_m).")
    look_at_m: Point3 | None = Field(None, description="Point the optical axis goes through.")
    up: Point3 = Field((0.0, 0.0, 1.0), description="World direction that is up in the image "
                       "(with look_at_m).")
    rotation_rodrigues: tuple[Angle, Angle, Angle] | None = Field(
        None, description="OpenCV rvec of the world-to-camera rotation (with translation_m)."
    )
    translation_m: Point3 | None = Field(
        None, description="OpenCV tvec: x_cam = R x_world + t (with rotation_rodrigues)."
    )
    focal_px: FocalLength | None = Field(None, description="fx = fy, in pixels.")
    fx_px: FocalLength | None = None
    fy_px: FocalLength | None = None
    principal_point_px: tuple[Pixel, Pixel] | None = Field(
        None, description="(cx, cy); default the image centre."
    )
    image_size_px: tuple[PixelCount, PixelCount] = Field(description="(width, height).")
    k1: Distortion = 0.0
    k2: Distortion = 0.0
    p1: Distortion = 0.0
    p2: Distortion = 0.0
    k3: Distortion = 0.0
    noise_std_px: PixelNoise | None = Field(
        None, description="This camera's centroid noise; default: the scene's noise_std_px."
    )
    max_range_m: Length | None = None

    @model_validator(mode="after")
    def _one_pose_one_focal(self) -> PinholeCameraSpec:
        look = (self.position_m, self.look_at_m)
        extrinsic = (self.rotation_rodrigues, self.translation_m)
        pose_forms = "position_m + look_at_m (+ up), or rotation_rodrigues + translation_m"
        if any(v is not None for v in look) and any(v is not None for v in extrinsic):
            raise ValueError(f"give exactly one camera pose: {pose_forms}, not both")
        if not all(v is not None for v in look) and not all(v is not None for v in extrinsic):
            raise ValueError(f"give exactly one complete camera pose: {pose_forms}")
        if self.position_m is not None and self.look_at_m is not None:
            view = np.subtract(self.look_at_m, self.position_m)
            if not np.any(view):
                raise ValueError("look_at_m must differ from position_m")
            view_norm = float(np.linalg.norm(view))
            if view_norm < MIN_DIRECTION_LENGTH:
                _field_error("PinholeCameraSpec", "look_at_m", self.look_at_m, (
                    f"look_at_m must be at least {MIN_DIRECTION_LENGTH:g} m from position_m "
                    f"(it is {view_norm:.3g} m away)"))
            up = np.asarray(self.up, dtype=float)
            if not np.any(up):
                _field_error("PinholeCameraSpec", "up", self.up, "up must be a non-zero "
                             "direction")
            up_norm = float(np.linalg.norm(up))
            if up_norm < MIN_DIRECTION_LENGTH:
                _field_error("PinholeCameraSpec", "up", self.up, (
                    f"up must have length at least {MIN_DIRECTION_LENGTH:g} (any direction "
                    f"works scaled up; its length is {up_norm:.3g})"))
            sine = np.linalg.norm(np.cross(view, up)) / (view_norm * up_norm)
            if sine < 1e-6:
                _field_error("PinholeCameraSpec", "up", self.up, "up must not be parallel to "
                             "the view direction (look_at_m - position_m)")
        elif self.up != (0.0, 0.0, 1.0):
            raise ValueError("up orients a look_at_m camera: leave it out with "
                             "rotation_rodrigues + translation_m")
        single = self.focal_px is not None
        pair = (self.fx_px is not None, self.fy_px is not None)
        if single == any(pair) or (not single and not all(pair)):
            raise ValueError("give exactly one focal length: focal_px, or fx_px and fy_px")
        width, height = self.image_size_px
        cx, cy = self.principal_point
        if not (0 <= cx <= width and 0 <= cy <= height):  # only a given one can be outside
            outside = ValueError(f"principal_point_px ({cx}, {cy}) must lie inside the image "
                                 f"[0, {width}] x [0, {height}]")
            raise ValidationError.from_exception_data("PinholeCameraSpec", [{
                "type": "value_error", "loc": ("principal_point_px",),
                "input": self.principal_point_px, "ctx": {"error": outside},
            }])
        return self

    @property
    def focal_lengths_px(self) -> tuple[float, float]:
        """(fx, fy): ``focal_px`` twice, or ``fx_px``, ``fy_px``."""
        if self.focal_px is not None:
            return self.focal_px, self.focal_px
        assert self.fx_px is not None and self.fy_px is not None
        return self.fx_px, self.fy_px

    @property
    def principal_point(self) -> tuple[float, float]:
        """(cx, cy): ``principal_point_px``, or the image centre (width / 2, height / 2)."""
        if self.principal_point_px is not None:
            return self.principal_point_px
        return self.image_size_px[0] / 2, self.image_size_px[1] / 2

    @property
    def distortion(self) -> tuple[float, float, float, float, float]:
        """(k1, k2, p1, p2, k3), OpenCV's order."""
        return self.k1, self.k2, self.p1, self.p2, self.k3


CAMERA_KINDS = ("bearing", "pinhole")


def _camera_of_its_kind(value: Any, handler: ValidatorFunctionWrapHandler) -> Any:
    """Validate a camera by its ``kind`` (default "bearing") with that kind's model only, so
    that errors name the camera's own fields (``scene.cameras.0.position_m.0``)."""
    if not isinstance(value, dict):
        return handler(value)
    kind = value.get("kind", "bearing")
    if kind == "pinhole":
        return PinholeCameraSpec.model_validate(value)
    if kind == "bearing":
        return CameraSpec.model_validate(value)
    raise PydanticCustomError(
        "union_tag_invalid", "unknown camera kind {got}; expected 'bearing' or 'pinhole'",
        {"got": repr(kind)},
    )


AnyCameraSpec = Annotated[CameraSpec | PinholeCameraSpec, WrapValidator(_camera_of_its_kind)]
"""A camera of either kind, chosen by ``kind`` (absent: "bearing")."""


class ObstacleSpec(_Spec):
    """An opaque line segment."""

    start_m: Point
    end_m: Point

    @model_validator(mode="after")
    def _has_length(self) -> ObstacleSpec:
        if self.start_m == self.end_m:
            raise ValueError("an obstacle must have non-zero length (start_m != end_m)")
        return self


class BoxOccluderSpec(_Spec):
    """An opaque box (3D scenes): centre, full edge lengths, rotation about the vertical z."""

    kind: Literal["box"] = "box"
    centre_m: Point3
    size_m: tuple[Length, Length, Length]
    yaw_rad: Angle = 0.0


class PolygonOccluderSpec(_Spec):
    """An opaque planar polygon (3D scenes: a wall, a panel, a table top): 3+ coplanar
    vertices in order (convex or not, not self-intersecting)."""

    kind: Literal["polygon"] = "polygon"
    vertices_m: list[Point3] = Field(min_length=3, max_length=MAX_POLYGON_VERTICES)

    @field_validator("vertices_m")
    @classmethod
    def _planar(cls, value: list[Point3]) -> list[Point3]:
        points = np.asarray(value, dtype=float)
        extent = float(np.linalg.norm(points[:, None] - points[None], axis=-1).max())
        if extent == 0 or np.linalg.svd(points - points.mean(axis=0))[1][1] <= 1e-12 * extent:
            raise ValueError("a polygon needs 3+ vertices that are not all on one line")
        error = polygon_plane_error(points)
        if error > COPLANAR_TOLERANCE * extent:
            raise ValueError(
                f"a polygon's vertices must be coplanar: one is {error:.3g} m from their plane "
                f"(tolerance {COPLANAR_TOLERANCE:g} x the polygon's size, {extent:.3g} m)"
            )
        return value


OccluderSpec = Annotated[BoxOccluderSpec | PolygonOccluderSpec, Field(discriminator="kind")]

Normal = tuple[Factor, Factor, Factor]


class CubeBody(_Spec):
    """The cube: its 8 vertices. Planar scenes: the thesis' cube drawn in oblique projection;
    3D scenes: the real cube (its outward vertex normals for self-occlusion)."""

    kind: Literal["cube"] = "cube"
    edge_m: Length = 2.1
    projection_scale: float = Field(
        0.5, ge=0, le=MAX_FACTOR, description="Depth scale of the projection (planar scenes)."
    )
    projection_angle_rad: Angle = Field(
        math.pi / 6, description="Direction of the projected depth axis (planar scenes)."
    )
    visibility_half_angle_deg: HalfAngle | None = Field(
        None, description="3D scenes: a marker is hidden from a camera more than this angle "
        "off its outward normal (the cube hides its far vertices); default: seen all around."
    )


class MarkersBody(_Spec):
    """Any rigid marker layout, as offsets from the body centre in the body frame: (x, y) in a
    planar scene, (x, y, z) in a 3D one, with optional outward ``normals`` (3D)."""

    kind: Literal["markers"] = "markers"
    offsets_m: list[AnyPoint] = Field(min_length=1, max_length=MAX_MARKERS)
    normals: list[Normal] | None = Field(
        None, max_length=MAX_MARKERS, description="3D scenes: each marker's outward direction "
        "in the body frame (any non-zero length), for visibility_half_angle_deg."
    )
    visibility_half_angle_deg: HalfAngle | None = Field(
        None, description="3D scenes with normals: a marker is hidden from a camera more than "
        "this angle off its normal; default: seen all around."
    )

    @model_validator(mode="after")
    def _rows(self) -> MarkersBody:
        if len({len(row) for row in self.offsets_m}) > 1:
            raise SpecError("scene.body.offsets_m", "every offset has the same length: all "
                            "(x, y) in a planar scene or all (x, y, z) in a 3D one")
        if self.normals is not None:
            if len(self.normals) != len(self.offsets_m):
                raise SpecError("scene.body.normals", f"expected one normal per marker: "
                                f"{len(self.normals)} for {len(self.offsets_m)} offsets")
            for m, normal in enumerate(self.normals):
                if not any(normal):
                    raise SpecError(f"scene.body.normals.{m}", "a normal must be non-zero")
        if self.visibility_half_angle_deg is not None and self.normals is None:
            raise SpecError("scene.body.visibility_half_angle_deg", "needs scene.body.normals "
                            "(the direction each marker faces)")
        return self


BodySpec = Annotated[CubeBody | MarkersBody, Field(discriminator="kind")]


AngularRate = Annotated[float, Field(ge=-MAX_ANGULAR_RATE_RAD_S, le=MAX_ANGULAR_RATE_RAD_S)]
RotationVector = tuple[Angle, Angle, Angle]


class SpinOrientation(_Spec):
    """3D orientation at constant angular velocity: R(t) = exp(rate t [axis]x) R0, R0 =
    exp([initial_rotvec_rad]x) (rotation vectors: axis times angle in rad)."""

    kind: Literal["spin"] = "spin"
    axis: Normal = Field(description="Rotation axis in the world frame (any non-zero length).")
    rate_rad_s: AngularRate
    initial_rotvec_rad: RotationVector = (0.0, 0.0, 0.0)

    @field_validator("axis")
    @classmethod
    def _non_zero(cls, value: Normal) -> Normal:
        if not any(value):
            raise ValueError("the spin axis must be non-zero")
        return value


class WaypointsOrientation(_Spec):
    """3D orientation through key orientations (rotation vectors) at key times, slerped between
    them and held before the first and after the last."""

    kind: Literal["waypoints"] = "waypoints"
    times_s: list[Annotated[float, Field(ge=0, le=MAX_FRAMES * MAX_FRAME_PERIOD_S)]] = Field(
        min_length=2, max_length=MAX_WAYPOINTS, description="Strictly increasing key times."
    )
    rotvecs_rad: list[RotationVector] = Field(min_length=2, max_length=MAX_WAYPOINTS)

    @model_validator(mode="after")
    def _keys(self) -> WaypointsOrientation:
        if len(self.rotvecs_rad) != len(self.times_s):
            raise ValueError(f"expected one rotation vector per key time: {len(self.rotvecs_rad)}"
                             f" rotvecs_rad for {len(self.times_s)} times_s")
        if any(b <= a for a, b in zip(self.times_s, self.times_s[1:], strict=False)):
            raise ValueError("times_s must be strictly increasing")
        return self


OrientationSpec = Annotated[SpinOrientation | WaypointsOrientation, Field(discriminator="kind")]


class _Rotating(_Spec):
    rotation_rad: Angle = Field(
        0.0, description="Body rotation at t = 0 (3D scenes: about the vertical z)."
    )
    rotation_rate_rad_s: float = Field(
        0.0, ge=-MAX_ANGULAR_RATE_RAD_S, le=MAX_ANGULAR_RATE_RAD_S,
        description="Body rotation speed (3D scenes: about the vertical z).",
    )
    orientation: OrientationSpec | None = Field(
        None, description="3D scenes: the body's orientation over time (instead of "
        "rotation_rad / rotation_rate_rad_s)."
    )

    @model_validator(mode="after")
    def _one_rotation(self) -> _Rotating:
        planar = set(PLANAR_ROTATION_FIELDS) & self.model_fields_set
        if self.orientation is not None and planar:
            raise SpecError(f"scene.motion.{min(planar)}", "give the rotation either as "
                            "orientation (3D) or as rotation_rad / rotation_rate_rad_s, not both")
        return self

    @model_serializer(mode="wrap")
    def _one_rotation_dumped(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        """Without ``rotation_rad`` / ``rotation_rate_rad_s`` when ``orientation`` is given
        (they are then unused, at their defaults), so that a dumped motion validates again."""
        dumped: dict[str, Any] = handler(self)
        if self.orientation is None:
            return dumped
        return {key: value for key, value in dumped.items()
                if key not in PLANAR_ROTATION_FIELDS}


PLANAR_ROTATION_FIELDS = ("rotation_rad", "rotation_rate_rad_s")
"""The rotation fields of a line, circle or waypoints motion that ``orientation`` replaces."""


class ReferenceMotion(_Spec):
    """The thesis' path: centre (-10 + 20 t, 1.5 sin(2 pi t)) m, rotation (pi/2) t, t in s
    (3D scenes: at height ``height_m``, the rotation about the vertical z)."""

    kind: Literal["reference"] = "reference"
    height_m: Coordinate = Field(0.0, description="3D scenes: the path's height z.")


class LineMotion(_Rotating):
    """Straight line from start to end at constant speed over the run."""

    kind: Literal["line"] = "line"
    start_m: AnyPoint
    end_m: AnyPoint


class CircleMotion(_Rotating):
    """Constant-speed circle (3D scenes: in the horizontal plane through centre_m)."""

    kind: Literal["circle"] = "circle"
    centre_m: AnyPoint | None = Field(None, description="Default: the origin.")
    radius_m: Length
    revolutions: Factor = Field(1.0, description="Turns over the whole run.")
    start_angle_rad: Angle = 0.0


class WaypointsMotion(_Rotating):
    """Smooth (cubic spline) interpolation through waypoints reached at evenly spaced times."""

    kind: Literal["waypoints"] = "waypoints"
    points_m: list[AnyPoint] = Field(min_length=2, max_length=MAX_WAYPOINTS)


class FigureEightMotion(_Spec):
    """3D scenes: a horizontal figure-eight (lemniscate of Gerono) about ``centre_m``:
    x = cx + (a/2) sin(phi), y = cy + (b/2) sin(2 phi), z = cz + bob sin(2 phi), (a, b) =
    ``size_m``, phi = start_phase_rad + 2 pi t / period at the period whose mean speed over a
    loop is ``mean_speed_m_s`` (``engine.poses3d.figure_eight_path``). The body's x axis
    follows the horizontal direction of travel when ``yaw_follows_path``, and the body banks into
    the turns by ``tilt_rad`` sin(phi) (a roll about its own x axis)."""

    kind: Literal["figure_eight"] = "figure_eight"
    centre_m: Point3 = (0.0, 0.0, 0.0)
    size_m: tuple[Length, Length] = Field(description="Full extent along x and along y.")
    mean_speed_m_s: float = Field(gt=0, le=MAX_SPEED_M_S)
    start_phase_rad: Angle = 0.0
    bob_amplitude_m: float = Field(0.0, ge=0, le=MAX_DISTANCE_M, description="Vertical bob, "
                                   "twice per loop.")
    yaw_follows_path: Boolean = True
    tilt_rad: Angle = Field(0.0, description="Bank angle amplitude.")


class RandomWalkMotion(_Spec):
    """Every marker moves as its own random walk, the per-marker filters' model exactly:
    x_0 = start_m + offset_m (the body's layout), x_k = x_{k-1} + step_std_m w_k, w_k ~ N(0, I_2).

    The walk is drawn from a Generator seeded by ``seed`` (part of the scene, so the truth is a
    function of the scene spec alone and the same truth can be filtered with many run seeds).
    With ``step_std_m`` equal to the filter's ``process_noise_m`` the posterior Cramér-Rao bound
    of the run is a strict lower bound.
    """

    kind: Literal["random_walk"] = "random_walk"
    start_m: AnyPoint | None = Field(None, description="Default: the origin.")
    step_std_m: Length = Field(0.1, description="Step std per frame of every marker.")
    seed: Integer = Field(0, ge=0, le=MAX_SEED, description="Seed of the walk's Generator.")


NullablePoint = Annotated[tuple[Coordinate | None, ...], Field(min_length=2, max_length=3)]
"""A recorded position: (x, y) or (x, y, z), null where not recorded."""
MarkerIndex = Annotated[int, Strict(), Field(ge=1, le=MAX_MARKERS), INTEGER_EXPECTED]


class ExplicitMotion(_Spec):
    """Uploaded truth: per-frame marker positions ``(T, M, D)``; null where not recorded.

    3D scenes: ``segments`` (1-based marker groups, such as a limb's cluster) give each marker
    of a group a normal pointing away from the group's centroid in every frame (the centroid of
    the group's recorded markers), which ``visibility_half_angle_deg`` uses as a body's normals.
    """

    kind: Literal["explicit"] = "explicit"
    positions_m: list[Annotated[list[NullablePoint], Field(max_length=MAX_MARKERS)]] = Field(
        min_length=MIN_FRAMES, max_length=MAX_FRAMES
    )
    segments: list[list[MarkerIndex]] | None = Field(
        None, max_length=MAX_MARKERS, description="3D scenes: marker groups (1-based) whose "
        "per-frame centroid each member's normal points away from."
    )
    visibility_half_angle_deg: HalfAngle | None = Field(
        None, description="3D scenes with segments: a marker is hidden from a camera more "
        "than this angle off its normal; default: seen all around."
    )

    @field_validator("positions_m")
    @classmethod
    def _rectangular(
        cls, value: list[list[tuple[float | None, ...]]]
    ) -> list[list[tuple[float | None, ...]]]:
        markers = len(value[0])
        path = "scene.motion.positions_m"
        if markers == 0:
            raise SpecError(f"{path}.0", "expected (T, M, D) positions with M >= 1 markers")
        width = len(value[0][0])
        for k, frame in enumerate(value):
            if len(frame) != markers:
                raise SpecError(
                    f"{path}.{k}",
                    f"expected (T, M, D) positions: frame {k} has {len(frame)} markers, "
                    f"frame 0 has {markers}",
                )
            for m, row in enumerate(frame):
                if len(row) != width:
                    raise SpecError(
                        f"{path}.{k}.{m}",
                        f"expected (T, M, D) positions: frame {k}, marker {m + 1} has "
                        f"{len(row)} coordinates, frame 0's first marker {width}",
                    )
                _whole_point(f"{path}.{k}.{m}", row)
        return value

    @model_validator(mode="after")
    def _segments(self) -> ExplicitMotion:
        markers = len(self.positions_m[0])
        seen: set[int] = set()
        for g, group in enumerate(self.segments or []):
            for index in group:
                if index > markers or index in seen:
                    why = f"> M = {markers}" if index > markers else "in two segments"
                    raise SpecError(f"scene.motion.segments.{g}", f"marker {index} {why}")
                seen.add(index)
        if self.visibility_half_angle_deg is not None and self.segments is None:
            raise SpecError("scene.motion.visibility_half_angle_deg", "needs "
                            "scene.motion.segments (the groups the normals point away from)")
        return self


def _whole_point(path: str, point: tuple[float | None, ...]) -> None:
    """SpecError at ``path`` for a point with some coordinates null and others numbers."""
    nulls = sum(c is None for c in point)
    if 0 < nulls < len(point):
        shown = ", ".join("null" if c is None else f"{c:g}" for c in point)
        raise SpecError(path, f"a point is all null (not observed) or all numbers: got "
                        f"[{shown}]")


MotionSpec = Annotated[
    ReferenceMotion
    | LineMotion
    | CircleMotion
    | WaypointsMotion
    | FigureEightMotion
    | ExplicitMotion
    | RandomWalkMotion,
    Field(discriminator="kind"),
]


def _null_pair(value: Any) -> Any:
    return (None, None) if value is None else value


Centroid = Annotated[tuple[Pixel | None, Pixel | None], BeforeValidator(_null_pair)]
"""A recorded centroid (u, v) in pixels inside its camera's image; null = not observed (a
centroid with one null coordinate is an error, ``_check_centroids``)."""


class RecordingSpec(_Spec):
    """Measurements and optional truth: bearings ``(T, M, C)`` in radians for bearing cameras,
    or pixel centroids ``(T, M, C, 2)`` for pinhole cameras (null = not observed)."""

    bearings_rad: (
        list[
            Annotated[
                list[Annotated[list[Angle | None], Field(max_length=MAX_CAMERAS)]],
                Field(max_length=MAX_MARKERS),
            ]
        ]
        | None
    ) = Field(None, min_length=MIN_FRAMES, max_length=MAX_FRAMES)
    centroids_px: (
        list[
            Annotated[
                list[Annotated[list[Centroid], Field(max_length=MAX_CAMERAS)]],
                Field(max_length=MAX_MARKERS),
            ]
        ]
        | None
    ) = Field(None, min_length=MIN_FRAMES, max_length=MAX_FRAMES)
    truth_m: (
        list[Annotated[list[NullablePoint], Field(max_length=MAX_MARKERS)]] | None
    ) = Field(None, max_length=MAX_FRAMES)

    @model_validator(mode="after")
    def _one_measurement(self) -> RecordingSpec:
        if (self.bearings_rad is None) == (self.centroids_px is None):
            raise ValueError("a recording has exactly one of bearings_rad (bearing cameras) or "
                             "centroids_px (pinhole cameras)")
        return self

    @property
    def measurement_name(self) -> str:
        """``bearings_rad`` or ``centroids_px``: the measurements it holds."""
        return "bearings_rad" if self.bearings_rad is not None else "centroids_px"

    @property
    def measurements(self) -> list[Any]:
        """The recorded measurements, ``(T, M, C)`` bearings or ``(T, M, C, 2)`` centroids."""
        rows = self.bearings_rad if self.bearings_rad is not None else self.centroids_px
        assert rows is not None
        return rows


SIMULATION_ONLY_FIELDS = ("body", "motion", "frames", "obstacles", "occluders", "dropout_p")
"""Scene fields a recording replaces (its bearings are the capture, its length the frames)."""
EXPLICIT_MOTION_REPLACES = ("body", "frames")
"""Scene fields an explicit motion replaces (its positions are the truth, its length the
frames)."""


_PLANAR_ONLY = ("obstacles", "noise_std_rad")
_THREE_D_ONLY = ("occluders", "noise_std_px")


class SceneSpec(_Spec):
    """A capture scene: ``body`` + ``motion`` to simulate, or ``recording`` to filter data.

    Its cameras' kind sets its dimension D (``dimension``): bearing cameras a planar scene
    (D = 2: segment ``obstacles``, 2D points), pinhole cameras a 3D one (D = 3: ``occluders``,
    3D points, centroids in pixels); every point of the body, motion, recording and prior has D
    coordinates.

    With a recording or an explicit motion, ``frames`` comes from the data (given, it must be
    equal), and the fields the data replaces (``SIMULATION_ONLY_FIELDS``,
    ``EXPLICIT_MOTION_REPLACES``) are errors rather than silently ignored; a preset's values of
    those fields simply do not apply.
    """

    cameras: list[AnyCameraSpec] = Field(
        min_length=1, max_length=MAX_CAMERAS, description="All of one kind: 'bearing' "
        "(default; a planar scene) or 'pinhole' (a 3D scene)."
    )
    obstacles: list[ObstacleSpec] = Field(
        default_factory=list, max_length=MAX_OBSTACLES, description="Planar scenes: opaque "
        "segments."
    )
    occluders: list[OccluderSpec] = Field(
        default_factory=list, max_length=MAX_OCCLUDERS, description="3D scenes: opaque boxes "
        "and polygons."
    )
    body: BodySpec | None = None
    motion: MotionSpec | None = None
    frames: Integer = Field(
        201, ge=MIN_FRAMES, le=MAX_FRAMES,
        description="Number of frames T (a recording or an explicit motion: its length).",
    )
    frame_period_s: float = Field(1 / 200, ge=MIN_FRAME_PERIOD_S, le=MAX_FRAME_PERIOD_S)
    noise_std_rad: BearingNoise = Field(
        math.pi / 180, description="Planar scenes: the cameras' bearing noise std."
    )
    noise_std_px: PixelNoise = Field(
        0.3, description="3D scenes: the cameras' centroid noise std in pixels."
    )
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
            _scene_noise_over_preset_cameras(base, overrides)
            data = _deep_merge(base, overrides)
        return _frames_from_data(data)

    @model_serializer(mode="wrap")
    def _fields_of_its_dimension(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        """Without the fields of the other dimension (planar: ``occluders``, ``noise_std_px``;
        3D: ``obstacles``, ``noise_std_rad``), which it does not use."""
        dumped: dict[str, Any] = handler(self)
        unused = _PLANAR_ONLY if self.dimension == 3 else _THREE_D_ONLY
        return {key: value for key, value in dumped.items() if key not in unused}

    @property
    def dimension(self) -> int:
        """D: 3 with pinhole cameras, 2 with bearing cameras."""
        return 3 if self.cameras[0].kind == "pinhole" else 2

    @property
    def bearing_cameras(self) -> list[CameraSpec]:
        """The cameras of a planar scene (a TypeError in a 3D one)."""
        cameras = [c for c in self.cameras if isinstance(c, CameraSpec)]
        if len(cameras) != len(self.cameras):
            raise TypeError("a 3D scene has pinhole cameras")
        return cameras

    @property
    def pinhole_cameras(self) -> list[PinholeCameraSpec]:
        """The cameras of a 3D scene (a TypeError in a planar one)."""
        cameras = [c for c in self.cameras if isinstance(c, PinholeCameraSpec)]
        if len(cameras) != len(self.cameras):
            raise TypeError("a planar scene has bearing cameras")
        return cameras

    @model_validator(mode="after")
    def _consistent(self) -> SceneSpec:
        self._one_kind_of_camera()
        _check_dimension(self)
        _check_scene_noise_applies(self)
        if self.recording is not None:
            self._nothing_simulated()
            _check_recording(self.recording, len(self.cameras), self.dimension)
            if self.dimension == 3:
                _check_centroids(self.recording, self.pinhole_cameras)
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

    def _one_kind_of_camera(self) -> None:
        first = self.cameras[0].kind
        for c, camera in enumerate(self.cameras):
            if camera.kind != first:
                raise SpecError(f"scene.cameras.{c}.kind", f"all cameras of a scene share one "
                                f"kind: camera 0 is '{first}', camera {c} '{camera.kind}'")

    def _nothing_simulated(self) -> None:
        """SpecError for a field that only shapes a simulated capture, beside a recording."""
        assert self.recording is not None
        why = f"scene.recording's {self.recording.measurement_name} are the capture"
        for name in ("body", "motion"):
            if getattr(self, name) is not None:
                raise SpecError(f"scene.{name}", f"not used with a recording ({why}): leave "
                                f"scene.{name} out")
        for name in ("obstacles", "occluders"):
            if getattr(self, name):
                raise SpecError(f"scene.{name}", f"not used with a recording ({why}: its "
                                f"occlusions are already in it): leave scene.{name} out")
        if self.dropout_p:
            missing = self.recording.measurement_name.split("_")[0]
            raise SpecError("scene.dropout_p", f"not used with a recording ({why}: missing "
                            f"{missing} are null): leave scene.dropout_p out")
        for c, camera in enumerate(self.cameras):
            if isinstance(camera, PinholeCameraSpec):
                if camera.max_range_m is not None:
                    raise SpecError(f"scene.cameras.{c}.max_range_m", f"not used with a "
                                    f"recording ({why}: what a camera did not see is null): "
                                    "leave it out")
                continue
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
        recording = scene["recording"]
        name = "bearings_rad" if _data_rows(recording, "bearings_rad") is not None else (
            "centroids_px")
        source = f"scene.recording.{name}"
        rows = _data_rows(recording, name)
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


SCENE_NOISE_FIELDS = ("noise_std_rad", "noise_std_px")
"""The scene's noise levels (planar, 3D): the default of each camera that gives none of its
own (the camera field of the same name)."""


def _scene_noise_over_preset_cameras(base: dict[str, Any], overrides: dict[str, Any]) -> None:
    """A scene noise level given beside a preset whose cameras it keeps (no ``cameras`` among
    ``overrides``) applies to those cameras: their own value of it (the 3D presets give each
    camera ``noise_std_px``) is dropped from ``base``, as a planar preset's cameras have none
    and take ``noise_std_rad``."""
    cameras = base.get("cameras")
    if "cameras" in overrides or not isinstance(cameras, list):
        return
    given = [name for name in SCENE_NOISE_FIELDS if name in overrides]
    if given:
        base["cameras"] = [
            {k: v for k, v in camera.items() if k not in given}
            if isinstance(camera, dict) else camera
            for camera in cameras
        ]


def _noise_field(scene: SceneSpec) -> str:
    return "noise_std_rad" if scene.dimension == 2 else "noise_std_px"


def _every_camera_has_its_noise(cameras: list[Any], name: str) -> bool:
    return all(
        (camera.get(name) if isinstance(camera, dict) else getattr(camera, name, None))
        is not None
        for camera in cameras
    )


def _check_scene_noise_applies(scene: SceneSpec) -> None:
    """SpecError naming the scene's noise level when it is not its default and applies to no
    camera (every camera gives its own): a value set there would silently change nothing."""
    name = _noise_field(scene)
    if getattr(scene, name) == SceneSpec.model_fields[name].default:
        return
    if _every_camera_has_its_noise(scene.cameras, name):
        raise SpecError(f"scene.{name}", f"not used: every camera gives its own "
                        f"scene.cameras.i.{name}, which it is only the default of; set the "
                        f"cameras' {name} or leave theirs out")


def _check_dimension(scene: SceneSpec) -> None:
    """SpecError naming the first field that does not fit the scene's dimension D (its cameras'
    kind): planar-only fields in a 3D scene, 3D-only fields in a planar one, points whose
    length is not D."""
    d = scene.dimension
    planar = d == 2
    kind = "planar (bearing-camera)" if planar else "3D (pinhole-camera)"
    if planar and scene.occluders:
        raise SpecError("scene.occluders", "occluders (boxes, polygons) are for 3D scenes "
                        "(pinhole cameras): a planar scene has segment scene.obstacles")
    if not planar and scene.obstacles:
        raise SpecError("scene.obstacles", "segment obstacles are for planar scenes (bearing "
                        "cameras): a 3D scene has scene.occluders (boxes, polygons)")
    wrong_noise = "noise_std_px" if planar else "noise_std_rad"
    if getattr(scene, wrong_noise) != SceneSpec.model_fields[wrong_noise].default:
        other = "noise_std_rad" if planar else "noise_std_px"
        raise SpecError(f"scene.{wrong_noise}", f"not used in a {kind} scene: its cameras' "
                        f"noise is scene.{other}")

    def points(path: str, rows: Any, indexed: bool = True) -> None:
        for i, row in enumerate(rows):
            if len(row) != d:
                raise SpecError(f"{path}.{i}" if indexed else path, f"expected {d} coordinates "
                                f"in a {kind} scene, got {len(row)}")

    def only_3d(path: str, given: bool) -> None:
        if planar and given:
            raise SpecError(path, "only in 3D scenes (pinhole cameras)")

    body = scene.body
    if isinstance(body, MarkersBody):
        points("scene.body.offsets_m", body.offsets_m)
        only_3d("scene.body.normals", body.normals is not None)
    if body is not None:
        only_3d("scene.body.visibility_half_angle_deg", body.visibility_half_angle_deg is not None)
    if isinstance(body, CubeBody) and not planar:
        for name in ("projection_scale", "projection_angle_rad"):
            if getattr(body, name) != CubeBody.model_fields[name].default:
                raise SpecError(f"scene.body.{name}", "the planar cube's drawing: a 3D scene's "
                                "cube is the real cube, leave it out")
    motion = scene.motion
    if motion is None:
        return
    only_3d("scene.motion", isinstance(motion, FigureEightMotion))
    only_3d("scene.motion.height_m", isinstance(motion, ReferenceMotion) and motion.height_m != 0)
    if isinstance(motion, _Rotating):
        only_3d("scene.motion.orientation", motion.orientation is not None)
    for name in ("start_m", "end_m", "centre_m"):
        value = getattr(motion, name, None)
        if value is not None:
            points(f"scene.motion.{name}", [value], indexed=False)
    if isinstance(motion, WaypointsMotion):
        points("scene.motion.points_m", motion.points_m)
    if isinstance(motion, ExplicitMotion):
        points("scene.motion.positions_m.0", motion.positions_m[0][:1])
        only_3d("scene.motion.segments", motion.segments is not None)
        only_3d("scene.motion.visibility_half_angle_deg",
                motion.visibility_half_angle_deg is not None)


def _check_recording(recording: RecordingSpec, cameras: int, dimension: int) -> None:
    """SpecError naming the first row of the recording whose shape is wrong."""
    name = recording.measurement_name
    wanted = "bearings_rad" if dimension == 2 else "centroids_px"
    if name != wanted:
        kind = "bearing" if dimension == 2 else "pinhole"
        raise SpecError(f"scene.recording.{name}", f"the scene's cameras are {kind} cameras: "
                        f"their recording is scene.recording.{wanted}")
    rows = recording.measurements
    frames, markers = len(rows), len(rows[0])
    path = f"scene.recording.{name}"
    shape, what = ("(T, M, C)", "bearings") if dimension == 2 else ("(T, M, C, 2)", "centroids")
    trailing = "" if dimension == 2 else ", 2"
    expected = (f"expected shape {shape} = ({frames}, {markers}, {cameras}{trailing}) (C = the "
                "cameras)")
    if markers == 0:
        raise SpecError(f"{path}.0", f"expected {shape} {what} with M >= 1 markers")
    for k, frame in enumerate(rows):
        if len(frame) != markers:
            raise SpecError(f"{path}.{k}", f"{expected}: frame {k} has {len(frame)} markers, "
                            f"frame 0 has {markers}")
        for m, row in enumerate(frame):
            if len(row) != cameras:
                raise SpecError(f"{path}.{k}.{m}", f"{expected}: frame {k}, marker {m + 1} has "
                                f"{len(row)} {what} for {cameras} cameras")
    truth = recording.truth_m
    if truth is None:
        return
    path = "scene.recording.truth_m"
    expected = (
        f"expected shape (T, M, {dimension}) = ({frames}, {markers}, {dimension}) to match "
        f"scene.recording.{name}"
    )
    if len(truth) != frames:
        raise SpecError(path, f"{expected}: it has {len(truth)} frames")
    for k, positions in enumerate(truth):
        if len(positions) != markers:
            raise SpecError(f"{path}.{k}", f"{expected}: frame {k} has {len(positions)} markers")
        for m, position in enumerate(positions):
            if len(position) != dimension:
                raise SpecError(f"{path}.{k}.{m}", f"{expected}: frame {k}, marker {m + 1} has "
                                f"{len(position)} coordinates")
            _whole_point(f"{path}.{k}.{m}", position)


def _check_centroids(recording: RecordingSpec, cameras: list[PinholeCameraSpec]) -> None:
    """SpecError naming the first centroid (of a recording of the right shape) with one
    coordinate null and the other a number, then the first that lies outside its camera's
    image [0, width) x [0, height) (a camera reports only what it images)."""
    path = "scene.recording.centroids_px"
    pixels = np.array(recording.measurements, dtype=float)  # (T, M, C, 2), null -> NaN
    missing = np.isnan(pixels)
    half = np.argwhere(missing[..., 0] != missing[..., 1])
    if half.size:
        k, m, c = (int(i) for i in half[0])
        shown = ", ".join("null" if math.isnan(x) else f"{x:g}" for x in pixels[k, m, c])
        raise SpecError(f"{path}.{k}.{m}.{c}", f"a centroid is null (not seen) or two numbers: "
                        f"got [{shown}] (frame {k}, marker {m + 1}, camera {c})")
    size = np.array([camera.image_size_px for camera in cameras], dtype=float)  # (C, 2)
    with np.errstate(invalid="ignore"):
        outside = ((pixels < 0) | (pixels >= size)).any(axis=-1)  # NaN: False (not seen)
    where = np.argwhere(outside)
    if where.size:
        k, m, c = (int(i) for i in where[0])
        u, v = pixels[k, m, c]
        width, height = cameras[c].image_size_px
        raise SpecError(f"{path}.{k}.{m}.{c}", f"centroid ({u:g}, {v:g}) lies outside camera "
                        f"{c}'s image [0, {width}) x [0, {height}) (frame {k}, marker {m + 1})")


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
        "random_walk", description="The motion model (engine.motion_models.MOTION_MODELS). "
        "3D scenes' per-marker methods: 'random_walk' unless accel_noise_m_s2 alone is set "
        "(then 'constant_velocity'; velocity_std_m_s or velocity_time_constant_s alone: "
        "'ornstein_uhlenbeck'); the Kalman family's motion_noise 'selected' chooses it."
    )
    process_noise_m: Length = Field(0.1, description="Random-walk step std per frame (3D "
                                    "scenes' per-marker methods with motion_noise 'fixed': "
                                    "2 m/s x frame_period_s, 20 mm at 100 Hz).")
    prior_std_m: Length = 0.05
    prior_offset_m: AnyPoint = Field(
        (0.0, 0.0), description="Offset of the prior mean from the truth at frame 0 (D "
        "coordinates; default none)."
    )
    prior_mean_m: list[AnyPoint] | None = Field(
        None, max_length=MAX_MARKERS,
        description="Per-marker prior mean when no truth is known at frame 0 (D coordinates).",
    )
    accel_noise_m_s2: PositiveFloat = Field(
        150.0, le=MAX_ACCELERATION_M_S2,
        description="Constant-velocity models: white-noise acceleration std (3D scenes' "
        "per-marker methods with motion_noise 'fixed': 30 m/s^2; the rigid filter's body: "
        "150).",
    )
    prior_velocity_std_m_s: PositiveFloat = Field(
        10.0, le=MAX_SPEED_M_S,
        description="Constant-velocity models: prior std of each velocity component (the "
        "Ornstein-Uhlenbeck model starts from its stationary law, std velocity_std_m_s).",
    )
    velocity_std_m_s: PositiveFloat = Field(
        1.0, le=MAX_SPEED_M_S,
        description="Ornstein-Uhlenbeck model: the stationary std of each velocity component "
        "(m/s; the white noise is q = 2 sigma_v^2 / velocity_time_constant_s).",
    )
    velocity_time_constant_s: float = Field(
        0.3, ge=MIN_FRAME_PERIOD_S, le=MAX_TIME_CONSTANT_S,
        description="Ornstein-Uhlenbeck model: the time constant 1/k (s) over which the "
        "velocity reverts to zero (dv = -v dt / tau + sqrt(q) dW).",
    )
    motion_noise: Literal["fixed", "selected"] = Field(
        "fixed", description="Per-marker methods (particle and Kalman): 'fixed' runs the motion "
        "model and noise level of motion_model, process_noise_m, accel_noise_m_s2, "
        "velocity_std_m_s and velocity_time_constant_s; 'selected' lets the data choose them: "
        "the run first picks, among random walks, constant-velocity and Ornstein-Uhlenbeck "
        "models on log grids of their noise level, the one of greatest "
        "marginal likelihood of the measurements (empirical Bayes, engine.motion_selection; "
        "summary.motion_selection reports it), then runs the method with it; those "
        "fields are then not given. Default 'fixed' in planar scenes; in 3D scenes "
        "'selected' for kf, ekf, ukf and the particle methods (which choose among random "
        "walks only), 'fixed' for iekf (engine.spec.SELECTED_3D_METHODS)."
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
    kernel_shrinkage: Literal["auto", "none", "liu_west"] = Field(
        "auto", description="Regularised filter: 'none' jitters resampled particles by the "
        "kernel as Musso et al. (the cloud's covariance grows by (1 + h^2) per frame where no "
        "measurement contracts it); 'liu_west' shrinks them towards the cloud's mean first "
        "(Liu & West 2001: mean and covariance kept); 'auto' (default): none in planar scenes "
        "(the thesis' comparisons, unchanged), liu_west in 3D ones (a marker one camera sees "
        "is unconstrained along its ray)."
    )
    proposal: Literal["auto", "bootstrap", "linearized"] = Field(
        "auto", description="Per-marker particle filters: where particles are drawn. "
        "'bootstrap' from the motion model (the thesis' filters); 'linearized' from the "
        "linearised optimal proposal, which sees the frame's measurements (engine.filters."
        "proposals); 'auto' (default): bootstrap in planar scenes, linearized in 3D ones."
    )
    gap_fill: Literal["none", "spline"] = Field(
        "none", description="Method 'triangulate': how frames where fewer than two cameras see "
        "a marker are filled: 'spline' with each marker's cubic spline through its "
        "triangulated frames (interior gaps; engine.gap_fill), 'none' (default) holds the "
        "nearest triangulated position."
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
        """The method's fields only: what its model accepts back (with ``motion_noise``
        'selected', not the fields it selects)."""
        dumped: dict[str, Any] = handler(self)
        taken = METHOD_FIELDS[self.method]
        if self.motion_noise == "selected":
            taken = taken - frozenset(SELECTED_MOTION_FIELDS)
        return {key: value for key, value in dumped.items() if key in taken}

    @model_validator(mode="after")
    def _selected_or_given(self) -> FilterSpec:
        """``motion_noise`` 'selected' chooses the motion fields: none may be given."""
        if self.motion_noise == "selected":
            for name in SELECTED_MOTION_FIELDS:
                if name in self.model_fields_set:
                    raise SpecError(f"filter.{name}", "motion_noise 'selected' chooses the "
                                    "motion model and its noise level: leave out "
                                    f"{', '.join(SELECTED_MOTION_FIELDS)}, or set "
                                    "motion_noise 'fixed'")
        return self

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
SELECTED_MOTION_FIELDS = ("motion_model", "process_noise_m", "accel_noise_m_s2",
                          "velocity_std_m_s", "velocity_time_constant_s")
"""The fields ``motion_noise`` 'selected' chooses (engine.motion_selection)."""
_MOTION = ("motion_model", "process_noise_m", "accel_noise_m_s2", "prior_velocity_std_m_s",
           "velocity_std_m_s", "velocity_time_constant_s")
_PARTICLE = ("particles", "resampling", "smoother_trajectories", "smoother_lag_frames",
             "ffbsi_algorithm", "ffbsi_tries")
_GAUSSIAN = ("gaussian_samples",)
_RIGID = ("ess_threshold", "angular_accel_noise_rad_s2", "prior_angular_velocity_std_rad_s",
          "rigid_noise", "rigid_layout", "rigid_markers", "layout_jitter_m")
_BY_KIND = {"particle": _PARTICLE, "gaussian": _GAUSSIAN, "grid": (), "direct": ()}
_OWN_FIELDS: dict[str, tuple[str, ...]] = {
    "bootstrap": ("proposal",),
    "sis": ("ess_threshold", "proposal"),
    "regularized": ("bandwidth_scale", "kernel_shrinkage", "proposal"),
    "rigid": _RIGID,
    "iekf": ("iekf_iterations", "iekf_tolerance_m"),
    "ukf": ("ukf_alpha", "ukf_beta", "ukf_kappa"),
    "triangulate": ("gap_fill",),
}
_PER_MARKER_KINDS = ("particle", "gaussian")
METHOD_FIELDS: dict[str, frozenset[str]] = {
    method: frozenset(
        _COMMON
        + (_MOTION if capabilities.kind not in ("grid", "direct") else ())
        + _BY_KIND[capabilities.kind]
        + _OWN_FIELDS.get(method, ())
        # The per-marker methods take motion_noise (the particle filters choose among random
        # walks only: engine.motion_selection.SELECTABLE_MODELS); rigid has its own noise.
        + (("motion_noise",) if capabilities.kind in _PER_MARKER_KINDS and method != "rigid"
           else ())
    )
    for method, capabilities in CAPABILITIES.items()
}
"""The FilterSpec fields each method takes (by its kind, ``engine.methods``, and its own): the
one definition behind the per-method models, their errors and the serialised spec
(``method_fields`` drops the others from a dict)."""


PARTICLE_ONLY_FIELDS = (*_PARTICLE, "ess_threshold")
"""A particle cloud's fields: a method that is a particle filter in planar scenes but not in a
3D one (``MethodCapabilities.kind_in``: the rigid filter, a Kalman filter on SE(3) there) does
not take them in a 3D scene."""


def method_fields_in(method: str, dimension: int) -> frozenset[str]:
    """The FilterSpec fields ``method`` takes in a scene of D = ``dimension``: its
    ``METHOD_FIELDS`` less ``PARTICLE_ONLY_FIELDS`` where it is not a particle filter there."""
    capabilities = CAPABILITIES[method]
    if capabilities.kind == "particle" and capabilities.kind_in(dimension) != "particle":
        return METHOD_FIELDS[method] - frozenset(PARTICLE_ONLY_FIELDS)
    return METHOD_FIELDS[method]


_KIND_NAMES = {"particle": "a particle filter", "gaussian": "a Kalman filter",
               "direct": "a per-frame reconstruction", "grid": "the grid filter"}


def _check_fields_in(spec: FilterSpec, dimension: int) -> None:
    """ValidationError naming every field the client set that ``spec.method`` takes in some
    scene but not in one of D = ``dimension`` (rule ``not_used_by_method``)."""
    taken = method_fields_in(spec.method, dimension)
    unused = [key for key in spec.model_fields_set if key in METHOD_FIELDS[spec.method]
              and key not in taken]
    if not unused:
        return
    kind = _KIND_NAMES[CAPABILITIES[spec.method].kind_in(dimension)]
    fields = ", ".join(name for name in FilterSpec.model_fields if name in taken)
    raise ValidationError.from_exception_data("RunSpec", [
        {
            "type": PydanticCustomError(
                "not_used_by_method",
                "not used by method '{method}' in a {dimension}D scene ({kind} there): leave "
                "{field} out (method '{method}' takes there: {fields})",
                {"method": spec.method, "field": key, "fields": fields,
                 "dimension": dimension, "kind": kind},
            ),
            "loc": ("filter", key),
            "input": getattr(spec, key),
        }
        for key in sorted(unused, key=list(FilterSpec.model_fields).index)
    ])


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
    smoothers = ("none", *CAPABILITIES[method].any_smoothers)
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


def method_fields(filter_fields: dict[str, Any], dimension: int = 2) -> dict[str, Any]:
    """``filter_fields`` without the FilterSpec fields its method (default ``bootstrap``) does
    not take (in a scene of D = ``dimension``: ``method_fields_in``): for callers that share
    one base filter across methods (a study sweeping ``method``, the CLI's flags). An unknown
    method is left for validation to report."""
    method = filter_fields.get("method", DEFAULT_METHOD)
    known = isinstance(method, str) and method in METHOD_FIELDS
    taken = method_fields_in(method, dimension) if known else None
    if taken is None:
        return dict(filter_fields)
    return {
        key: value for key, value in filter_fields.items()
        if key in taken or key not in FilterSpec.model_fields
    }


def scene_dimension(scene: Any) -> int:
    """The D of a scene as a client sends it, without validating it: 3 when its cameras (its
    own, else its preset's) are pinhole cameras, else 2 (validation names what is wrong). For
    ``method_fields`` where a base filter is shared across methods."""
    if not isinstance(scene, dict):
        return 2
    cameras = scene.get("cameras")
    if cameras is None and isinstance(scene.get("preset"), str):
        from engine.presets3d import PRESETS_3D  # here, as SceneSpec imports the presets

        return 3 if scene["preset"] in PRESETS_3D else 2
    first = cameras[0] if isinstance(cameras, list) and cameras else None
    return 3 if isinstance(first, dict) and first.get("kind") == "pinhole" else 2


def _stored_scene(scene: dict[str, Any]) -> dict[str, Any]:
    """A stored scene without what older dumps kept that no longer validates: a scene noise
    level no camera takes (it was unused), a motion's ``rotation_rad`` /
    ``rotation_rate_rad_s`` at their defaults beside an ``orientation``."""
    cameras = scene.get("cameras")
    if isinstance(cameras, list) and cameras:
        name = "noise_std_px" if scene_dimension(scene) == 3 else "noise_std_rad"
        if name in scene and _every_camera_has_its_noise(cameras, name):
            scene = {k: v for k, v in scene.items() if k != name}
    motion = scene.get("motion")
    if isinstance(motion, dict) and motion.get("orientation") is not None:
        defaults = [key for key in PLANAR_ROTATION_FIELDS if motion.get(key, 0.0) == 0.0]
        if defaults:
            scene = {**scene, "motion": {k: v for k, v in motion.items() if k not in defaults}}
    return scene


def stored_run_spec(stored: dict[str, Any]) -> RunSpec:
    """A stored job's spec, validated: one stored before a field stopped applying to its
    method in its scene's dimension (a 3D rigid spec with its particle count, accepted before
    the 3D rigid filter stopped taking particle fields) without it, and a scene stored with
    fields it no longer takes without those (``_stored_scene``), so a job accepted then is
    still run, retried and shown."""
    filt = stored.get("filter")
    if isinstance(filt, dict):
        stored = {**stored, "filter": method_fields(filt, scene_dimension(stored.get("scene")))}
    scene = stored.get("scene")
    if isinstance(scene, dict):
        stored = {**stored, "scene": _stored_scene(scene)}
    return RunSpec.model_validate(stored)


RADII_3D_MM = (5.0, 20.0, 100.0)
"""Default radii of the P(error <= r) metrics of a 3D scene (a planar one: 100 mm)."""
MOTION_MODEL_3D = "random_walk"
"""A 3D scene's default per-marker motion model (``RunSpec``; planar scenes: ``FilterSpec``'s)."""
RANDOM_WALK_SPEED_3D_M_S = 2.0
"""A 3D scene's default random-walk step: ``process_noise_m = RANDOM_WALK_SPEED_3D_M_S *
frame_period_s`` (20 mm per frame at 100 Hz, 40 mm at 50 Hz). A random walk cannot run away
where a marker is unobserved (a constant-velocity model at 150 m/s^2 diverges to kilometres on
lab-8-cams-occluded's single-camera stretches) and tracks unseen motions (README, 3D capture)."""
ACCEL_NOISE_3D_M_S2 = 30.0
"""A 3D scene's default white-noise acceleration when a client picks ``constant_velocity``
without setting ``accel_noise_m_s2`` (at 0.3 px the issue's prototype and the linearised
proposal reach the PCRB at 30 m/s^2 on lab-8-cams)."""
SELECTED_3D_METHODS: tuple[str, ...] = ("bootstrap", "sis", "regularized", "kf", "ekf", "ukf")
"""The methods whose 3D default is ``motion_noise`` 'selected' (the data choose the motion
model and its noise level, ``engine.motion_selection``). The particle methods choose the
random-walk step of greatest marginal likelihood (``SELECTABLE_MODELS``: random walks only), so
that a body moving at 20 m/s gets a step that follows it (seed-cube-3d: the fixed 2 m/s x dt
step gave 43 mm worst-marker RMSE against triangulation's 7.6). kf, ekf and ukf meet the
decision rule (README, 3D capture): on gait-lab's seconds-long gaps their selected runs, with
and without rts, stay below 2.1 m max error and 0.88-0.92x the fixed random walk's ERM, no
random scene diverges, and ukf + rts meets the occluded lab's single-camera target (11.0 mm
against 81.4 at the random walk). Not iekf: on gait-lab its Gauss-Newton update converges to
the MAP point along a lone camera's ray, metres off when the prediction is (iekf + rts ERM
1.48x the fixed random walk's), so for it 'selected' is opt-in."""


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

    @model_validator(mode="after")
    def _of_the_scene_dimension(self) -> RunSpec:
        """The prior's points have the scene's D coordinates; a 3D scene's defaults: no prior
        offset (0, 0, 0), radii ``RADII_3D_MM``."""
        d = self.scene.dimension
        _check_fields_in(self.filter, d)
        offset = self.filter.prior_offset_m
        if "prior_offset_m" not in self.filter.model_fields_set and offset == (0.0, 0.0):
            offset = (0.0,) * d
        if len(offset) != d:
            raise SpecError("filter.prior_offset_m", f"expected {d} coordinates (the scene's "
                            f"dimension), got {len(offset)}")
        for m, mean in enumerate(self.filter.prior_mean_m or []):
            if len(mean) != d:
                raise SpecError(f"filter.prior_mean_m.{m}", f"expected {d} coordinates (the "
                                f"scene's dimension), got {len(mean)}")
        if offset != self.filter.prior_offset_m:
            object.__setattr__(self, "filter", self.filter.model_copy(
                update={"prior_offset_m": offset}))
        _check_prior_possible(self)
        if d == 3 and "radii_mm" not in self.model_fields_set:
            object.__setattr__(self, "radii_mm", list(RADII_3D_MM))
        if d == 3:
            motion = _motion_defaults_3d(self.filter, self.scene.frame_period_s)
            if motion:
                object.__setattr__(self, "filter", self.filter.model_copy(update=motion))
        return self

    @model_serializer(mode="wrap")
    def _filter_of_its_dimension(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        """The filter without the fields its method does not take in the scene's dimension
        (``method_fields_in``: a 3D rigid spec has no particle count), so a dumped spec
        validates again."""
        dumped: dict[str, Any] = handler(self)
        unused = METHOD_FIELDS[self.filter.method] - method_fields_in(
            self.filter.method, self.scene.dimension)
        if unused and isinstance(dumped.get("filter"), dict):
            dumped["filter"] = {k: v for k, v in dumped["filter"].items() if k not in unused}
        return dumped


def _markers_without_prior(scene: SceneSpec) -> tuple[list[int], str]:
    """The markers (0-based) that the spec alone leaves without a prior mean when the filter
    gives no ``prior_mean_m`` (``engine.run.prior_mean``: the truth at frame 0, else the first
    frame two cameras see the marker at once), and why: an explicit motion's marker null in
    every frame (never seen), a recorded marker with no truth at frame 0 that no frame has two
    cameras' measurements of. Other scenes: none (what is seen is drawn at run time)."""
    motion, recording = scene.motion, scene.recording
    if isinstance(motion, ExplicitMotion):
        known = ~np.isnan(np.array(motion.positions_m, dtype=float)).any(axis=-1)  # (T, M)
        never = np.flatnonzero(~known.any(axis=0))
        return [int(m) for m in never], ("scene.motion.positions_m has no position of it in "
                                         "any frame (no camera sees it)")
    if recording is None:
        return [], ""
    measured = ~np.isnan(np.array(recording.measurements, dtype=float))
    if scene.dimension == 3:
        measured = measured.all(axis=-1)  # (T, M, C)
    twice = (measured.sum(axis=-1) >= 2).any(axis=0)  # (M,)
    truth0 = np.ones(twice.shape, dtype=bool)
    if recording.truth_m is not None:
        truth0 = np.isnan(np.array(recording.truth_m[0], dtype=float)).any(axis=-1)
    none = np.flatnonzero(truth0 & ~twice)
    return [int(m) for m in none], (
        "no truth at frame 0 (scene.recording.truth_m) and no frame of scene.recording."
        f"{recording.measurement_name} with two cameras' measurements of it at once")


def _check_prior_possible(spec: RunSpec) -> None:
    """SpecError naming ``filter.prior_mean_m`` where the spec alone leaves a marker without
    a prior mean (``_markers_without_prior``) and gives none: the run could not start. A method
    that needs no prior (``MethodCapabilities.needs_prior``: ``triangulate``) needs one marker
    with a prior at least (nothing to place the others at)."""
    if spec.filter.prior_mean_m is not None:
        return
    scene = spec.scene
    missing, why = _markers_without_prior(scene)
    if not missing:
        return
    if not CAPABILITIES[spec.filter.method].needs_prior:
        markers = len(scene.recording.measurements[0]) if scene.recording is not None else (
            len(scene.motion.positions_m[0]) if isinstance(scene.motion, ExplicitMotion)
            else 0)
        if len(missing) < markers:
            return
    shown = ", ".join(str(m + 1) for m in missing)
    raise SpecError("filter.prior_mean_m", f"no prior for marker(s) {shown}: {why}; give "
                    "filter.prior_mean_m (one point per marker)")


def _motion_defaults_3d(spec: FilterSpec, frame_period_s: float) -> dict[str, Any]:
    """The per-marker motion fields a client left unset, at their 3D defaults: the model
    ``MOTION_MODEL_3D`` unless it set a field of another one only (``accel_noise_m_s2`` alone
    means ``constant_velocity``, ``velocity_std_m_s`` / ``velocity_time_constant_s`` alone
    ``ornstein_uhlenbeck``), ``process_noise_m = RANDOM_WALK_SPEED_3D_M_S *
    frame_period_s``, ``accel_noise_m_s2 = ACCEL_NOISE_3D_M_S2``. Only the methods that
    track marker by marker (particle and Gaussian kinds; not ``rigid``, whose body noise is
    its own, nor ``grid`` / ``triangulate``). The methods of ``SELECTED_3D_METHODS``
    given none of ``SELECTED_MOTION_FIELDS`` nor ``motion_noise``: ``motion_noise``
    'selected' instead (the data choose the model and level, ``engine.motion_selection``);
    'selected' given: nothing to fill."""
    if spec.method == "rigid" or CAPABILITIES[spec.method].kind not in _PER_MARKER_KINDS:
        return {}
    given = spec.model_fields_set
    if spec.motion_noise == "selected":
        return {}
    if (spec.method in SELECTED_3D_METHODS and "motion_noise" not in given
            and not given & set(SELECTED_MOTION_FIELDS)):
        return {"motion_noise": "selected"}
    motion: dict[str, Any] = {}
    if "motion_model" not in given:
        levels = {"random_walk": "process_noise_m" in given,
                  "constant_velocity": "accel_noise_m_s2" in given,
                  "ornstein_uhlenbeck": bool({"velocity_std_m_s", "velocity_time_constant_s"}
                                             & given)}
        only = [name for name, set_ in levels.items() if set_]
        chosen = only[0] if len(only) == 1 else MOTION_MODEL_3D
        if chosen != spec.motion_model:
            motion["motion_model"] = chosen
    if "process_noise_m" not in given:
        motion["process_noise_m"] = RANDOM_WALK_SPEED_3D_M_S * frame_period_s
    if "accel_noise_m_s2" not in given:
        motion["accel_noise_m_s2"] = ACCEL_NOISE_3D_M_S2
    return motion

