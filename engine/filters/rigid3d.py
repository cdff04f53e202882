"""The rigid-body filter in 3D: an iterated error-state Kalman filter on SE(3) with the marker
layout in the state, a self-tuning motion-noise level, a consistency test with
re-initialisation, and its Rauch-Tung-Striebel smoother.

Why a Kalman filter and not the planar rigid filter's particles: at 0.3 px a marker's
likelihood is about 1 mm wide while the body moves about 13 mm per frame; a pose cloud in 12
dimensions (plus 3 M layout offsets to learn) would need a proposal that sees the measurements,
and the pose posterior given 8 markers x 2-8 cameras is very nearly Gaussian. Measured on
``lab-8-cams-occluded`` (``bench/bench_rigid3d.py``) this filter + RTS reaches about 1 mm with
the layout learned (README "rigid in 3D"), at about the per-marker EKF's cost.

State (Sola 2017, "Quaternion kinematics for the error-state Kalman filter", sec. 7: the
nominal orientation is kept outside the state, the filter estimates a 3-vector error)::

    nominal  p (3), R (SO(3), a rotation matrix; scipy's scalar-last quaternion in the summary),
             v (3), w (3, world frame), b_1..b_M (3 each, body-frame marker offsets)
    error    delta = (dp, dtheta, dv, dw, db_1..db_M), n = 12 + 3 M, R_true = Exp(dtheta) R

Marker m sits at x_m = p + R b_m, so dx_m / d delta = [I, -[R b_m]_x, 0, 0, .., R (at b_m), ..].
Motion: constant linear and angular velocity with piecewise-constant white accelerations
a ~ N(0, s_a^2 sigma_a^2 I), alpha ~ N(0, s_w^2 sigma_w^2 I) (sigma_a = ``accel_noise_m_s2``,
sigma_w = ``angular_accel_noise_rad_s2``) and, where ``layout_jitter_m`` > 0, a random walk of the
offsets::

    p' = p + dt v,  v' = v,  R' = Exp(dt w) R,  w' = w,  b' = b
    F:  dp' = dp + dt dv,  dtheta' = Exp(dt w) dtheta + dt J_l(dt w) dw   (J_l the left
        Jacobian of SO(3)),  Q per axis sigma^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]].

Measurement: every camera's centroid of every marker it sees (``PinholeCamera.project``,
``jacobian``: dh/d delta = J_cam dx_m / d delta); a camera that alone sees a marker still
constrains it. Update: iterated EKF (Gauss-Newton on the MAP cost, Bell & Cathey 1993) in
information form, R diagonal::

    A_i = Pbar^-1 + H_i^T W H_i,   delta_{i+1} = A_i^-1 H_i^T W (z - h(x_i) + H_i delta_i),
    x_{i+1} = xbar [+] delta_{i+1},   P = A^-1 (last linearisation),

up to ``UPDATE_ITERATIONS`` iterations, relinearising only while a step moves some position,
offset (m) or angle (rad) by more than ``UPDATE_TOLERANCE`` (1 mm: the pinhole's curvature over
1 mm at the lab's 2-5 m is ~1e-4 px against 0.3 px of noise). Measured on
``lab-8-cams-occluded`` (seeds 0, 1): one iteration (the EKF) and 2-6 agree to 3 um in every
worst-marker RMSE, so a frame tracked in steady state costs one linearisation; the iterations
are for the large corrections of frame 0 (a 5 cm prior), a re-initialisation and fast motion.
The covariance reset of the injected angle (Sola's G = I - [dtheta/2]_x)
is left out: dtheta is below a milliradian after the first frames.

Learned layout (``rigid_layout`` 'learned'): the offsets are state components (linear-Gaussian
given the pose: the Rao-Blackwellised part of the planar design, here jointly in one Kalman
filter). The body frame is the world frame at frame 0, centred on the triangulated markers'
centroid (a gauge: the pose there has a tiny prior ``GAUGE_STD``). A marker triangulated at
frame 0 gets b_m = y_m - p_0 with the triangulation's covariance (frame 0's data then updates
nothing else: it is in the triangulation); a marker first triangulated at frame k is added
there, b_m = Rbar^T (y - pbar), with covariance J P_pose J^T + Rbar^T C_y Rbar and its
cross-covariances with the pose (the delayed landmark initialisation of EKF-SLAM), its centroids
used from frame k + 1; a marker never triangulated starts from the prior mean with
``prior_std_m``. 'fixed' keeps the prior's frame-0 configuration (``FIXED_LAYOUT_STD``).

Self-tuning noise (``rigid_noise`` 'adaptive'): a multiple-model estimate of the two noise
levels s_a, s_w on the grid ``NOISE_LEVELS`` (the IMM idea of Blom & Bar-Shalom 1988, with the
models differing only in Q, and one moment-matched Gaussian kept): per channel a sticky Markov
chain over the levels (``NOISE_SWITCH`` per frame), its probabilities updated by each level's
predictive likelihood N(z; h(xbar), H Pbar_j H^T + R) at the prediction (by Woodbury: only
n x n factorisations), the frame then predicted with E[s^2] under the posterior. The adaptive
mode also widens the angular-velocity prior by ``PRIOR_SPREAD_HIGH`` (a Gaussian filter needs no
samples to cover a wide prior). 'fixed' uses the spec's levels as given. Measured on
``lab-8-cams-occluded`` (seeds 0-2, + RTS, worst marker): 0.55 mm adaptive against 1.02 mm at
the fixed default levels (150 m/s^2, 20 rad/s^2: the posterior settles near 3 m/s^2 and 8
rad/s^2). The planar filter's ``AdaptiveNoise`` (per-particle log-scales, selected by
resampling) needs particles; this is its Gaussian counterpart. Likewise ``layout.fit_pose`` is
planar: ``fit_pose_3d`` is its Kabsch form.

Consistency (``engine.consistency``): the NIS nu^T S^-1 nu of the frame's centroids against the
prediction (the full S, the pose correlating the markers), chi-square with as many degrees of
freedom as measured coordinates; after ``LOST_AFTER_FRAMES`` inconsistent frames in a row the
adaptive filter re-initialises the pose from the frame's triangulated markers (3D Kabsch,
``fit_pose_3d``) when the prediction misses them (``REINIT_MISS_FACTOR``), and says so.

Smoother (``rigid3d_smooth``): RTS on the error state, with the linearisation points stored:
G_k = P_k F_{k+1}^T Pbar_{k+1}^-1, delta_k = G_k (x^s_{k+1} [-] xbar_{k+1}) (the angle part
Log(R^s_{k+1} Rbar_{k+1}^T)), x^s_k = x_k [+] delta_k, P^s_k = P_k + G_k (P^s_{k+1} -
Pbar_{k+1}) G_k^T; a re-initialisation cuts the smoother at itself and at the first of the
inconsistent frames that led to it, which keep their filtered estimates (no motion model
explains them: smoothed through, they would drag the frames before them along). The run that
led to it starts after the last frame whose re-initialisation was refused because the
prediction still met the triangulated markers: a body inconsistent in every frame but tracked
(not rigid, e.g. gait-lab's 26 markers as one body) is smoothed, not left filtered, and the
summary says it is not rigid (``rigidity_note``). Marker covariances are the linearised
J P J^T of the pose and offset.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from engine.consistency import LOST_AFTER_FRAMES, ConsistencyTrace
from engine.errors import SpecError
from engine.filters.adaptive_noise import PRIOR_SPREAD_HIGH
from engine.filters.base import FilterHooks, FilterOutput, TrackingProblem
from engine.filters.extended import iterated_update
from engine.filters.gaussian import GaussianTrack, gaussian_predict, gaussian_prior
from engine.filters.rigid import REINIT_MISS_FACTOR, RigidOutput, rigid_marker_indices
from engine.filters.rigid3d_kernel import point_information
from engine.geometry import BoolArray, FloatArray
from engine.motion_models import motion_model_of
from engine.sensors.base import CAMERA_CLEARANCE_M
from engine.sensors.pinhole import PinholeCamera
from engine.sensors.pinhole_kernel import pack_cameras
from engine.spec import FilterSpec

FrameCallback = Callable[[int, FloatArray, FloatArray, FloatArray], None]
"""``on_frame(k, x, R, P)``: a frame's filtered nominal state, rotation, error covariance."""

