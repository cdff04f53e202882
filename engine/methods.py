"""What each filter method supports: its kind, its motion models and its smoothers.

Pure data, one definition. ``engine.spec`` reads it for its ``Literal`` names and
``engine.filters.FILTERS`` (the method records) for what a record accepts; it imports nothing
of the engine, so neither of them imports the other through it.

Adding a method: one ``CAPABILITIES`` entry here and its record in ``engine.filters.FILTERS``
(the contract test ``tests/engine/test_filters_contract.py`` then runs it with every motion
model and smoother it declares, and checks that the others are refused).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

MethodName = Literal[
    "bootstrap", "sis", "regularized", "rigid", "kf", "ekf", "iekf", "ukf", "grid", "triangulate"
]
MotionModelName = Literal["random_walk", "constant_velocity", "ornstein_uhlenbeck"]
SmootherName = Literal["none", "ffbsi", "fixed_lag", "rts"]
MethodKind = Literal["particle", "gaussian", "grid", "direct"]
"""'particle': weighted clouds (``Cloud``); 'gaussian': a Kalman-family update per frame;
'grid': the one-dimensional grid filter (no MOCAP scene); 'direct': a per-frame reconstruction
without a motion model (``triangulate``)."""

MOTION_MODEL_NAMES: tuple[str, ...] = get_args(MotionModelName)
SMOOTHER_NAMES: tuple[str, ...] = get_args(SmootherName)
PARTICLE_SMOOTHERS: tuple[str, ...] = ("ffbsi", "fixed_lag")
GAUSSIAN_SMOOTHERS: tuple[str, ...] = ("rts",)


@dataclass(frozen=True)
class MethodCapabilities:
    """A method's kind, the per-marker motion models it runs under and the smoothers (besides
    'none') that can follow it."""

    kind: MethodKind
    motion_models: tuple[str, ...]
    smoothers: tuple[str, ...]
    smoothers_3d: tuple[str, ...] | None = None
    """The smoothers in 3D scenes where they differ (None: ``smoothers``, in every dimension)."""
    kind_3d: MethodKind | None = None
    """The kind in 3D scenes where it differs (None: ``kind``, in every dimension)."""

    def kind_in(self, dimension: int) -> MethodKind:
        """The method's kind in a scene of D = ``dimension`` (the rigid filter is a particle
        filter in planar scenes and a Kalman filter on SE(3) in 3D ones)."""
        return self.kind if dimension != 3 or self.kind_3d is None else self.kind_3d

    def smoothers_in(self, dimension: int) -> tuple[str, ...]:
        """The smoothers (besides 'none') that can follow the method in a scene of D =
        ``dimension``."""
        return self.smoothers if dimension != 3 or self.smoothers_3d is None else self.smoothers_3d

    @property
    def needs_prior(self) -> bool:
        """Whether the method starts from a prior mean of every marker (a per-frame
        reconstruction, kind 'direct', places only the markers it sees)."""
        return self.kind != "direct"

    @property
    def any_smoothers(self) -> tuple[str, ...]:
        """The smoothers it takes in some dimension (the spec's Literal)."""
        extra = () if self.smoothers_3d is None else self.smoothers_3d
        return (*self.smoothers, *(s for s in extra if s not in self.smoothers))


_PARTICLE = MethodCapabilities("particle", MOTION_MODEL_NAMES, PARTICLE_SMOOTHERS)
_GAUSSIAN = MethodCapabilities("gaussian", MOTION_MODEL_NAMES, GAUSSIAN_SMOOTHERS)

CAPABILITIES: dict[str, MethodCapabilities] = {
    "bootstrap": _PARTICLE,
    "sis": _PARTICLE,
    "regularized": _PARTICLE,
    # The pose's own motion is engine.motion_models.PoseMotion; the motion model names the
    # per-marker model of the markers outside the body. In 3D it is a Kalman filter on SE(3)
    # (engine.filters.rigid3d) followed by its own RTS smoother.
    "rigid": MethodCapabilities(
        "particle", MOTION_MODEL_NAMES, PARTICLE_SMOOTHERS, smoothers_3d=GAUSSIAN_SMOOTHERS,
        kind_3d="gaussian",
    ),
    "kf": _GAUSSIAN,
    "ekf": _GAUSSIAN,
    "iekf": _GAUSSIAN,
    "ukf": _GAUSSIAN,
    # Its own scalar model (engine.filters.scalar); 'random_walk' is only the spec's default.
    "grid": MethodCapabilities("grid", ("random_walk",), ()),
    # No motion model: 'random_walk' names only the model of the reference PCRB curve.
    "triangulate": MethodCapabilities("direct", ("random_walk",), ()),
}

METHOD_NAMES: tuple[str, ...] = get_args(MethodName)
assert set(METHOD_NAMES) == set(CAPABILITIES), "one capability entry per method name"

DEGENERATE_MEANING: dict[MethodKind, str] = {
    "particle": "likelihood underflow: every particle's weight below the floor",
    "gaussian": "an update left out or rejected: a camera on the linearisation point, a "
    "singular innovation covariance or a non-positive-definite result; the prediction kept",
    "grid": "likelihood underflow on the grid",
    "direct": "no fix: fewer than two cameras saw the marker; its position filled or held",
}
"""What a result's ``degenerate`` flag (``FilterOutput.degenerate``, ``summary.degenerate_frames``)
means for each method kind."""
