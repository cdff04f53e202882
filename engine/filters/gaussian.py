"""Shared machinery of the Gaussian (Kalman-family) filters on the MOCAP tracking problem.

One filter per marker, all M markers advanced together as stacked arrays: means ``(M, D)``,
covariances ``(M, D, D)``; the first two state components are the position in metres.

Motion, linear-Gaussian::

    x_k = F x_{k-1} + q_k,  q_k ~ N(0, Q)      =>   x̄ = F x,  P̄ = F P Fᵀ + Q.

F, Q and the prior covariance P0 are the spec's motion model's (``engine.motion_models``, the one
source of them: ``transition()``, ``process_covariance()``, ``prior_covariance(prior_std_m)``).
Frame 0 is not predicted: the prior N((prior_mean_m, 0...), P0) is updated with frame 0's
measurements, exactly as the particle filters do.

Measurement: the problem's sensor (``TrackingProblem.sensor``, an ``engine.sensors`` record; in
the planar scene the bearing camera h_c(x) = atan2(y - y_c, x - x_c) + v_c, v_c ~ N(0, sigma_c²),
residuals wrapped to (-pi, pi]) gives h, its Jacobian and the residual; the first P = D_scene
state components are the position it measures. A camera's measurement components are stacked
as rows (one row per bearing). The cameras that see a marker are updated *together* (one
stacked update with the observed rows only). To keep markers vectorised when they are seen by
different cameras, an unobserved camera's row is masked: its innovation and Jacobian /
sigma-point residuals are 0 and its innovation variance is 1, which makes S block-diagonal and
its gain column exactly 0, so the result equals the update with the observed rows alone.

Posterior samples for observers: ``gaussian_samples`` fixed standard-normal draws eps
``(S, M, P)`` (drawn once from the filter's Generator) are mapped to x + L eps with L the
Cholesky factor of the position covariance, all with weight 1/S; the reported ESS is S.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar, cast

import numpy as np

from engine.filters.base import FilterHooks, FilterOutput, TrackingProblem
from engine.geometry import BoolArray, FloatArray
from engine.motion_models import motion_model_of
from engine.sensors import CAMERA_CLEARANCE_M as CAMERA_CLEARANCE_M  # re-exported
from engine.sensors import Sensor
from engine.sensors.base import PositionFixes
from engine.spec import FilterSpec

RowArray = TypeVar("RowArray", FloatArray, BoolArray)

SINGULAR_RCOND = 1e-12
"""An innovation covariance whose correlation matrix has an eigenvalue below this is singular."""


def gaussian_prior(
    prior_covariance: FloatArray, mean_m: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Stacked prior: means ``(M, D)`` (position from ``mean_m`` ``(M, P)``, other components
    0) and covariances ``(M, D, D)`` = P0 ``(D, D)`` (the motion model's
    ``prior_covariance(prior_std_m)``)."""
    markers, d = mean_m.shape[0], prior_covariance.shape[0]
    x = np.zeros((markers, d))
    x[:, : mean_m.shape[1]] = mean_m
    P = np.broadcast_to(prior_covariance, (markers, d, d)).copy()
    return x, P