POSE_ERROR_DIM = 12
"""dp, dtheta, dv, dw."""
P_, TH_, V_, W_ = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)

UPDATE_ITERATIONS = 6
"""Most Gauss-Newton iterations of one update."""
UPDATE_TOLERANCE = 1e-3
"""An update has converged when no position or offset (m) or angle (rad) moves more."""
GAUGE_STD = 1e-4
"""Prior std of the frame-0 pose (m, rad) when the layout is learnt: the body frame's gauge."""
FIXED_LAYOUT_STD = 1e-6
"""Std of the offsets of a 'fixed' layout (m): fixed, but kept in the one state."""
LAYOUT_FLOOR_STD = 1e-4
"""Floor of a triangulated offset's initial std (m)."""
UNSEEN_OFFSET_STD = 1.0
"""Std of an offset not yet initialised (m): its marker's centroids are not used before."""
NOISE_LEVELS: FloatArray = 2.0 ** np.arange(-6.0, 3.0)
"""Self-tuning multipliers of each noise std (1/64 to 4 times the spec's level)."""
NOISE_SWITCH = 0.02
"""Per-frame probability of leaving a noise level (spread uniformly over the levels)."""
NOT_RIGID_FRACTION = 0.5
"""Above this fraction of inconsistent frames the summary says the body is not one rigid body
(the test's false-alarm rate is ``CONSISTENCY_ALPHA``, 1e-3)."""


def skew(v: FloatArray) -> FloatArray:
    """[v]_x ``(..., 3, 3)`` of vectors ``(..., 3)``: [v]_x u = v x u."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def so3_exp(phi: FloatArray) -> FloatArray:
    """Exp(phi) = I + sin|phi| [u]_x + (1 - cos|phi|) [u]_x^2 (Rodrigues), ``(3, 3)``."""
    angle = float(np.linalg.norm(phi))
    k = skew(phi)
    if angle < 1e-8:
        return np.eye(3) + k + 0.5 * k @ k
    return np.eye(3) + (math.sin(angle) / angle) * k + ((1 - math.cos(angle)) / angle**2) * k @ k


def so3_log(rotation: FloatArray) -> FloatArray:
    """Log(R) ``(3,)``, the rotation vector (scipy's as_rotvec)."""
    return np.asarray(Rotation.from_matrix(rotation).as_rotvec())


def left_jacobian(phi: FloatArray) -> FloatArray:
    """J_l(phi) = I + (1 - cos a)/a^2 [phi]_x + (a - sin a)/a^3 [phi]_x^2, a = |phi|."""
    angle = float(np.linalg.norm(phi))
    k = skew(phi)
    if angle < 1e-6:
        return np.eye(3) + 0.5 * k + k @ k / 6.0
    return (
        np.eye(3)
        + ((1 - math.cos(angle)) / angle**2) * k
        + ((angle - math.sin(angle)) / angle**3) * k @ k
    )


def fit_pose_3d(
    offsets_m: FloatArray, points_m: FloatArray
) -> tuple[FloatArray, FloatArray, float]:
    """(centre ``(3,)``, R ``(3, 3)``, rms residual m) placing body-frame offsets ``(K, 3)`` on
    points ``(K, 3)`` in least squares (Kabsch 1976: R = V diag(1, 1, det(V U^T)) U^T from the
    SVD U S V^T of the centred cross-covariance sum o' p'^T; c = mean p - R mean o). K >= 3
    non-collinear points fix R (fewer: R is one of the minimisers)."""
    o_mean, p_mean = offsets_m.mean(axis=0), points_m.mean(axis=0)
    cross = (offsets_m - o_mean).T @ (points_m - p_mean)
    u, _, vt = np.linalg.svd(cross)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    centre = p_mean - rotation @ o_mean
    residual = points_m - (centre + offsets_m @ rotation.T)
    return centre, rotation, float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))


@dataclass
class Linearisation:
    """One frame's centroids linearised at a state, in information form (R diagonal): the
    information H^T W H ``(n, n)``, the gradient H^T W nu ``(n,)`` and nu^T W nu of the
    residuals nu = z - h, the number of measured coordinates, the markers measured ``(M,)``.
    Every row of marker m has dh/d delta = J_c D_m with D_m = dx_m / d delta, so H^T W H =
    sum_m D_m^T I_m D_m with the marker's point information I_m = sum_c J_c^T J_c / sigma_c^2
    (3 x 3): no stacked H is formed."""

    information: FloatArray
    gradient: FloatArray
    weighted_square: float
    rows: int
    measured: BoolArray


