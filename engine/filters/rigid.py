"""Rigid-body particle filter: one particle cloud on the body's pose carries all its markers.

Real tools fill an occluded marker from the other markers of its rigid segment; here every
particle is a pose, pose = (c_x, c_y, theta, v_x, v_y, omega), under nearly-constant linear and
angular velocity (piecewise-constant white accelerations a ~ N(0, sigma_a^2 I), alpha ~
N(0, sigma_alpha^2), frame period dt):

    c_k = c_{k-1} + dt v_{k-1} + dt^2/2 a,      v_k = v_{k-1} + dt a,
    theta_k = theta_{k-1} + dt omega_{k-1} + dt^2/2 alpha,  omega_k = omega_{k-1} + dt alpha.

Marker m sits at c + R(theta) (o_m + delta_m): the layout o_m is the prior's configuration
(the frame-0 positions about their centroid, which defines theta = 0), delta_m an optional slow
random walk of std ``layout_jitter_m`` per frame (markers slipping on skin). With
``rigid_layout`` 'learned' (no truth, no ``prior_mean_m``) o_m is learnt from every frame's
triangulated markers before the particle pass (``layout_start``: generalised Procrustes
analysis, ``engine.filters.layout``), and the pass starts from the pose and velocity fitted to
the first frames' Procrustes poses. The likelihood
multiplies over all rigid markers and the cameras that see them, so a marker no camera sees is
still placed by the pose. Markers outside ``rigid_markers`` are tracked one by one by the
per-marker filter (``MarkerClouds``) in the same frame loop. The pose's motion (F, Q, the
smoothers' backward density) is ``engine.motion_models.PoseMotion``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from engine.consistency import LOST_AFTER_FRAMES, ConsistencyTrace, nis_threshold, sensor_nis
from engine.errors import SpecError
from engine.filters.adaptive_noise import AdaptiveNoise, prior_spread_multipliers
from engine.filters.base import FilterHooks, FilterOutput, TrackingProblem
from engine.filters.layout import LayoutEstimate, fit_pose, fit_poses, procrustes_layout
from engine.filters.particle import (
    LOG_UNDERFLOW,
    Cloud,
    CloudHistory,
    MarkerClouds,
    OutputBuffers,
    gather_rows,
    normalise_log_weights,
    run_clouds,
    weighted_moments,
)
from engine.geometry import FloatArray
from engine.motion_models import POSE_DIM as POSE_DIM  # re-exported
from engine.motion_models import motion_model_of, pose_motion_of
from engine.resampling import RESAMPLERS
from engine.spec import FilterSpec

REINIT_MISS_FACTOR = 2.0
"""A lost filter re-initialises when its predicted markers miss the triangulated ones by more
than this times max(the pose fit's RMS residual, prior_std_m)."""


class PoseCloud:
    """Pose particles ``(N, 6)`` and their layout jitter ``(N, M_r, 2)`` for the rigid markers."""

    def __init__(
        self,
        problem: TrackingProblem,
        spec: FilterSpec,
        rng: np.random.Generator,
        markers: NDArray[np.intp],
        start: LayoutStart | None = None,
    ) -> None:
        self.markers, self.spec, self.rng = markers, spec, rng
        self.n = spec.particles
        self.dt = problem.frame_period_s
        self.problem = problem
        self.sensor = problem.sensor
        self.resample = RESAMPLERS[spec.resampling]
        layout = problem.prior_mean_m[markers]
        centre = layout.mean(axis=0)
        self.offsets_m = layout - centre  # body frame = the frame-0 configuration
        radius_m = float(np.sqrt(np.mean(np.sum(self.offsets_m**2, axis=1)))) or 1.0
        std = np.array(
            [
                spec.prior_std_m,
                spec.prior_std_m,
                spec.prior_std_m / radius_m,
                spec.prior_velocity_std_m_s,
                spec.prior_velocity_std_m_s,
                spec.prior_angular_velocity_std_rad_s,
            ]
        )
        draws = rng.standard_normal((self.n, POSE_DIM))
        self.poses = np.concatenate([centre, [0.0, 0.0, 0.0, 0.0]]) + std * draws
        self.jitter = np.zeros((self.n, markers.size, 2)) if spec.layout_jitter_m > 0 else None
        self.motion = pose_motion_of(
            spec, self.dt, 0 if self.jitter is None else 2 * markers.size
        )
        self.noise: AdaptiveNoise | None = None
        if spec.rigid_noise == "adaptive":  # draws after the fixed path's, which stays identical
            self.noise = AdaptiveNoise(self.n, 2, rng)
            multipliers = prior_spread_multipliers(self.n, rng)
            if start is None or start.mean is None:  # a cold start: a scale-mixture spin prior
                self.poses[:, 5] *= multipliers
        else:
            multipliers = np.ones(self.n)
        initial_log_weights = np.full(self.n, -np.log(self.n))
        if start is not None and start.mean is not None and start.covariance is not None:
            initial_log_weights = self.start_from_fit(start, std[3:], multipliers, draws)
        frames = problem.shape[0]
        self.noise_scales = np.ones((frames, 2))  # posterior RMS multipliers per frame
        self.radius_m = radius_m
        self.nis, self.dof = np.zeros(frames), np.zeros(frames)
        self.lost_frames = 0  # consecutive inconsistent frames
        self.predicted_m = np.zeros((markers.size, 2))  # the last predicted marker means
        self.triangulated_m: FloatArray | None = None
        self.reinitialise_when_lost = self.noise is not None
        self.reinitialised_frames: list[int] = []
        self.layout: LayoutEstimate | None = None
        if start is not None and start.layout is not None:  # learnt (``layout_start``)
            self.layout = start.layout
            self.offsets_m = start.layout.offsets_m
        self.log_weights = initial_log_weights
        self.history: CloudHistory | None = None  # set by a smoother before the first step

    def start_from_fit(
        self, start: LayoutStart, prior_std: FloatArray, multipliers: FloatArray, draws: FloatArray
    ) -> FloatArray:
        """Frame-0 poses from a fitted start (``layout_start``, ``velocity_start``): the pose
        N(mean, covariance) of the fit; each velocity component the product of the fit's
        N(f_j, F_jj) with the particle's prior N(0, s_ij^2) (s = ``prior_std``, the spin's times
        the particle's scale-mixture multiplier): N(F s^2 / (F + s^2) f / F, F s^2 / (F + s^2)),
        weighted by the prior's evidence N(f; 0, F + s^2) (the exact posterior of the mixture
        given the fit). Returns the normalised initial log-weights ``(N,)``."""
        assert start.mean is not None and start.covariance is not None
        self.poses[:, :3] = start.mean[:3] + draws[:, :3] @ np.linalg.cholesky(
            start.covariance[:3, :3]
        ).T
        fit_var = np.diag(start.covariance)[3:]
        prior_var = np.broadcast_to(prior_std**2, (self.n, 3)).copy()
        prior_var[:, 2] *= multipliers**2
        var = fit_var * prior_var / (fit_var + prior_var)
        self.poses[:, 3:] = var * start.mean[3:] / fit_var + np.sqrt(var) * draws[:, 3:]
        total = fit_var + prior_var
        evidence = -0.5 * np.sum(start.mean[3:] ** 2 / total + np.log(total), axis=1)
        log_weights, _ = normalise_log_weights(evidence[:, None])
        weights: FloatArray = log_weights[:, 0]
        return weights

    @property
    def state_dim(self) -> int:
        """D of the recorded state: the pose, then the flattened layout jitter if any."""
        return self.motion.state_dim

    def record_history(self, frames: int) -> CloudHistory:
        """Keep every frame's pose particles (one column, state per ``state_dim``)."""
        self.history = CloudHistory.allocate(frames, self.n, 1, self.state_dim)
        return self.history

    def marker_positions(self) -> FloatArray:
        """c + R(theta)(o + delta) for every particle: ``(N, M_r, 2)``."""
        return self.positions_of(self.poses, self.jitter)

    def positions_of(self, poses: FloatArray, jitter: FloatArray | None) -> FloatArray:
        """c + R(theta)(o + delta) for poses ``(S, 6)`` and jitter ``(S, M_r, 2)``:
        ``(S, M_r, 2)``."""
        offsets = self.offsets_m if jitter is None else self.offsets_m + jitter
        cos, sin = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
        x = poses[:, 0:1] + cos * offsets[..., 0] - sin * offsets[..., 1]
        y = poses[:, 1:2] + sin * offsets[..., 0] + cos * offsets[..., 1]
        return np.stack([x, y], axis=-1)

    def positions_of_states(self, states: FloatArray) -> FloatArray:
        """Marker positions ``(S, M_r, 2)`` of recorded states ``(S, 1, D)`` (one column)."""
        poses = states[:, 0, :]
        jitter = (
            None if self.jitter is None else poses[:, POSE_DIM:].reshape(poses.shape[0], -1, 2)
        )
        return self.positions_of(poses[:, :POSE_DIM], jitter)

    def backward_kernel(self) -> tuple[FloatArray, FloatArray]:
        """(F, Q_b) of the pose motion at the noise levels the filter's posterior used, averaged
        over the run (RMS of the self-tuning multipliers; 1 with fixed noise)."""
        linear, angular = np.sqrt(np.mean(self.noise_scales**2, axis=0))
        motion = self.motion.scaled(float(linear), float(angular))
        return motion.transition(), motion.backward_covariance()

    def propagate(self) -> None:
        accel = self.motion.accelerations(self.n, self.rng)
        if self.noise is not None:
            self.noise.propagate()
            scales = self.noise.scales()
            accel[:, :2] *= scales[:, :1]
            accel[:, 2] *= scales[:, 1]
        self.motion.advance(self.poses, accel)
        if self.jitter is not None:
            self.jitter += self.motion.layout_jitter_m * self.rng.standard_normal(
                self.jitter.shape
            )

    def consistency_check(self, frame: int, positions: FloatArray) -> bool:
        """Record the frame's NIS of the predicted cloud (``engine.consistency``); True when
        the filter is lost (LOST_AFTER_FRAMES inconsistent frames in a row)."""
        weights = np.exp(self.log_weights)
        mean, cov = weighted_moments(
            positions, np.broadcast_to(weights[:, None], (self.n, self.markers.size))
        )
        nis, dof = sensor_nis(
            mean, cov, self.problem.measured[frame, self.markers], self.problem.sensor
        )
        self.nis[frame], self.dof[frame] = nis, dof
        self.predicted_m = mean
        inconsistent = nis > nis_threshold(dof)
        self.lost_frames = self.lost_frames + 1 if inconsistent else 0
        return self.lost_frames >= LOST_AFTER_FRAMES

    def reinitialise(self, frame: int) -> bool:
        """Redraw the pose cloud around the pose fitted to this frame's triangulated markers
        (``fit_pose``), velocities around the cloud's mean with the prior spreads, the noise
        levels afresh; False (nothing done) unless re-initialisation is on, >= 2 markers are
        triangulated and the prediction misses them (``REINIT_MISS_FACTOR``)."""
        if not self.reinitialise_when_lost:
            return False
        points = self.triangulated(frame)
        seen = ~np.isnan(points[:, 0])
        if seen.sum() < 2:
            return False
        centre, theta, residual_m = fit_pose(self.offsets_m[seen], points[seen])
        spec, rng = self.spec, self.rng
        # Lost, or only over-confident? Re-initialise only when the prediction is further from
        # the triangulated markers than the triangulation's own scatter (and the prior spread).
        miss_m = float(np.sqrt(np.mean(np.sum((self.predicted_m[seen] - points[seen]) ** 2, 1))))
        if miss_m <= REINIT_MISS_FACTOR * max(residual_m, spec.prior_std_m):
            return False
        weights = np.exp(self.log_weights)
        velocity = weights @ self.poses[:, 3:6]
        std_m = max(spec.prior_std_m, residual_m)
        std = np.array(
            [
                std_m,
                std_m,
                std_m / self.radius_m,
                spec.prior_velocity_std_m_s,
                spec.prior_velocity_std_m_s,
                spec.prior_angular_velocity_std_rad_s,
            ]
        )
        draws = rng.standard_normal((self.n, POSE_DIM))
        draws[:, 5] *= prior_spread_multipliers(self.n, rng)
        self.poses = np.concatenate([centre, [theta], velocity]) + std * draws
        self.noise = AdaptiveNoise(self.n, 2, rng)
        self.log_weights = np.full(self.n, -math.log(self.n))
        self.lost_frames = 0
        self.reinitialised_frames.append(frame)
        return True

    def triangulated(self, frame: int) -> FloatArray:
        """The rigid markers triangulated at ``frame`` ``(M_r, 2)``, NaN where fewer than two
        cameras saw one (all frames computed on first use)."""
        if self.triangulated_m is None:
            measured = self.problem.measured[:, self.markers]
            self.triangulated_m = self.problem.sensor.triangulate(measured)
        return self.triangulated_m[frame]

    def layout_summary(self) -> list[dict[str, object]]:
        """Per rigid marker: its body-frame offset (learnt or fixed), the offset's standard
        error in mm (None when fixed or seen fewer than twice) and the frames it was learnt
        from."""
        std = None if self.layout is None else self.layout.std_m
        rows: list[dict[str, object]] = []
        for i, m in enumerate(self.markers):
            se = None if std is None or np.isnan(std[i, 0]) else float(1000 * np.hypot(*std[i]))
            rows.append(
                {
                    "marker": int(m) + 1,
                    "offset_m": [float(v) for v in self.offsets_m[i]],
                    "std_mm": se,
                    "samples": 0 if self.layout is None else int(self.layout.count[i]),
                }
            )
        return rows

    def summary(self) -> dict[str, object]:
        """The result's ``summary.rigid``: the noise and layout modes, the noise levels the
        posterior used (median and max over frames), the layout, the re-initialisations."""
        spec = self.spec
        levels: dict[str, object] = {"rigid_noise": spec.rigid_noise}
        for j, (name, base) in enumerate(
            [
                ("accel_noise_m_s2", spec.accel_noise_m_s2),
                ("angular_accel_noise_rad_s2", spec.angular_accel_noise_rad_s2),
            ]
        ):
            used = base * self.noise_scales[:, j]
            levels[name] = {"median": float(np.median(used)), "max": float(used.max())}
        return {
            **levels,
            "rigid_layout": "learned" if self.layout is not None else "fixed",
            "layout": self.layout_summary(),
            "reinitialised_frames": list(self.reinitialised_frames),
        }

    def consistency(self) -> ConsistencyTrace:
        """The run's per-frame consistency test."""
        return ConsistencyTrace.from_nis(self.nis, self.dof, self.reinitialised_frames)

    def step(self, frame: int, out: OutputBuffers) -> tuple[FloatArray, FloatArray]:
        cols = self.markers
        if frame > 0:
            self.propagate()
        positions = self.marker_positions()
        if self.consistency_check(frame, positions) and self.reinitialise(frame):
            positions = self.marker_positions()
        log_lik = self.sensor.log_likelihood(
            positions, self.problem.measured[frame, cols]
        ).sum(axis=1)
        best = log_lik.max()
        finite = bool(np.isfinite(best))
        out.degenerate[frame, cols] = (not finite) or best < LOG_UNDERFLOW
        if finite:
            self.log_weights = self.log_weights + log_lik
        log_weights, weights = normalise_log_weights(self.log_weights[:, None])
        self.log_weights = log_weights[:, 0]
        if self.history is not None:
            self.history.states[frame, :, 0, :POSE_DIM] = self.poses
            if self.jitter is not None:
                self.history.states[frame, :, 0, POSE_DIM:] = self.jitter.reshape(self.n, -1)
            self.history.log_weights[frame, :, 0] = self.log_weights
        if self.noise is not None:
            self.noise_scales[frame] = self.noise.posterior_scales(weights[:, 0])
        ess = 1.0 / float(weights[:, 0] @ weights[:, 0])
        out.ess[frame, cols] = ess
        marker_weights = np.broadcast_to(weights, (self.n, cols.size))
        out.estimates_m[frame, cols], out.covariances_m2[frame, cols] = weighted_moments(
            positions, marker_weights
        )
        snapshot = positions, np.ascontiguousarray(marker_weights)

        if ess < self.spec.ess_threshold * self.n:
            ancestors = self.resample(weights, self.rng)[:, 0]
            if self.history is not None:
                self.history.parents[frame, :, 0] = ancestors
            self.poses = self.poses[ancestors]
            if self.noise is not None:
                self.noise.resample(ancestors)
            if self.jitter is not None:
                self.jitter = gather_rows(
                    self.jitter, np.broadcast_to(ancestors[:, None], self.jitter.shape[:2])
                )
            self.log_weights = np.full(self.n, -np.log(self.n))
            out.resampled[frame, cols] = True
        return snapshot


def check_rigid_scene(spec: FilterSpec, markers: int) -> None:
    """SpecError unless the scene's ``markers`` make a rigid body (at least 2; valid
    ``rigid_markers``)."""
    if markers < 2:
        raise SpecError("filter.method", "the rigid filter needs a body of at least 2 markers")
    rigid_marker_indices(spec, markers)


def rigid_history_dim(
    spec: FilterSpec, markers: int, frame_period_s: float, dimension: int = 2
) -> int:
    """The largest state D a smoother records for the rigid filter's clouds (the pose with
    its layout jitter, or the free markers' motion model); in 3D (``engine.filters.rigid3d``,
    a Kalman filter that records no particle history) the per-marker model's, an upper bound."""
    per_marker = motion_model_of(spec, frame_period_s, dimension).state_dim
    if dimension != 2:
        return per_marker
    jitter = 2 * markers if spec.layout_jitter_m > 0 else 0
    return max(per_marker, pose_motion_of(spec, frame_period_s, jitter).state_dim)


def rigid_marker_indices(spec: FilterSpec, markers: int) -> NDArray[np.intp]:
    """0-based indices of the rigid markers; validates ``rigid_markers``."""
    if spec.rigid_markers is None:
        return np.arange(markers)
    chosen = sorted(set(spec.rigid_markers))
    if chosen[-1] > markers:
        raise SpecError(
            "filter.rigid_markers",
            f"marker {chosen[-1]} does not exist: the scene has {markers} markers",
        )
    if len(chosen) < 2:
        raise SpecError("filter.rigid_markers", "a rigid body needs at least 2 markers")
    return np.asarray(chosen, dtype=np.intp) - 1


def rigid(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """Rigid-body particle filter (pose under constant velocity) + per-marker filters for the
    markers outside the body. The pose cloud resamples when ESS < ess_threshold * N."""
    clouds = rigid_clouds(problem, spec, rng)
    return rigid_output(run_clouds(clouds, problem, hooks), clouds)


@dataclass(frozen=True)
class RigidOutput(FilterOutput):
    """The filter's output and the pose cloud's consistency test (``engine.consistency``)."""

    consistency: ConsistencyTrace | None = None
    rigid: dict[str, object] | None = None


def rigid_output(output: FilterOutput, clouds: list[Cloud]) -> RigidOutput:
    """``output`` with the consistency trace of the pose cloud ``clouds[0]``."""
    pose = clouds[0]
    assert isinstance(pose, PoseCloud)
    return RigidOutput(**vars(output), consistency=pose.consistency(), rigid=pose.summary())


def rigid_clouds(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator
) -> list[Cloud]:
    """The rigid filter's clouds: the pose cloud of the body, then (if any) the per-marker
    bootstrap filters of the markers outside it."""
    markers = problem.shape[1]
    check_rigid_scene(spec, markers)
    body = rigid_marker_indices(spec, markers)
    pose_rng, free_rng = rng.spawn(2)
    start = None
    if spec.rigid_layout == "learned":
        start = layout_start(problem, spec, body)
    elif spec.rigid_noise == "adaptive":
        start = velocity_start(problem, spec, body)
    clouds: list[Cloud] = [PoseCloud(problem, spec, pose_rng, body, start)]
    free = np.setdiff1d(np.arange(markers), body)
    if free.size:
        clouds.append(MarkerClouds(problem, spec, free_rng, np.inf, markers=free))
    return clouds


START_FRAMES = 12
"""The main pass's frame-0 pose and velocity come from a quadratic fit to the layout's per-frame
poses over (at most) this many first frames."""
START_SPREAD = 2.0
"""The main pass draws its frame-0 poses with this times the fit's standard errors."""
START_FLOOR = (0.005, 0.005, 0.005, 0.1, 0.1, 0.2)
"""Floors of those standard errors: m, m, m of marker motion (theta's times the body radius),
m/s, m/s, rad/s."""


@dataclass(frozen=True)
class LayoutStart:
    """Where the pose cloud starts: the learnt layout (``layout_start``; None when the layout
    is given, ``velocity_start``) and the pose distribution at frame 0 fitted to the first
    frames (mean ``(6,)``, covariance ``(6, 6)``; None where too few frames had a pose)."""

    layout: LayoutEstimate | None
    mean: FloatArray | None
    covariance: FloatArray | None


def layout_start(
    problem: TrackingProblem, spec: FilterSpec, body: NDArray[np.intp]
) -> LayoutStart:
    """The layout by generalised Procrustes analysis of every frame's position fixes
    (``sensor.position_fixes``: Fisher-weighted triangulations; ``procrustes_layout``; no
    particles: O(T M) per iteration), and the frame-0 pose from its per-frame poses
    (``start_pose``): the main pass runs with that layout, from that pose and velocity. The
    recording is read twice (a two-pass method, like the smoothers); the cost is negligible
    against the particles'."""
    fixes = problem.sensor.position_fixes(problem.measured[:, body])
    layout = problem.prior_mean_m[body]
    initial = layout - layout.mean(axis=0)
    anchors = fixes.valid[0]
    if anchors.sum() < 2:
        anchors = np.ones(body.size, dtype=bool)
    layout_estimate, poses = procrustes_layout(
        fixes.points_m, fixes.covariances_m2, fixes.valid, initial, anchors
    )
    offsets = layout_estimate.offsets_m
    radius_m = float(np.sqrt(np.mean(np.sum(offsets**2, axis=1)))) or 1.0
    start = start_pose(poses[:START_FRAMES], problem.frame_period_s, radius_m)
    mean, covariance = (None, None) if start is None else start
    return LayoutStart(layout_estimate, mean, covariance)


def velocity_start(
    problem: TrackingProblem, spec: FilterSpec, body: NDArray[np.intp]
) -> LayoutStart | None:
    """The layout given (the prior's frame-0 configuration): the frame-0 velocities fitted to
    the first frames' poses (``fit_poses`` of that layout on the position fixes,
    ``start_pose``), the position and angle the prior's (mean and ``prior_std_m``); None when
    the fit cannot be made (the cloud then starts from the prior alone)."""
    frames = min(START_FRAMES, problem.shape[0])
    fixes = problem.sensor.position_fixes(problem.measured[:frames, body])
    layout = problem.prior_mean_m[body]
    centre = layout.mean(axis=0)
    offsets = layout - centre
    weights = np.where(fixes.valid, 1.0 / np.trace(fixes.covariances_m2, axis1=-2, axis2=-1), 0)
    poses = fit_poses(offsets, fixes.points_m, weights)
    radius_m = float(np.sqrt(np.mean(np.sum(offsets**2, axis=1)))) or 1.0
    fitted = start_pose(poses, problem.frame_period_s, radius_m)
    if fitted is None:
        return None
    mean, covariance = fitted
    mean[:3] = [centre[0], centre[1], 0.0]
    covariance[:3, :] = 0.0
    covariance[:, :3] = 0.0
    std = np.array([spec.prior_std_m, spec.prior_std_m, spec.prior_std_m / radius_m])
    covariance[:3, :3] = np.diag(std**2)
    return LayoutStart(None, mean, covariance)


def start_pose(
    poses: FloatArray, frame_period_s: float, radius_m: float
) -> tuple[FloatArray, FloatArray] | None:
    """Pose (c, theta, v, omega) at frame 0 and its covariance from per-frame poses ``(K, 3)``
    (NaN = none): per coordinate, least squares x_k = x_0 + v t_k + a t_k^2 / 2 (theta
    unwrapped), covariance s^2 (A^T A)^-1 with s^2 the residual variance, times START_SPREAD^2,
    plus START_FLOOR^2. None unless frame 0 and at least 6 frames have a pose."""
    valid = ~np.isnan(poses[:, 0])
    if not valid[0] or valid.sum() < 6:
        return None
    t = np.flatnonzero(valid) * frame_period_s
    values = poses[valid].copy()
    values[:, 2] = np.unwrap(values[:, 2])
    design = np.stack([np.ones_like(t), t, t * t / 2], axis=1)
    coef, _, _, _ = np.linalg.lstsq(design, values, rcond=None)  # (3, 3): (x0, v, a) x coord
    residual = values - design @ coef
    dof = max(1, t.size - 3)
    inverse = np.linalg.inv(design.T @ design)[:2, :2]
    mean = np.concatenate([coef[0], coef[1]])
    covariance = np.zeros((POSE_DIM, POSE_DIM))
    for j in range(3):
        var = float(residual[:, j] @ residual[:, j]) / dof
        block = START_SPREAD**2 * var * inverse
        idx = [j, j + 3]
        covariance[np.ix_(idx, idx)] = block
    floor = np.array(START_FLOOR)
    floor[2] /= radius_m
    covariance += np.diag(floor**2)
    return mean, covariance


def resolve_layout(spec: FilterSpec, truth_m: FloatArray | None) -> FilterSpec:
    """``rigid_layout`` 'auto' -> 'fixed' when the layout is known (the truth at frame 0 of
    every marker, or ``prior_mean_m`` given), else 'learned'."""
    if spec.rigid_layout != "auto":
        return spec
    known = spec.prior_mean_m is not None or (
        truth_m is not None and not bool(np.isnan(truth_m[0]).any())
    )
    return spec.model_copy(update={"rigid_layout": "fixed" if known else "learned"})