def gaussian_predict(
    x: FloatArray, P: FloatArray, F: FloatArray, Q: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """x̄ = F x, P̄ = F P Fᵀ + Q for stacked ``(M, D)``, ``(M, D, D)``."""
    return x @ F.T, F @ P @ F.T + Q


def symmetrise(P: FloatArray) -> FloatArray:
    """(P + Pᵀ) / 2 over the last two axes."""
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def is_positive_definite(P: FloatArray) -> BoolArray:
    """Whether each stacked symmetric matrix ``(..., D, D)`` is finite and positive definite."""
    finite = np.asarray(np.isfinite(P).all(axis=(-2, -1)))
    safe = np.where(finite[..., None, None], symmetrise(P), np.eye(P.shape[-1]))
    return np.asarray(finite & (np.linalg.eigvalsh(safe)[..., 0] > 0.0))


def safe_cholesky(P: FloatArray) -> tuple[FloatArray, BoolArray]:
    """Lower Cholesky factors L (L Lᵀ = P) of stacked finite symmetric matrices, and which had
    to be repaired: a matrix that is not positive definite is replaced by its eigen-decomposition
    with eigenvalues raised to a floor (eps x the largest, at least the smallest normal float)."""
    P = symmetrise(P)
    try:
        L = np.asarray(np.linalg.cholesky(P), dtype=float)
        if np.isfinite(L).all():
            return L, np.zeros(P.shape[:-2], dtype=bool)
    except np.linalg.LinAlgError:
        pass
    values, vectors = np.linalg.eigh(P)
    floor = np.maximum(np.finfo(float).eps * np.abs(values).max(axis=-1), np.finfo(float).tiny)
    repaired = np.asarray(values[..., 0] <= floor)
    values = np.maximum(values, floor[..., None])
    fixed = np.einsum("...ij,...j,...kj->...ik", vectors, values, vectors)
    L = np.asarray(np.linalg.cholesky(symmetrise(np.where(repaired[..., None, None], fixed, P))),
                   dtype=float)
    return L, repaired


def kalman_gain(cross: FloatArray, S: FloatArray) -> tuple[FloatArray, BoolArray]:
    """K = Pxz S⁻¹ for stacked cross-covariances ``(M, D, C)`` and innovation covariances
    ``(M, C, C)``, and which S are singular (non-finite, or an eigenvalue of the correlation
    matrix diag(S)^-1/2 S diag(S)^-1/2 below ``SINGULAR_RCOND``): their gain is 0."""
    c = S.shape[-1]
    diag = np.diagonal(S, axis1=-2, axis2=-1)
    finite = np.isfinite(S).all(axis=(-2, -1)) & np.isfinite(cross).all(axis=(-2, -1))
    ok = np.asarray(finite & (diag > 0.0).all(axis=-1))
    scale = 1.0 / np.sqrt(np.where(ok[..., None], diag, 1.0))
    corr = np.where(ok[..., None, None], S * scale[..., :, None] * scale[..., None, :], np.eye(c))
    ok &= np.linalg.eigvalsh(symmetrise(corr))[..., 0] > SINGULAR_RCOND
    S_safe = np.where(ok[..., None, None], S, np.eye(c))
    cross_safe = np.where(ok[..., None, None], cross, 0.0)
    K = np.swapaxes(np.linalg.solve(S_safe, np.swapaxes(cross_safe, -1, -2)), -1, -2)
    return K, ~ok


def accept_update(
    x_pred: FloatArray, P_pred: FloatArray, x_new: FloatArray, P_new: FloatArray
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Keep each marker's updated (x, P) when finite and positive definite; otherwise fall back
    on its prediction. Returns (x, P, fell_back ``(M,)``)."""
    P_new = symmetrise(P_new)
    good = np.isfinite(x_new).all(axis=-1) & is_positive_definite(P_new)
    x = np.where(good[:, None], x_new, x_pred)
    P = np.where(good[:, None, None], P_new, P_pred)
    return x, P, ~good


def observed_cameras(z: FloatArray) -> BoolArray:
    """Which cameras measured each marker: ``(M, C)`` from one frame's measurements
    ``(M, C, *Z)`` (NaN = not seen)."""
    return np.asarray(~np.isnan(z.reshape(*z.shape[:2], -1)).any(axis=-1))


def measurement_rows(sensor: Sensor, per_camera: RowArray) -> RowArray:
    """A per-camera array ``(..., C)`` repeated for each of a measurement's components, so that
    it lines up with the stacked rows ``(..., C * prod(Z))`` (unchanged for scalar bearings)."""
    size = 1  # prod(Z), without np.prod's array round trip (this runs per frame and marker set)
    for extent in sensor.measurement_shape:
        size *= extent
    return per_camera if size == 1 else cast(RowArray, np.repeat(per_camera, size, axis=-1))


def masked_noise(noise_std: FloatArray, used: BoolArray) -> FloatArray:
    """Diagonal measurement covariance ``(M, R, R)`` of the stacked rows: sigma² where the row's
    camera is used, 1 where masked (its row of H / of the residuals is 0, so the 1 only keeps S
    invertible). noise_std and used are per row (``measurement_rows``)."""
    variance = np.where(used, noise_std**2, 1.0)
    return variance[..., :, None] * np.eye(used.shape[-1])


class GaussianTrack:
    """Records a Gaussian filter's per-frame posteriors and hands samples of them to observers."""

    def __init__(
        self, problem: TrackingProblem, spec: FilterSpec, rng: np.random.Generator,
        hooks: FilterHooks,
    ) -> None:
        frames, markers, _ = problem.shape
        p = self.dimension = problem.dimension
        self.hooks = hooks
        self.samples = spec.gaussian_samples
        self.estimates = np.empty((frames, markers, p))
        self.covariances = np.empty((frames, markers, p, p))
        self.degenerate = np.zeros((frames, markers), dtype=bool)
        self._eps = rng.standard_normal((self.samples, markers, p)) if hooks.observers else None
        self._weights = np.full((self.samples, markers), 1.0 / self.samples)

    def record(self, k: int, x: FloatArray, P: FloatArray, degenerate: BoolArray) -> None:
        """Store frame k's posterior (position part of x ``(M, D)``, P ``(M, D, D)``), observe it,
        and report the frame done."""
        p = self.dimension
        self.estimates[k] = x[:, :p]
        self.covariances[k] = P[:, :p, :p]
        self.degenerate[k] |= degenerate
        if self._eps is not None:  # P is positive definite here (accept_update checked it)
            L, _ = safe_cholesky(P[:, :p, :p])  # lower: x + L eps, written out row by row
            positions = np.empty_like(self._eps)
            for i in range(p):
                row = x[:, i] + L[:, i, 0] * self._eps[..., 0]
                for j in range(1, i + 1):
                    row += L[:, i, j] * self._eps[..., j]
                positions[..., i] = row
            self.hooks.observe(k, positions, self._weights)
        self.hooks.frame_done(k, self.estimates.shape[0])

    def output(self) -> FilterOutput:
        """The FilterOutput: ESS = gaussian_samples, never resampled."""
        shape = self.degenerate.shape
        return FilterOutput(
            estimates_m=self.estimates,
            covariances_m2=self.covariances,
            ess=np.full(shape, float(self.samples)),
            resampled=np.zeros(shape, dtype=bool),
            degenerate=self.degenerate,
        )


GaussianUpdate = Callable[[int, FloatArray, FloatArray], tuple[FloatArray, FloatArray, BoolArray]]
"""``update(k, x̄ (M, D), P̄ (M, D, D)) -> (x, P, degenerate (M,))`` with frame k's data."""

UpdateBuilder = Callable[[TrackingProblem, FilterSpec], GaussianUpdate]
"""How a Kalman-family method builds its per-frame update for a problem (the filter modules'
``kf_update``, ``ekf_update``, ``iekf_update``, ``ukf_update``): what its filter runs and what
the RTS smoother re-runs."""


def run_gaussian_filter(
    problem: TrackingProblem,
    spec: FilterSpec,
    rng: np.random.Generator,
    hooks: FilterHooks,
    update: GaussianUpdate,
) -> FilterOutput:
    """The frame loop shared by the Kalman family: predict (not at frame 0), restart a lost
    marker (``restart_lost``), update, record."""
    model = motion_model_of(spec, problem.frame_period_s, problem.dimension)
    F = np.asarray(model.transition(), dtype=float)
    Q = np.asarray(model.process_covariance(), dtype=float)
    P0 = np.asarray(model.prior_covariance(spec.prior_std_m), dtype=float)
    track = GaussianTrack(problem, spec, rng, hooks)
    x, P = gaussian_prior(P0, problem.prior_mean_m)
    fixes: PositionFixes | None = None
    for k in range(problem.shape[0]):
        if k > 0:
            x, P = gaussian_predict(x, P, F, Q)
        lost = lost_markers(problem.sensor, problem.measured[k], x[:, : problem.dimension])
        if lost.any():
            if fixes is None:
                fixes = problem.sensor.position_fixes(problem.measured)
            x, P, lost = restart_lost(x, P, lost & fixes.valid[k], fixes.points_m[k], P0)
        x, P, degenerate = update(k, x, P)
        track.record(k, x, P, degenerate | lost)
    return track.output()


def lost_markers(sensor: Sensor, z: FloatArray, positions_m: FloatArray) -> BoolArray:
    """``(M,)``: markers measured this frame (``z`` ``(M, C, *Z)``) whose every measuring
    camera is singular at the predicted position (``sensor.singular``: on a bearing camera,
    behind a pinhole one): no update can reach them, and a prediction behind the cameras is
    never corrected again (a constant-velocity filter drifts off after a long single-camera
    stretch). Never the case in the planar presets (a marker on a camera)."""
    observed = observed_cameras(z)
    singular = sensor.singular(positions_m) & observed
    return np.asarray(observed.any(axis=-1) & (singular == observed).all(axis=-1))


def restart_lost(
    x: FloatArray, P: FloatArray, restart: BoolArray, points_m: FloatArray, P0: FloatArray
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Re-initialise the ``restart`` markers ``(M,)`` at this frame's position fixes
    ``(M, P)`` with the prior covariance P0 (other state components 0), as at frame 0; they
    are then updated with the frame's measurements and flagged degenerate."""
    if not restart.any():
        return x, P, restart
    x, P = x.copy(), P.copy()
    x[restart] = 0.0
    x[restart, : points_m.shape[-1]] = points_m[restart]
    P[restart] = P0
    return x, P, restart


def sensor_update_inputs(
    sensor: Sensor, z: FloatArray, positions_m: FloatArray
) -> tuple[BoolArray, BoolArray]:
    """For one frame's measurements ``(M, C, *Z)`` linearised at positions ``(M, P)``: which
    cameras are used (observed and linearisable there) and which were observed but singular
    (``sensor.singular``: the update leaves them out and flags the marker), each ``(M, C)``."""
    observed = observed_cameras(z)
    close = sensor.singular(positions_m) & observed
    return observed & ~close, close


def sensor_jacobian(
    sensor: Sensor, positions_m: FloatArray, used: BoolArray, state_dim: int
) -> FloatArray:
    """H ``(M, R, D)`` of the stacked rows (R = C prod(Z)): the sensor's Jacobian in the
    position components (the first P of the state), 0 beyond them and in unused rows."""
    markers, p = positions_m.shape
    J = sensor.jacobian(positions_m).reshape(markers, -1, p)
    rows = measurement_rows(sensor, used)
    H = np.zeros((*J.shape[:2], state_dim))
    H[..., :p] = np.where(rows[..., None], J, 0.0)
    return H


def masked_residual(
    sensor: Sensor, z: FloatArray, predicted: FloatArray, used: BoolArray
) -> FloatArray:
    """The stacked rows ``(M, R)`` of ``sensor.residual(z, h)`` where the camera is used, 0
    elsewhere."""
    markers = z.shape[0]
    rows = measurement_rows(sensor, used)
    z_rows, h_rows = z.reshape(markers, -1), predicted.reshape(markers, -1)
    return np.where(rows, sensor.residual(np.where(rows, z_rows, 0.0), h_rows), 0.0)


def joseph(P_pred: FloatArray, K: FloatArray, H: FloatArray, R: FloatArray) -> FloatArray:
    """Joseph-form posterior covariance (I - K H) P̄ (I - K H)ᵀ + K R Kᵀ, stacked."""
    I_KH = np.eye(P_pred.shape[-1]) - K @ H
    return I_KH @ P_pred @ np.swapaxes(I_KH, -1, -2) + K @ R @ np.swapaxes(K, -1, -2)