@dataclass
class ErrorStateTrack:
    """What the smoother needs, per frame: filtered nominal x ``(T, n)`` (angle slots 0), R
    ``(T, 3, 3)``, P ``(T, n, n)``; predicted xbar, Rbar, Pbar and F (from frame k - 1; frame 0's
    unused); ``restart``: the frames where the filter re-initialised (``reinitialised_frames``);
    ``cut``: the frames k whose smoothed state the smoother does not carry back to k - 1 (a
    restart and the lost run that led to it, module docstring), so frame k - 1 keeps its
    filtered estimate."""

    x: FloatArray
    rotation: FloatArray
    p: FloatArray
    x_pred: FloatArray
    rotation_pred: FloatArray
    p_pred: FloatArray
    f: FloatArray
    restart: BoolArray
    cut: BoolArray

    @classmethod
    def allocate(cls, frames: int, n: int) -> ErrorStateTrack:
        return cls(
            np.zeros((frames, n)), np.tile(np.eye(3), (frames, 1, 1)), np.zeros((frames, n, n)),
            np.zeros((frames, n)), np.tile(np.eye(3), (frames, 1, 1)),
            np.zeros((frames, n, n)), np.zeros((frames, n, n)), np.zeros(frames, dtype=bool),
            np.zeros(frames, dtype=bool),
        )


@dataclass
class NoiseModel:
    """The two self-tuning channels (linear, angular): probabilities over ``NOISE_LEVELS``
    ``(2, L)`` (a single level 1 when fixed)."""

    adaptive: bool
    levels: FloatArray = field(default_factory=lambda: np.ones(1))
    probabilities: FloatArray = field(default_factory=lambda: np.ones((2, 1)))

    @classmethod
    def of(cls, adaptive: bool) -> NoiseModel:
        if not adaptive:
            return cls(False)
        levels = NOISE_LEVELS.copy()
        return cls(True, levels, np.full((2, levels.size), 1.0 / levels.size))

    def reset(self) -> None:
        self.probabilities[:] = 1.0 / self.levels.size

    def variance_multipliers(self) -> FloatArray:
        """E[s^2] per channel ``(2,)``."""
        out: FloatArray = self.probabilities @ self.levels**2
        return out


