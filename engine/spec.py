"""Specifications of a run: the scene, the filter and the seed, as validated pydantic models.

A scene is either built from parts (cameras, obstacles, a rigid body and its motion) or given
as a recording (measured bearings and optionally the truth). ``{"preset": NAME, ...}`` starts
from a named preset (``engine.presets``) and overrides its fields. Every field carries its unit.
Validation errors name the field (pydantic's ``loc``) and the rule broken.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

Point = tuple[float, float]
MAX_SEED = 2**63 - 1
"""Seeds are 63-bit: every JSON stack (and the API's) carries them exactly."""
PositiveFloat = Annotated[float, Field(gt=0)]


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class CameraSpec(_Spec):
    """A camera measuring bearings in the plane."""

    position_m: Point
    heading_rad: float = Field(0.0, description="Direction the camera looks at.")
    fov_rad: float = Field(
        2 * math.pi, gt=0, description="Full field of view; 2 pi (default) sees all around."
    )
    max_range_m: PositiveFloat | None = None
    noise_std_rad: PositiveFloat | None = Field(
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
    edge_m: PositiveFloat = 2.1
    projection_scale: float = Field(0.5, ge=0, description="Depth scale of the projection.")
    projection_angle_rad: float = math.pi / 6


class MarkersBody(_Spec):
    """Any rigid marker layout, as offsets from the body centre in the body frame."""

    kind: Literal["markers"] = "markers"
    offsets_m: list[Point] = Field(min_length=1)


BodySpec = Annotated[CubeBody | MarkersBody, Field(discriminator="kind")]


class _Rotating(_Spec):
    rotation_rad: float = Field(0.0, description="Body rotation at t = 0.")
    rotation_rate_rad_s: float = Field(0.0, description="Body rotation speed.")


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
    radius_m: PositiveFloat
    revolutions: float = Field(1.0, description="Turns over the whole run.")
    start_angle_rad: float = 0.0


class WaypointsMotion(_Rotating):
    """Smooth (cubic spline) interpolation through waypoints reached at evenly spaced times."""

    kind: Literal["waypoints"] = "waypoints"
    points_m: list[Point] = Field(min_length=2)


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
    step_std_m: PositiveFloat = Field(0.1, description="Step std per frame of every marker.")
    seed: int = Field(0, ge=0, le=MAX_SEED, description="Seed of the walk's Generator.")


class ExplicitMotion(_Spec):
    """Uploaded truth: per-frame marker positions ``(T, M, 2)``; null where not recorded."""

    kind: Literal["explicit"] = "explicit"
    positions_m: list[list[tuple[float | None, float | None]]] = Field(min_length=1)

    @field_validator("positions_m")
    @classmethod
    def _rectangular(
        cls, value: list[list[tuple[float | None, float | None]]]
    ) -> list[list[tuple[float | None, float | None]]]:
        markers = len(value[0])
        if markers == 0:
            raise ValueError("expected (T, M, 2) positions with M >= 1 markers")
        for k, frame in enumerate(value):
            if len(frame) != markers:
                raise ValueError(
                    f"expected (T, M, 2) positions: frame {k} has {len(frame)} markers, "
                    f"frame 0 has {markers}"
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

    bearings_rad: list[list[list[float | None]]] = Field(min_length=1)
    truth_m: list[list[tuple[float | None, float | None]]] | None = None


class SceneSpec(_Spec):
    """A 2D capture scene: ``body`` + ``motion`` to simulate, or ``recording`` to filter data."""

    cameras: list[CameraSpec] = Field(min_length=1)
    obstacles: list[ObstacleSpec] = Field(default_factory=list)
    body: BodySpec | None = None
    motion: MotionSpec | None = None
    frames: int = Field(201, ge=2, description="Number of frames T.")
    frame_period_s: PositiveFloat = 1 / 200
    noise_std_rad: PositiveFloat = math.pi / 180
    dropout_p: float = Field(0.0, ge=0, lt=1, description="Chance a visible marker is missed.")
    recording: RecordingSpec | None = None

    @model_validator(mode="before")
    @classmethod
    def _apply_preset(cls, data: Any) -> Any:
        if isinstance(data, dict) and "preset" in data:
            from engine.presets import preset_scene

            overrides = {k: v for k, v in data.items() if k != "preset"}
            data = _deep_merge(preset_scene(data["preset"]), overrides)
        return data

    @model_validator(mode="after")
    def _consistent(self) -> SceneSpec:
        if self.recording is not None:
            _check_recording(self.recording, len(self.cameras))
        elif self.motion is None:
            raise ValueError("a scene needs a motion (with a body) or a recording")
        elif self.motion.kind != "explicit" and self.body is None:
            raise ValueError(f"motion '{self.motion.kind}' needs a body (cube or markers)")
        return self


def _check_recording(recording: RecordingSpec, cameras: int) -> None:
    frames = len(recording.bearings_rad)
    markers = len(recording.bearings_rad[0])
    if markers == 0:
        raise ValueError("recording.bearings_rad: expected (T, M, C) with M >= 1 markers")
    for k, frame in enumerate(recording.bearings_rad):
        if len(frame) != markers or any(len(row) != cameras for row in frame):
            raise ValueError(
                f"recording.bearings_rad: expected shape (T, M, C) = ({frames}, {markers}, "
                f"{cameras}) (C = number of cameras); frame {k} does not match"
            )
    truth = recording.truth_m
    if truth is not None and (len(truth) != frames or any(len(f) != markers for f in truth)):
        raise ValueError(
            f"recording.truth_m: expected shape (T, M, 2) = ({frames}, {markers}, 2) "
            "to match recording.bearings_rad"
        )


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
    """The estimator and its parameters (fields unused by the chosen method are ignored)."""

    method: str = Field("bootstrap", description="A name in engine.filters.FILTERS.")
    particles: int = Field(5000, gt=0, description="Number of particles N.")
    resampling: str = Field("multinomial", description="A name in engine.resampling.RESAMPLERS.")
    ess_threshold: float = Field(
        0.5, gt=0, le=1, description="SIS resamples when ESS < ess_threshold * N."
    )
    motion_model: str = Field("random_walk", description="A name in engine.motion_models.")
    process_noise_m: PositiveFloat = Field(0.1, description="Random-walk step std per frame.")
    prior_std_m: PositiveFloat = 0.05
    prior_offset_m: Point = (0.0, 0.0)
    prior_mean_m: list[Point] | None = Field(
        None, description="Per-marker prior mean when no truth is known at frame 0."
    )
    accel_noise_m_s2: PositiveFloat = Field(
        150.0, description="Constant-velocity models: white-noise acceleration std."
    )
    prior_velocity_std_m_s: PositiveFloat = Field(
        10.0, description="Constant-velocity models: prior std of each velocity component."
    )
    angular_accel_noise_rad_s2: PositiveFloat = Field(
        20.0, description="Rigid filter: white-noise angular acceleration std of the body."
    )
    prior_angular_velocity_std_rad_s: PositiveFloat = Field(
        2.0, description="Rigid filter: prior std of the body's angular velocity."
    )
    rigid_noise: Literal["adaptive", "fixed"] = Field(
        "fixed", description="Rigid filter: 'fixed' uses accel_noise_m_s2, "
        "angular_accel_noise_rad_s2 and prior_angular_velocity_std_rad_s as given; 'adaptive' "
        "makes them base levels that every particle scales by its own self-tuning multiplier "
        "(engine.filters.adaptive_noise)."
    )
    rigid_markers: list[Annotated[int, Field(ge=1)]] | None = Field(
        None,
        min_length=2,
        description="Rigid filter: 1-based markers on the rigid body (default all); the "
        "others are tracked one by one.",
    )
    layout_jitter_m: float = Field(
        0.0, ge=0, description="Rigid filter: per-frame random-walk std of each marker's "
        "offset in the body frame (markers slipping on skin); 0 = exactly rigid."
    )
    bandwidth_scale: PositiveFloat = Field(
        1.0, description="Regularised filter: multiplier of the optimal Gaussian-kernel bandwidth."
    )
    ukf_alpha: PositiveFloat = Field(
        1e-3, le=1, description="UKF sigma-point spread alpha (dimensionless; Wan & van der "
        "Merwe's default 1e-3)."
    )
    ukf_beta: float = Field(
        2.0, ge=0, description="UKF prior-distribution parameter beta (dimensionless; 2 is "
        "optimal for a Gaussian prior)."
    )
    ukf_kappa: float = Field(
        0.0, gt=-1, description="UKF secondary scaling kappa (dimensionless; default 0; "
        "alpha^2 (D + kappa) must stay > 0)."
    )
    iekf_iterations: int = Field(
        10, ge=1, le=100, description="Most Gauss-Newton iterations of one iterated-EKF update "
        "(1 = the EKF)."
    )
    iekf_tolerance_m: PositiveFloat = Field(
        1e-9, description="The iterated EKF stops once no marker's iterate moves more than this."
    )
    gaussian_samples: int = Field(
        1000, gt=0, le=100_000, description="Kalman-family methods: draws from each posterior "
        "handed to observers per frame (posterior mass, clouds); reported as their ESS."
    )
    smoother: Literal["none", "ffbsi", "fixed_lag", "rts"] = Field(
        "none", description="Offline smoother run after the filter (engine.smoothing): 'ffbsi' "
        "(forward filtering, backward simulation) or 'fixed_lag' for the particle methods, "
        "'rts' (Rauch-Tung-Striebel) for the Kalman family; results then carry both."
    )
    smoother_trajectories: int | None = Field(
        None, gt=0, le=100_000, description="FFBSi: backward trajectories drawn (default "
        "max(1, particles // 10))."
    )
    smoother_lag_frames: int = Field(
        20, ge=1, le=10_000, description="Fixed-lag smoother: frames of lag L."
    )
    ffbsi_algorithm: Literal["auto", "exact", "rejection"] = Field(
        "auto", description="FFBSi backward draw: 'exact' O(N M) per frame and column, "
        "'rejection' (O(M) proposals, falling back on Metropolis-Hastings from the particle's "
        "ancestor), 'auto' exact while N M K <= 5e4."
    )
    ffbsi_tries: int = Field(
        10, ge=1, le=1000, description="FFBSi rejection: proposals per trajectory and frame "
        "before the Metropolis-Hastings fallback (which takes as many steps)."
    )

    @field_validator("method")
    @classmethod
    def _known_method(cls, value: str) -> str:
        from engine.filters import FILTERS

        return _known("method", value, FILTERS)

    @field_validator("resampling")
    @classmethod
    def _known_resampler(cls, value: str) -> str:
        from engine.resampling import RESAMPLERS

        return _known("resampling", value, RESAMPLERS)

    @field_validator("motion_model")
    @classmethod
    def _known_motion_model(cls, value: str) -> str:
        from engine.motion_models import MOTION_MODELS

        return _known("motion_model", value, MOTION_MODELS)


def _known(field: str, value: str, registry: dict[str, Any]) -> str:
    if value not in registry:
        raise ValueError(f"unknown {field} '{value}'; expected one of {sorted(registry)}")
    return value


class RunSpec(_Spec):
    """One run: a scene, a filter, the seed of every random draw, and what to report."""

    scene: SceneSpec
    filter: FilterSpec = Field(default_factory=FilterSpec)
    seed: int = Field(0, ge=0, le=MAX_SEED, description="Seed of every random draw of the run.")
    radii_mm: list[PositiveFloat] = Field(default_factory=lambda: [100.0], min_length=1)
    min_crossing_angle_deg: float = Field(
        5.0, gt=0, le=90, strict=True, description="Observability check: a marker is observable "
        "in a frame when the lines of sight of two cameras that see it cross at this angle or "
        "more (degrees, in (0, 90])."
    )
    cloud_every_frames: int = Field(
        10, ge=1, description="Keep a particle-cloud sample every this many frames."
    )
    cloud_particles: int = Field(
        200, ge=0, le=2000, description="Particles kept per marker per sampled frame (0: none)."
    )


DEFAULT_MAX_WORK_UNITS = 5_000_000_000
"""Default budget on particles x markers x frames for one run."""