class RigidBody3D:
    """The error-state filter of one rigid body of ``markers`` (indices into the problem)."""

    def __init__(
        self,
        problem: TrackingProblem,
        spec: FilterSpec,
        markers: NDArray[np.intp],
        record: bool = True,
    ) -> None:
        self.problem, self.spec, self.markers = problem, spec, markers
        self.sensor = problem.sensor
        self.dt = problem.frame_period_s
        self.m = markers.size
        self.n = POSE_ERROR_DIM + 3 * self.m
        self.measured = problem.measured[:, markers]
        self.frames = self.measured.shape[0]
        self.learned = spec.rigid_layout == "learned"
        self.noise = NoiseModel.of(spec.rigid_noise == "adaptive")
        self.reinitialise_when_lost = self.noise.adaptive
        self.inverse_variance = 1.0 / self.sensor.noise_std**2  # (C,)
        self.measured = np.ascontiguousarray(self.measured, dtype=float)
        self.camera_table: FloatArray | None = None
        if isinstance(self.sensor, PinholeCamera):
            camera = self.sensor
            self.camera_table = pack_cameras(
                camera.rotation, camera.translation_m, camera.focal_px,
                camera.principal_point_px, camera.distortion,
            )
        dt = self.dt
        block = np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        self.q_linear = np.zeros((self.n, self.n))
        self.q_angular = np.zeros((self.n, self.n))
        for q, (pos, vel) in ((self.q_linear, (P_, V_)), (self.q_angular, (TH_, W_))):
            for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)):
                q[(pos, vel)[i], (pos, vel)[j]] = block[i, j] * np.eye(3)
        self.u = np.zeros((2, self.n, 3))  # Q of a channel = sigma^2 U U^T
        for channel, (pos, vel) in enumerate(((P_, V_), (TH_, W_))):
            self.u[channel, pos] = dt**2 / 2 * np.eye(3)
            self.u[channel, vel] = dt * np.eye(3)
        self.u_both = np.concatenate([self.u[0], self.u[1]], axis=1)  # (n, 6)
        self.q_layout = np.zeros((self.n, self.n))
        if spec.layout_jitter_m > 0:
            idx = np.arange(POSE_ERROR_DIM, self.n)
            self.q_layout[idx, idx] = spec.layout_jitter_m**2
        self.active = np.zeros(self.m, dtype=bool)  # offsets initialised
        self.layout_samples = np.zeros(self.m)  # frames whose centroids updated the offset
        # every frame's states for the smoother (T n^2 floats, three times): only when asked
        self.track = ErrorStateTrack.allocate(self.frames if record else 1, self.n)
        self.record = record
        self.last: tuple[FloatArray, FloatArray, FloatArray] | None = None
        self.nis, self.dof = np.zeros(self.frames), np.zeros(self.frames)
        self.noise_scales = np.ones((self.frames, 2))
        self.degenerate = np.zeros((self.frames, self.m), dtype=bool)
        self.lost_frames = 0
        self.reinitialised_frames: list[int] = []
        self.on_target_frame = 0  # the last lost frame whose prediction met its markers
        self._triangulated: tuple[FloatArray, FloatArray] | None = None
        self.initialised_at_zero = np.zeros(self.m, dtype=bool)

    # --- geometry ---------------------------------------------------------------------------

    def offsets(self, x: FloatArray) -> FloatArray:
        """b ``(M, 3)`` of a state ``(n,)``."""
        return x[POSE_ERROR_DIM:].reshape(self.m, 3)

    def marker_positions(self, x: FloatArray, rotation: FloatArray) -> FloatArray:
        """x_m = p + R b_m ``(M, 3)``."""
        return np.asarray(x[P_] + self.offsets(x) @ rotation.T)

    def marker_covariances(self, x: FloatArray, rotation: FloatArray, p: FloatArray) -> FloatArray:
        """J_m P J_m^T ``(M, 3, 3)``, J_m = [I, -[R b_m]_x, R] on (dp, dtheta, db_m)."""
        rb = self.offsets(x) @ rotation.T
        j = np.zeros((self.m, 3, 9))
        j[:, :, 0:3] = np.eye(3)
        j[:, :, 3:6] = -skew(rb)
        j[:, :, 6:9] = rotation
        idx = np.empty((self.m, 9), dtype=np.intp)
        idx[:, :6] = np.arange(6)
        idx[:, 6:] = POSE_ERROR_DIM + 3 * np.arange(self.m)[:, None] + np.arange(3)
        sub = p[idx[:, :, None], idx[:, None, :]]  # (M, 9, 9)
        cov: FloatArray = j @ sub @ np.swapaxes(j, -1, -2)
        return 0.5 * (cov + np.swapaxes(cov, -1, -2))

    @staticmethod
    def inject(
        x: FloatArray, rotation: FloatArray, delta: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """x [+] delta: additive but the angle, R = Exp(dtheta) R."""
        out = x + delta
        out[TH_] = 0.0
        return out, so3_exp(delta[TH_]) @ rotation

    def linearise(self, frame: int, x: FloatArray, rotation: FloatArray) -> Linearisation:
        """The frame's centroids of the active markers linearised at (x, R)
        (``Linearisation``); a camera the marker is behind of is left out."""
        world = self.marker_positions(x, rotation)
        point_info, point_grad, square, seen = self.point_terms(frame, world)
        # D_m = [A_m, R] on ((dp, dtheta), db_m), A_m = [I, -[R b_m]_x]
        a = np.empty((self.m, 3, 6))
        a[:, :, :3] = np.eye(3)
        a[:, :, 3:] = -skew(self.offsets(x) @ rotation.T)
        ia = point_info @ a  # (M, 3, 6)
        n, b = self.n, POSE_ERROR_DIM
        info = np.zeros((n, n))
        info[:6, :6] = np.einsum("mki,mkj->ij", a, ia)
        cross = np.einsum("mki,kj->imj", ia, rotation).reshape(6, 3 * self.m)
        info[:6, b:] = cross
        info[b:, :6] = cross.T
        blocks = np.einsum("ki,mkl,lj->mij", rotation, point_info, rotation)
        diagonal = np.zeros((self.m, 3, self.m, 3))
        diagonal[np.arange(self.m), :, np.arange(self.m), :] = blocks
        info[b:, b:] = diagonal.reshape(3 * self.m, 3 * self.m)
        grad = np.zeros(n)
        grad[:6] = np.einsum("mki,mk->i", a, point_grad)
        grad[b:] = (point_grad @ rotation).ravel()
        measured: BoolArray = np.asarray(seen.any(axis=1))
        return Linearisation(info, grad, square, 2 * int(seen.sum()), measured)

    def point_terms(
        self, frame: int, world: FloatArray
    ) -> tuple[FloatArray, FloatArray, float, BoolArray]:
        """Per active marker at points ``world`` ``(M, 3)``: the point information I_m
        ``(M, 3, 3)``, gradient g_m ``(M, 3)`` (``Linearisation``), nu^T W nu and the cameras
        used ``(M, C)``: compiled for a pinhole camera (``rigid3d_kernel``), else through the
        sensor's ``project`` and ``jacobian``."""
        z = self.measured[frame]
        if self.camera_table is not None:
            info = np.empty((self.m, 3, 3))
            grad = np.empty((self.m, 3))
            seen = np.empty(z.shape[:2], dtype=bool)
            square = point_information(
                np.ascontiguousarray(world), z, self.active, self.camera_table,
                self.inverse_variance, CAMERA_CLEARANCE_M, info, grad, seen,
            )
            return info, grad, float(square), seen
        projected = self.sensor.project(world)  # (M, C, 2), NaN behind a camera
        seen = ~np.isnan(z[..., 0]) & ~np.isnan(projected[..., 0]) & self.active[:, None]
        weights = np.where(seen, self.inverse_variance, 0.0)  # (M, C)
        residual = np.where(seen[..., None], z - projected, 0.0)
        jac = np.where(seen[..., None, None], self.sensor.jacobian(world), 0.0)  # (M, C, 2, 3)
        info = np.einsum("mc,mczi,mczj->mij", weights, jac, jac)
        grad = np.einsum("mc,mczi,mcz->mi", weights, jac, residual)
        square = float(np.einsum("mc,mcz->", weights, residual * residual))
        return info, grad, square, seen

    def _triangulated_all(self) -> tuple[FloatArray, FloatArray]:
        """Every frame's triangulated markers ``(T, M, 3)`` and covariances (first use)."""
        if self._triangulated is None:
            fixes = self.sensor.position_fixes(self.measured)
            points = np.where(fixes.valid[..., None], fixes.points_m, np.nan)
            self._triangulated = points, fixes.covariances_m2
        assert self._triangulated is not None
        return self._triangulated

    def triangulated(self, frame: int) -> tuple[FloatArray, FloatArray]:
        """The body's markers triangulated at ``frame`` ``(M, 3)`` (NaN: fewer than 2 cameras)
        and their covariances ``(M, 3, 3)``."""
        points, cov = self._triangulated_all()
        return points[frame], cov[frame]

    # --- the filter -------------------------------------------------------------------------

    def prior(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Frame 0's (x, R, P) (module docstring); marks the initialised offsets active."""
        spec = self.spec
        x, p = np.zeros(self.n), np.zeros((self.n, self.n))
        angular_std = spec.prior_angular_velocity_std_rad_s * (
            PRIOR_SPREAD_HIGH if self.noise.adaptive else 1.0
        )
        p[V_, V_] = spec.prior_velocity_std_m_s**2 * np.eye(3)
        p[W_, W_] = angular_std**2 * np.eye(3)
        prior_m = self.problem.prior_mean_m[self.markers]
        b = slice(POSE_ERROR_DIM, self.n)
        if not self.learned:
            centre = prior_m.mean(axis=0)
            radius = float(np.sqrt(np.mean(np.sum((prior_m - centre) ** 2, axis=1)))) or 1.0
            x[P_], x[b] = centre, (prior_m - centre).ravel()
            p[P_, P_] = spec.prior_std_m**2 * np.eye(3)
            p[TH_, TH_] = (spec.prior_std_m / radius) ** 2 * np.eye(3)
            p[b, b] = FIXED_LAYOUT_STD**2 * np.eye(3 * self.m)
            self.active[:] = True
            return x, np.eye(3), p
        points, cov = self.triangulated(0)
        ok: BoolArray = np.asarray(
            np.isfinite(points).all(axis=1) & np.isfinite(cov).all(axis=(1, 2)), dtype=bool
        )
        everywhere, _ = self._triangulated_all()
        never: BoolArray = np.asarray(~np.isfinite(everywhere).all(axis=-1).any(axis=0))
        centre = points[ok].mean(axis=0) if ok.any() else prior_m.mean(axis=0)
        x[P_] = centre
        p[P_, P_] = GAUGE_STD**2 * np.eye(3)
        p[TH_, TH_] = GAUGE_STD**2 * np.eye(3)
        for i in range(self.m):
            rows = slice(POSE_ERROR_DIM + 3 * i, POSE_ERROR_DIM + 3 * i + 3)
            if ok[i]:
                x[rows] = points[i] - centre
                p[rows, rows] = cov[i] + LAYOUT_FLOOR_STD**2 * np.eye(3)
                self.active[i] = True
            elif never[i]:  # no triangulation ever: the prior's
                x[rows] = prior_m[i] - centre
                p[rows, rows] = spec.prior_std_m**2 * np.eye(3)
                self.active[i] = True
            else:  # initialised when first triangulated
                p[rows, rows] = UNSEEN_OFFSET_STD**2 * np.eye(3)
        self.initialised_at_zero = ok.copy()
        return x, np.eye(3), p

    def transition(
        self, x: FloatArray, rotation: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(xbar, Rbar, Exp(dt w), dt J_l(dt w)) of the nominal motion (module docstring)."""
        dt = self.dt
        phi = dt * x[W_]
        step = so3_exp(phi)
        xbar = x.copy()
        xbar[P_] += dt * x[V_]
        return xbar, step @ rotation, step, dt * left_jacobian(phi)

    def transition_matrix(self, step: FloatArray, spin: FloatArray) -> FloatArray:
        """F ``(n, n)``: the identity but dp' += dt dv, dtheta' = step dtheta + spin dw."""
        f = np.eye(self.n)
        f[P_, V_] = self.dt * np.eye(3)
        f[TH_, TH_] = step
        f[TH_, W_] = spin
        return f

    def propagate(self, p: FloatArray, step: FloatArray, spin: FloatArray) -> FloatArray:
        """F P F^T in O(n) rows: F differs from the identity only in the pose rows."""
        dt = self.dt
        a = p.copy()
        a[P_] += dt * p[V_]
        a[TH_] = step @ p[TH_] + spin @ p[W_]
        b = a.copy()
        b[:, P_] += dt * a[:, V_]
        b[:, TH_] = a[:, TH_] @ step.T + a[:, W_] @ spin.T
        return b

    def process(self, multipliers: FloatArray) -> FloatArray:
        """Q at variance multipliers (linear, angular) of the spec's levels."""
        spec = self.spec
        q: FloatArray = (
            multipliers[0] * spec.accel_noise_m_s2**2 * self.q_linear
            + multipliers[1] * spec.angular_accel_noise_rad_s2**2 * self.q_angular
            + self.q_layout
        )
        return q

    def tune_noise(self, propagated: FloatArray, lin: Linearisation) -> FloatArray:
        """Update each channel's level probabilities with the frame's predictive likelihood
        at the prediction; returns the posterior E[s^2] per channel ``(2,)``.

        Each channel's Q is rank 3, c U U^T (U: dt^2/2 on the positions or angles, dt on the
        velocities); with S_0 = H Pbar_0 H^T + R the prediction without either channel,
        V = H [U_a U_w] and C = diag(c_a I, c_w I), log N(nu; 0, S_0 + V C V^T) -
        log N(nu; 0, S_0) = (y' K^-1 y') / 2 - log det K / 2, K = I + C^1/2 M C^1/2,
        y' = C^1/2 y, y = V^T S_0^-1 nu, M = V^T S_0^-1 V (Woodbury and the determinant
        lemma). In information form (Lambda = H^T W H, g = H^T W nu, A = Pbar_0^-1 + Lambda):
        y = U^T (g - Lambda A^-1 g), M = U^T (Lambda - Lambda A^-1 Lambda) U: one n x n
        inverse and solve per frame, 6 x 6 ones per level. The linear channel is updated
        at the angular one's predicted E[s^2], then the angular one at the linear posterior."""
        noise = self.noise
        noise.probabilities = (1 - NOISE_SWITCH) * noise.probabilities + NOISE_SWITCH / (
            noise.levels.size
        )
        if not noise.adaptive or lin.rows == 0:
            return noise.variance_multipliers()
        hwh, g = lin.information, lin.gradient
        base = propagated + self.q_layout
        hwhu = hwh @ self.u_both
        solved = np.linalg.solve(_inv(base) + hwh, np.concatenate([g[:, None], hwhu], 1))
        y = self.u_both.T @ (g - hwh @ solved[:, 0])
        m = self.u_both.T @ (hwhu - hwh @ solved[:, 1:])
        bases = np.array([self.spec.accel_noise_m_s2**2, self.spec.angular_accel_noise_rad_s2**2])
        levels = noise.levels.size
        for channel in range(2):
            c = np.repeat((bases * noise.variance_multipliers())[None], levels, axis=0)
            c[:, channel] = bases[channel] * noise.levels**2  # (L, 2)
            root = np.sqrt(np.repeat(c, 3, axis=1))  # (L, 6)
            k = np.eye(6) + root[:, :, None] * m * root[:, None, :]
            _, logdet = np.linalg.slogdet(k)
            ry = root * y
            quad = np.einsum("li,li->l", ry, np.linalg.solve(k, ry[..., None])[..., 0])
            log_post = np.log(noise.probabilities[channel]) + 0.5 * (quad - logdet)
            post = np.exp(log_post - log_post.max())
            noise.probabilities[channel] = post / post.sum()
        return noise.variance_multipliers()

    def nis_of(
        self, info: FloatArray, lin: Linearisation
    ) -> tuple[float, int]:
        """nu^T S^-1 nu = nu^T W nu - g^T A^-1 g (Woodbury; info = Pbar^-1, g = H^T W nu), and
        the measured coordinates."""
        if lin.rows == 0:
            return 0.0, 0
        g = lin.gradient
        nis = float(lin.weighted_square - g @ np.linalg.solve(info + lin.information, g))
        return nis, lin.rows

    def update(
        self, frame: int, x_pred: FloatArray, r_pred: FloatArray, p_pred: FloatArray,
        info: FloatArray, first: Linearisation,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The iterated update (module docstring) from the prediction's linearisation;
        info = Pbar^-1."""
        if first.rows == 0:
            return x_pred, r_pred, p_pred
        delta = np.zeros(self.n)
        lin = first
        a = info
        for _ in range(UPDATE_ITERATIONS):
            a = info + lin.information
            rhs = lin.gradient + lin.information @ delta
            new = np.asarray(np.linalg.solve(a, rhs), dtype=float)
            moved = np.abs(new - delta)
            delta = new
            if max(moved[:6].max(), moved[POSE_ERROR_DIM:].max(initial=0.0)) < UPDATE_TOLERANCE:
                break
            x_i, r_i = self.inject(x_pred, r_pred, delta)
            lin = self.linearise(frame, x_i, r_i)
        x, rotation = self.inject(x_pred, r_pred, delta)
        p = _inv(a)
        self.layout_samples += lin.measured
        return x, rotation, 0.5 * (p + p.T)

    def initialise_markers(
        self, frame: int, x: FloatArray, rotation: FloatArray, p: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Offsets of markers first triangulated at ``frame`` (module docstring)."""
        waiting = np.flatnonzero(~self.active)
        if waiting.size == 0:
            return x, p
        points, cov = self.triangulated(frame)
        for i in waiting:
            if not (np.isfinite(points[i]).all() and np.isfinite(cov[i]).all()):
                continue
            d = points[i] - x[P_]
            rows = slice(POSE_ERROR_DIM + 3 * i, POSE_ERROR_DIM + 3 * i + 3)
            x = x.copy()
            x[rows] = rotation.T @ d
            j = np.zeros((3, self.n))  # d b / d delta through the pose
            j[:, P_] = -rotation.T
            j[:, TH_] = rotation.T @ skew(d)
            p = p.copy()
            p[rows, :] = 0.0
            p[:, rows] = 0.0
            cross = j @ p
            p[rows, :] = cross
            p[:, rows] = cross.T
            p[rows, rows] = j @ p @ j.T + rotation.T @ cov[i] @ rotation
            self.active[i] = True
        return x, 0.5 * (p + p.T)

    def reinitialise(
        self, frame: int, x: FloatArray, rotation: FloatArray, p: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        """The pose refitted to the frame's triangulated markers (``fit_pose_3d`` of the
        current offsets), velocities kept with the prior spreads, the noise levels afresh;
        None unless >= 3 active markers are triangulated and the prediction misses them."""
        points, _ = self.triangulated(frame)
        ok = self.active & np.isfinite(points).all(axis=1)
        if ok.sum() < 3:
            return None
        offsets = self.offsets(x)
        centre, fitted, residual_m = fit_pose_3d(offsets[ok], points[ok])
        predicted = self.marker_positions(x, rotation)[ok]
        miss_m = float(np.sqrt(np.mean(np.sum((predicted - points[ok]) ** 2, axis=1))))
        spec = self.spec
        if miss_m <= REINIT_MISS_FACTOR * max(residual_m, spec.prior_std_m):
            self.on_target_frame = frame  # inconsistent, but on its markers: no restart
            return None
        x = x.copy()
        x[P_] = centre
        radius = float(np.sqrt(np.mean(np.sum(offsets[ok] ** 2, axis=1)))) or 1.0
        std = max(residual_m, spec.prior_std_m)
        b = slice(POSE_ERROR_DIM, self.n)
        fresh = np.zeros_like(p)
        fresh[b, b] = p[b, b]
        fresh[P_, P_] = std**2 * np.eye(3)
        fresh[TH_, TH_] = (std / radius) ** 2 * np.eye(3)
        fresh[V_, V_] = spec.prior_velocity_std_m_s**2 * np.eye(3)
        fresh[W_, W_] = (spec.prior_angular_velocity_std_rad_s * PRIOR_SPREAD_HIGH) ** 2 * np.eye(3)
        self.noise.reset()
        self.lost_frames = 0
        self.reinitialised_frames.append(frame)
        return x, fitted, fresh

    def run(self, on_frame: FrameCallback | None = None) -> ErrorStateTrack:
        """The forward pass over every frame: NIS, noise scales, ``track`` (every frame when
        recording, else frame 0's slot only), ``last`` (the final state); ``on_frame(k, x, R,
        P)`` after each frame."""
        track = self.track
        store = self.record
        x, rotation, p = self.prior()
        for k in range(self.frames):
            if k > 0:
                x_pred, r_pred, step, spin = self.transition(x, rotation)
                propagated = self.propagate(p, step, spin)
                lin = self.linearise(k, x_pred, r_pred)
                multipliers = self.tune_noise(propagated, lin)
                p_pred = propagated + self.process(multipliers)
                p_pred = 0.5 * (p_pred + p_pred.T)
                self.noise_scales[k] = np.sqrt(multipliers)
                if store:
                    track.x_pred[k], track.rotation_pred[k], track.p_pred[k] = (
                        x_pred, r_pred, p_pred,
                    )
                    track.f[k] = self.transition_matrix(step, spin)
                info = _inv(p_pred)
                self.nis[k], self.dof[k] = self.nis_of(info, lin)
                inconsistent = self.dof[k] > 0 and self.nis[k] > _nis_threshold(int(self.dof[k]))
                self.lost_frames = self.lost_frames + 1 if inconsistent else 0
                if self.reinitialise_when_lost and self.lost_frames >= LOST_AFTER_FRAMES:
                    lost_run = self.lost_frames
                    restarted = self.reinitialise(k, x_pred, r_pred, p_pred)
                    if restarted is not None:
                        x_pred, r_pred, p_pred = restarted
                        # the run that led here: the inconsistent frames since the last one
                        # whose prediction still met its triangulated markers
                        first_lost = max(1, k - lost_run + 1, self.on_target_frame + 1)
                        if store:  # the smoother stops at the lost run and the restart
                            track.restart[k] = True
                            track.cut[first_lost : k + 1] = True
                        lin = self.linearise(k, x_pred, r_pred)
                        info = _inv(p_pred)
                x, rotation, p = self.update(k, x_pred, r_pred, p_pred, info, lin)
                x, p = self.initialise_markers(k, x, rotation, p)
            else:
                if not self.learned:  # the prior's layout: frame 0's centroids update it
                    lin = self.linearise(0, x, rotation)
                    info = _inv(p)
                    self.nis[0], self.dof[0] = self.nis_of(info, lin)
                    x, rotation, p = self.update(0, x, rotation, p, info, lin)
                else:  # frame 0's centroids are in the triangulated offsets
                    self.layout_samples += self.initialised_at_zero
            if store or k == 0:
                track.x[k], track.rotation[k], track.p[k] = x, rotation, p
            if on_frame is not None:
                on_frame(k, x, rotation, p)
        self.last = x, rotation, p
        return track

    # --- outputs ----------------------------------------------------------------------------

    def markers_of(
        self, x: FloatArray, rotation: FloatArray, p: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Marker means ``(M, 3)`` and covariances ``(M, 3, 3)`` of one state."""
        return self.marker_positions(x, rotation), self.marker_covariances(x, rotation, p)

    def smooth(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """RTS on the error state (module docstring): smoothed x ``(T, n)``, R ``(T, 3, 3)``,
        P ``(T, n, n)``."""
        t = self.track
        xs, rs, ps = t.x.copy(), t.rotation.copy(), t.p.copy()
        for k in range(self.frames - 2, -1, -1):
            if t.cut[k + 1]:
                continue  # a restart or its lost run at k + 1: frame k keeps its own pass
            p_pred = t.p_pred[k + 1]
            gain = np.linalg.solve(p_pred, t.f[k + 1] @ t.p[k]).T  # P F^T Pbar^-1
            diff = xs[k + 1] - t.x_pred[k + 1]
            diff[TH_] = so3_log(rs[k + 1] @ t.rotation_pred[k + 1].T)
            xs[k], rs[k] = self.inject(t.x[k], t.rotation[k], gain @ diff)
            pk = t.p[k] + gain @ (ps[k + 1] - p_pred) @ gain.T
            ps[k] = 0.5 * (pk + pk.T)
        return xs, rs, ps

    def positions(
        self, x: FloatArray, rotation: FloatArray, p: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Marker means ``(T, M, 3)`` and covariances ``(T, M, 3, 3)`` of a pass."""
        means = np.empty((self.frames, self.m, 3))
        covs = np.empty((self.frames, self.m, 3, 3))
        for k in range(self.frames):
            means[k], covs[k] = self.markers_of(x[k], rotation[k], p[k])
        return means, covs

    def consistency(self) -> ConsistencyTrace:
        return ConsistencyTrace.from_nis(self.nis, self.dof, self.reinitialised_frames)

    def shape_std_mm(self, x: FloatArray, p: FloatArray) -> FloatArray:
        """Per marker sqrt(trace) of its offset's covariance with the body frame's six gauge
        freedoms projected out ``(M,)``: P_s = Pi P_bb Pi^T, Pi = I - G (G^T G)^-1 G^T, G the
        offsets' change under a translation t and a rotation phi of the body frame (db_m = t
        - [b_m]_x phi). The frame is where frame 0's triangulations put it, so the raw offset
        std carries that frame's error (about 0.6 mm on lab-8-cams-occluded) although the
        shape is known ten times better; P_s is the covariance of the offsets after a
        least-squares alignment onto the true layout (linearised Procrustes)."""
        b = self.offsets(x)
        gauge = np.zeros((self.m, 3, 6))
        gauge[:, :, :3] = np.eye(3)
        gauge[:, :, 3:] = -skew(b)
        g = gauge.reshape(3 * self.m, 6)
        projector = np.eye(3 * self.m) - g @ np.linalg.solve(g.T @ g, g.T)
        block = p[POSE_ERROR_DIM:, POSE_ERROR_DIM:]
        shape = (projector @ block @ projector.T).reshape(self.m, 3, self.m, 3)
        variance = np.einsum("mimi->m", shape)
        return np.asarray(1000 * np.sqrt(np.maximum(variance, 0.0)), dtype=float)

    def summary(self, x: FloatArray, p: FloatArray) -> dict[str, object]:
        """``summary.rigid`` in the planar filter's shape, from the last (filtered or smoothed)
        frame's offsets: per marker offset_m (3), std_mm (``shape_std_mm``: None for a fixed
        layout), the frames whose centroids updated it."""
        spec = self.spec
        levels: dict[str, object] = {"rigid_noise": spec.rigid_noise}
        for j, (name, base) in enumerate(
            [("accel_noise_m_s2", spec.accel_noise_m_s2),
             ("angular_accel_noise_rad_s2", spec.angular_accel_noise_rad_s2)]
        ):
            used = base * self.noise_scales[1:, j] if self.frames > 1 else np.array([base])
            levels[name] = {"median": float(np.median(used)), "max": float(used.max())}
        rows: list[dict[str, object]] = []
        offsets = self.offsets(x)
        std_mm = self.shape_std_mm(x, p)
        for i, marker in enumerate(self.markers):
            rows.append({
                "marker": int(marker) + 1,
                "offset_m": [float(v) for v in offsets[i]],
                "std_mm": float(std_mm[i]) if self.learned else None,
                "samples": int(self.layout_samples[i]),
            })
        return {
            **levels,
            "rigid_layout": "learned" if self.learned else "fixed",
            "layout": rows,
            "reinitialised_frames": list(self.reinitialised_frames),
            "note": self.rigidity_note(),
        }

    def rigidity_note(self) -> str | None:
        """A sentence when the body failed the consistency test in more than
        ``NOT_RIGID_FRACTION`` of its frames, else None."""
        inconsistent = int(self.consistency().inconsistent.sum())
        if inconsistent <= NOT_RIGID_FRACTION * self.frames:
            return None
        restarts = len(self.reinitialised_frames)
        return (
            f"the body failed the consistency test in {inconsistent} of {self.frames} frames "
            f"(re-initialised in {restarts}): its markers do not move as one rigid body under "
            "this motion model (markers on several segments, or skin motion?); "
            "filter.rigid_markers takes one rigid subset, the other markers tracked one by one"
        )


def _inv(a: FloatArray) -> FloatArray:
    """a^-1 (numpy's LAPACK: on small matrices far cheaper than scipy's cho_solve here)."""
    return np.asarray(np.linalg.inv(a), dtype=float)


def _nis_threshold(dof: int) -> float:
    from engine.consistency import nis_threshold

    return nis_threshold(dof)


def check_rigid3d(problem: TrackingProblem, spec: FilterSpec) -> NDArray[np.intp]:
    """The body's marker indices; SpecError for a body of fewer than 2 markers."""
    if problem.shape[1] < 2:
        raise SpecError("filter.method", "the rigid filter needs a body of at least 2 markers")
    return rigid_marker_indices(spec, problem.shape[1])


@dataclass(frozen=True)
class Rigid3DRun:
    """A finished 3D rigid pass: the filter's output (``RigidOutput``), the body filter (for
    the smoother) and the free markers' filtered states (None without free markers)."""

    output: RigidOutput
    body: RigidBody3D
    free: NDArray[np.intp]


def resolve_layout_3d(spec: FilterSpec) -> FilterSpec:
    """'auto' -> 'fixed' here (``engine.filters.rigid.resolve_layout`` decided before: a
    spec still at 'auto' came from a caller that knows the prior's layout)."""
    if spec.rigid_layout == "auto":
        return spec.model_copy(update={"rigid_layout": "fixed"})
    return spec


def rigid3d_pass(
    problem: TrackingProblem,
    spec: FilterSpec,
    rng: np.random.Generator,
    hooks: FilterHooks,
    record: bool = True,
) -> Rigid3DRun:
    """Run the body filter and (markers outside ``rigid_markers``, first) the per-marker
    iterated EKF under the spec's motion model; every frame's Gaussian posterior goes to the
    hooks as the body filter finishes it (progress, stop requests). ``record``: keep every
    frame's states for ``smooth_pass`` (T (12 + 3 M)^2 floats, three times)."""
    spec = resolve_layout_3d(spec)
    body_idx = check_rigid3d(problem, spec)
    frames, markers, _ = problem.shape
    free = np.setdiff1d(np.arange(markers), body_idx)
    estimates = np.empty((frames, markers, 3))
    covariances = np.empty((frames, markers, 3, 3))
    degenerate = np.zeros((frames, markers), dtype=bool)
    if free.size:
        free_est, free_cov, free_bad = free_marker_pass(problem, spec, free)
        estimates[:, free], covariances[:, free], degenerate[:, free] = free_est, free_cov, free_bad
    body = RigidBody3D(problem, spec, body_idx, record=record)
    recorder = GaussianTrack(problem, spec, rng, hooks)

    def on_frame(k: int, x: FloatArray, rotation: FloatArray, p: FloatArray) -> None:
        estimates[k, body_idx], covariances[k, body_idx] = body.markers_of(x, rotation, p)
        recorder.record(k, estimates[k], covariances[k], degenerate[k])

    body.run(on_frame)
    assert body.last is not None
    x_last, _, p_last = body.last
    output = RigidOutput(
        **vars(recorder.output()), consistency=body.consistency(),
        rigid=body.summary(x_last, p_last),
    )
    return Rigid3DRun(output, body, free)


def free_marker_pass(
    problem: TrackingProblem, spec: FilterSpec, free: NDArray[np.intp]
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """The markers outside the body: per-marker iterated EKF (``engine.filters.extended``)
    under the spec's motion model, filtered means, covariances and degenerate flags."""
    model = motion_model_of(spec, problem.frame_period_s, 3)
    f, q = np.asarray(model.transition(), float), np.asarray(model.process_covariance(), float)
    x, p = gaussian_prior(np.asarray(model.prior_covariance(spec.prior_std_m), float),
                          problem.prior_mean_m[free])
    frames = problem.shape[0]
    est, cov = np.empty((frames, free.size, 3)), np.empty((frames, free.size, 3, 3))
    bad = np.zeros((frames, free.size), dtype=bool)
    for k in range(frames):
        if k > 0:
            x, p = gaussian_predict(x, p, f, q)
        x, p, bad[k] = iterated_update(
            x, p, problem.measured[k, free], problem.sensor, spec.iekf_iterations,
            spec.iekf_tolerance_m,
        )
        est[k], cov[k] = x[:, :3], p[:, :3, :3]
    return est, cov, bad


def rigid3d_filter(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> FilterOutput:
    """The 3D rigid filter (module docstring): a ``RigidOutput`` with the consistency trace
    and ``summary.rigid``."""
    return rigid3d_pass(problem, spec, rng, hooks, record=False).output


def smooth_pass(result: Rigid3DRun) -> tuple[FloatArray, FloatArray, dict[str, object]]:
    """RTS of a finished pass (module docstring): smoothed means ``(T, M, 3)``, covariances
    ``(T, M, 3, 3)`` and the smoother's info: the layout, the frames it left filtered
    (``kept_filtered_frames``: a restart's lost run, ``ErrorStateTrack.cut``) and a ``note``
    when those are most frames or the body is not rigid (``rigidity_note``), else None.
    Markers outside the body keep their filtered estimates.

    The layout is the smoothed state's at the last frame, where every triangulated offset is
    defined (at frame 0 a marker first seen later is still its placeholder, 0 +- 1 m). With
    static offsets (``layout_jitter_m`` 0) the smoothed offsets are the same at every frame
    from the marker's first triangulation on, and equal the last filtered ones: F is the
    identity on the offsets with no process noise there, so Pbar_{k+1}[b, :] = P_k[b, :] F^T,
    the offset rows of the gain G_k = P_k F^T Pbar_{k+1}^-1 are [0 .. I .. 0], and b^s_k =
    b_k + (b^s_{k+1} - bbar_{k+1}) = b^s_{k+1} (bbar_{k+1} = b_k), P^s_k[b, b] =
    P^s_{k+1}[b, b]; the RTS starts from the filtered last frame."""
    body = result.body
    if not body.record:
        raise ValueError("the pass did not record its states (rigid3d_pass(record=True))")
    xs, rs, ps = body.smooth()
    means, covs = body.positions(xs, rs, ps)
    estimates = np.array(result.output.estimates_m)
    covariances = np.array(result.output.covariances_m2)
    estimates[:, body.markers], covariances[:, body.markers] = means, covs
    kept = [int(k) - 1 for k in np.flatnonzero(body.track.cut)]
    notes = []
    if len(kept) > NOT_RIGID_FRACTION * body.frames:
        notes.append(f"the smoother left {len(kept)} of {body.frames} frames filtered (the lost "
                     "runs before re-initialisations)")
    rigidity = body.rigidity_note()
    if rigidity is not None:
        notes.append(f"{rigidity}; the smoother assumes that model: its estimates are no "
                     "better founded than the filter's")
    info: dict[str, object] = {
        "smoother": "rts",
        "memory_bytes": int(body.track.p.nbytes * 3),
        "layout": body.summary(xs[-1], ps[-1])["layout"],
        "kept_filtered_frames": kept,
        "note": "; ".join(notes) if notes else None,
    }
    return estimates, covariances, info


def rigid3d_smooth(
    problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator, hooks: FilterHooks
) -> tuple[FilterOutput, FloatArray, FloatArray, dict[str, object]]:
    """Filter, then RTS: (filtered output, smoothed means ``(T, M, 3)``, covariances
    ``(T, M, 3, 3)``, smoother info); ``rigid3d_pass`` then ``smooth_pass``."""
    result = rigid3d_pass(problem, spec, rng, hooks)
    estimates, covariances, info = smooth_pass(result)
    return result.output, estimates, covariances, info
