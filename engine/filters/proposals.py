"""Proposals that see the measurement: the linearised optimal proposal (Doucet, Godsill &
Andrieu 2000, "On sequential Monte Carlo sampling methods for Bayesian filtering", sec. II.D.2,
local linearisation of the optimal importance function).

The bootstrap proposal draws x_k from the prior p(x_k | x_{k-1}) and weights by p(z_k | x_k).
When the likelihood is much narrower than the prior (a 0.3 px centroid pins a marker to about a
millimetre while it moves about 13 mm per frame) almost no particle lands where the likelihood
is and the effective sample size collapses. The optimal proposal
p(x_k | x_{k-1}, z_k) ∝ p(z_k | x_k) p(x_k | x_{k-1}), with the weight increment
p(z_k | x_{k-1}) (the predictive likelihood), draws every particle where the measurement says;
for a linear-Gaussian measurement it is Gaussian and exact. Linearising the measurement
h(x) ≈ h(x̂) + H (x - x̂) (H = dh/dp the sensor's Jacobian at x̂) makes it Gaussian for any
sensor. Per particle i and marker m, with the predicted mean μ_i = F x_{k-1}^i, Q the motion
model's process covariance, p the position block (the first D state components) and
R = diag(sigma_c^2) over the measurement rows of the cameras that saw the marker:

    r_i = z ⊖ h(x̂) - H (μ_i^p - x̂)         (⊖: ``sensor.residual``; wrapped for angles)
    J = Q_pp^{-1} + H^T R^{-1} H,   b_i = H^T R^{-1} r_i,   Σ = J^{-1}
    p_i ~ N(μ_i^p + Σ b_i, Σ)
    log w_k^i = log w_{k-1}^i + log N(r_i; 0, S),   S = H Q_pp H^T + R

computed in D x D algebra only (Woodbury and the determinant lemma, J = L L^T):
r^T S^{-1} r = r^T R^{-1} r - |L^{-1} b|^2 and log det S = log det R + log det Q_pp + log det J;
the draw is p_i = μ_i^p + L^{-T} (L^{-1} b_i + ε), ε ~ N(0, I). The log-weight increment is
returned up to a constant per marker, as ``Sensor.log_likelihood`` is: without the
-1/2 log det(2π R) of the rows measured (the same for every particle of a marker).

The other state components (velocities) are drawn from the prior given the drawn position,
v ~ N(μ_v + Q_vp Q_pp^{-1} (p - μ_p), Q_vv - Q_vp Q_pp^{-1} Q_pv): the measurement sees the
position only, so that conditional is also the posterior's. Q may be singular (the piecewise-
constant white-acceleration model has rank D: the conditional is a point, no draw) as long as
its position block is not. No camera seeing the marker gives the prior and a zero increment.

Where h is linearised (``Linearization``):

- ``"particle"``: x̂ = μ_i^p, each particle's own predicted position (the paper's): one Jacobian
  and one projection per particle, marker and camera;
- ``"mean"``: x̂ = the marker's weighted mean predicted position: one Jacobian and projection per
  marker; the particles' residuals follow from the linearisation (r_i = r̄ - H δ_i). Exact for a
  linear sensor, and where the predicted cloud is small beside the distance to the cameras
  (millimetres at metres, the curvature of h over it is far below the noise).

Every draw comes from the Generator passed in, in bulk (one ``standard_normal`` draw per frame
for the positions, one for the velocities where their conditional is not a point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from engine.compiled import kernel
from engine.geometry import FloatArray
from engine.sensors import PinholeCamera, Sensor
from engine.sensors.pinhole_kernel import linearize_points, pack_cameras

Linearization = Literal["particle", "mean"]

MarkerTerms = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
                    FloatArray]
"""``_marker_terms``' (m̄, G, U, g, A, q̄, κ) of every marker."""

LINEARIZATION_ITERATIONS = 5
"""Most linearisations per frame of the ``"mean"`` linearisation point (Gauss-Newton)."""

ITERATION_TOLERANCE_M = 1e-6
"""The Gauss-Newton iteration of the linearisation point stops once no marker's point moves
more than this (a micrometre). A well-seen marker's update moves its prediction by about a
millimetre and the next step by far less than this: two linearisations. Measured on
lab-8-cams-occluded (constant velocity, 30 m/s^2, 500 particles, 6 filter seeds): worst-marker
RMSE 222 mm mean (22 mm on the frames two cameras or more see) at 1e-6 m, 392 (56) at 5e-3,
327 (54) with one linearisation; on lab-8-cams the same errors, about 15 % more time at 500
particles."""

DRAW_BLOCK = 256
"""Particles per block of ``_weighted_state_mean``: a block of every marker's states stays in
cache while each marker's sums run over it."""

POINT_TOLERANCE = 1e-12
"""A conditional covariance whose largest eigenvalue is below this fraction of the position
block's is a point: its components follow the position deterministically."""


@dataclass(frozen=True)
class GaussianStep:
    """x ~ N(μ, Q) factored position first, for the proposal: Q_pp^{-1} and log det Q_pp of the
    position block (D x D), the gain A = Q_vp Q_pp^{-1} and a square root L_c (L_c L_c^T =
    Q_vv - A Q_pv, ``None`` where it is a point) of the other components given the position."""

    dimension: int
    position_information: FloatArray
    log_det_position: float
    gain: FloatArray
    conditional_factor: FloatArray | None

    @classmethod
    def of(cls, covariance: FloatArray, dimension: int) -> GaussianStep:
        """The factors of the covariance ``(S, S)`` whose first ``dimension`` components are the
        position (its position block must be positive definite)."""
        d = dimension
        q = np.asarray(covariance, dtype=float)
        q_pp, q_vp, q_vv = q[:d, :d], q[d:, :d], q[d:, d:]
        chol = np.linalg.cholesky(q_pp)  # raises for a singular position block
        information = np.linalg.inv(q_pp)
        information = 0.5 * (information + information.T)
        log_det = float(2.0 * np.sum(np.log(np.diag(chol))))
        gain = np.asarray(np.linalg.solve(q_pp, q_vp.T).T) if q.shape[0] > d else np.zeros((0, d))
        factor: FloatArray | None = None
        if q.shape[0] > d:
            conditional = q_vv - gain @ q_vp.T
            conditional = 0.5 * (conditional + conditional.T)
            values, vectors = np.linalg.eigh(conditional)
            if values.max() > POINT_TOLERANCE * max(float(np.trace(q_pp)), 1e-300):
                factor = vectors * np.sqrt(np.clip(values, 0.0, None))
        return cls(d, information, log_det, gain, factor)


@dataclass(frozen=True)
class LinearizedProposal:
    """The linearised optimal proposal for one motion model (F, Q) and sensor (module
    docstring): ``first`` at frame 0 from the prior, ``propose`` from each particle's previous
    state."""

    sensor: Sensor
    transition: FloatArray
    process: GaussianStep
    linearization: Linearization = "mean"
    iterations: int = LINEARIZATION_ITERATIONS
    tolerance_m: float = ITERATION_TOLERANCE_M
    camera_table: FloatArray | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.camera_table is None:
            object.__setattr__(self, "camera_table", pinhole_table(self.sensor))

    @classmethod
    def of(
        cls,
        sensor: Sensor,
        transition: FloatArray,
        process_covariance: FloatArray,
        linearization: Linearization = "mean",
        iterations: int = LINEARIZATION_ITERATIONS,
        tolerance_m: float = ITERATION_TOLERANCE_M,
    ) -> LinearizedProposal:
        """The proposal for x_k = F x_{k-1} + q, q ~ N(0, Q), measured by ``sensor``
        (``iterations``, ``tolerance_m``: of the "mean" linearisation point)."""
        step = GaussianStep.of(process_covariance, sensor.dimension)
        return cls(sensor, np.asarray(transition, dtype=float), step, linearization,
                   iterations, tolerance_m)

    def propose(
        self,
        states: FloatArray,
        weights: FloatArray,
        measured: FloatArray,
        rng: np.random.Generator,
        out: FloatArray | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        """New states ``(N, M, S)`` from ``states`` ``(N, M, S)`` (normalised weights
        ``(N, M)``: where the ``"mean"`` linearisation is taken) and one frame's measurements
        ``(M, C, *Z)`` (NaN: not seen); and the log-weight increments ``(N, M)``. ``out``: an
        array of the states' shape, not ``states`` itself, to draw into (else a new one)."""
        return self.draw(states, self.transition, self.process, weights, measured, rng, out)

    def first(
        self,
        prior_mean: FloatArray,
        prior_covariance: FloatArray,
        particles: int,
        measured: FloatArray,
        rng: np.random.Generator,
    ) -> tuple[FloatArray, FloatArray]:
        """Frame 0: states ``(N, M, S)`` drawn from the prior N(prior_mean ``(M, S)``,
        prior_covariance ``(S, S)``) updated by the measurements (every increment is then the
        same per marker: uniform weights)."""
        mean = np.ascontiguousarray(np.broadcast_to(prior_mean, (particles, *prior_mean.shape)))
        step = GaussianStep.of(prior_covariance, self.sensor.dimension)
        uniform = np.full(mean.shape[:2], 1.0 / particles)
        return self.draw(mean, np.eye(mean.shape[-1]), step, uniform, measured, rng)

    def draw(
        self,
        states: FloatArray,
        transition: FloatArray,
        step: GaussianStep,
        weights: FloatArray,
        measured: FloatArray,
        rng: np.random.Generator,
        out: FloatArray | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        """States drawn around the predicted means F x ``(N, M, S)`` with covariance ``step``
        (into ``out`` if given), and the log predictive likelihoods ``(N, M)`` (module
        docstring)."""
        n, markers, s = states.shape
        d = step.dimension
        row_weights = measurement_weights(self.sensor, measured)  # (M, K)
        # the 3D random walk's "mean" draw takes its normals from rng itself (the same numbers
        # in the same order: one (N, M, 3) array less to write and read again)
        compiled_normals = (
            s == d == 3 and self.linearization == "mean" and isinstance(rng, np.random.Generator)
        )
        noise = np.zeros((0, 0, 0)) if compiled_normals else standard_normal(rng, (n, markers, d))
        extra = (
            standard_normal(rng, (n, markers, s - d))
            if step.conditional_factor is not None
            else np.zeros((0, 0, 0))
        )
        factor = np.zeros((0, 0)) if step.conditional_factor is None else step.conditional_factor
        if out is None or out.shape != states.shape or out is states:
            out = np.empty_like(states)
        increments = np.empty((n, markers))
        if self.linearization == "particle":
            predicted = np.ascontiguousarray(states @ transition.T)
            mean_p = np.ascontiguousarray(predicted[..., :d])
            jacobian, residual = linearize(self.sensor, mean_p, measured, self.camera_table)
            positions = np.empty((n, markers, d))
            _particle_update(
                jacobian, residual, row_weights, step.position_information, step.log_det_position,
                mean_p, noise, positions, increments,
            )
            _follow_position(predicted, positions, step.gain, factor, extra, out)
            return out, increments
        states = np.ascontiguousarray(states)
        predicted_mean = (_weighted_state_mean(states, weights) @ transition.T)[:, :d]
        point, terms = self.linearization_point(predicted_mean, step, row_weights, measured)
        if s == d == 3:  # the 3D random walk: the same draw, written out for D = 3
            generator = rng if isinstance(rng, np.random.Generator) else _UNUSED_GENERATOR
            _shared_draw_3d(states, transition, point, *terms, noise, generator, out,
                            increments)
            return out, increments
        _shared_draw(states, *nonzeros(transition), point, *terms, *nonzeros(step.gain),
                     factor, noise, extra, out, increments)
        return out, increments

    def linearization_point(
        self,
        predicted_mean: FloatArray,
        step: GaussianStep,
        row_weights: FloatArray,
        measured: FloatArray,
    ) -> tuple[FloatArray, MarkerTerms]:
        """The ``"mean"`` linearisation point x̂ ``(M, D)`` and its terms (``_marker_terms``):
        Gauss-Newton from the marker's mean prediction μ̄ (the iterated EKF's update of
        N(μ̄, Q_pp), Bell & Cathey 1993): x̂_{j+1} = μ̄ + m̄_j - G_j (μ̄ - x̂_j), the posterior mean
        of μ̄ under the linearisation at x̂_j, until no marker moves more than ``tolerance_m``
        or after ``iterations`` linearisations. Where the prediction is close (every frame a
        marker is well seen) this changes next to nothing; where it is far (a marker found
        again after being seen along one camera's ray only) the iteration brings the point
        onto the measurement instead of linearising h out there."""
        point = np.ascontiguousarray(predicted_mean)
        for iteration in range(self.iterations):
            jacobian, residual = linearize(self.sensor, point[None], measured, self.camera_table)
            terms = _marker_terms(
                jacobian[0], residual[0], row_weights, step.position_information,
                step.log_det_position,
            )
            mean_shift, g_gain = terms[0], terms[1]
            moved = predicted_mean + mean_shift - np.einsum(
                "mpq,mq->mp", g_gain, predicted_mean - point
            )
            step_m = np.max(np.abs(moved - point), initial=0.0)
            last = iteration == self.iterations - 1
            if not step_m > self.tolerance_m or last:  # converged, or not finite
                return point, terms
            point = np.ascontiguousarray(moved)
        raise AssertionError("unreachable")


def pinhole_table(sensor: Sensor) -> FloatArray | None:
    """A pinhole sensor's packed camera table (``engine.sensors.pinhole_kernel.pack_cameras``),
    which ``linearize`` compiles against; None for other sensors."""
    if not isinstance(sensor, PinholeCamera):
        return None
    return pack_cameras(sensor.rotation, sensor.translation_m, sensor.focal_px,
                        sensor.principal_point_px, sensor.distortion)


def standard_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> FloatArray:
    """``rng.standard_normal(shape)``: the same numbers, in the same order, leaving ``rng`` in
    the same state, drawn in a compiled loop (numba runs numpy's ziggurat on the same bit
    generator), which is 2.8x faster than numpy's own bulk draw on this machine (3.8 against
    10.7 ns a normal; a 3D frame at 5000 particles draws 120 000). An object that is not a
    numpy Generator (a test's stand-in) draws with its own ``standard_normal``."""
    if not isinstance(rng, np.random.Generator):
        return np.asarray(rng.standard_normal(shape), dtype=float)
    out = np.empty(shape)
    _fill_standard_normal(out.reshape(-1), rng)
    return out


@kernel
def _fill_standard_normal(out: FloatArray, rng: np.random.Generator) -> None:
    for i in range(out.size):
        out[i] = rng.standard_normal()


def nonzeros(matrix: FloatArray) -> tuple[NDArray[np.intp], NDArray[np.intp], FloatArray]:
    """(rows, columns, values) of a matrix's non-zero entries: F and the velocity gain are
    mostly zeros (F = [[I, dt I], [0, I]]), and the draw multiplies by them per particle."""
    rows, columns = np.nonzero(matrix)
    return rows.astype(np.intp), columns.astype(np.intp), np.asarray(matrix[rows, columns], float)


def measurement_weights(sensor: Sensor, measured: FloatArray) -> FloatArray:
    """R^{-1} on the rows: ``(M, K)`` with K = C prod(Z), 1 / sigma_c^2 where camera c measured
    the component, 0 where not (NaN)."""
    markers, cameras = measured.shape[:2]
    per_camera = int(np.prod(measured.shape[2:], dtype=int))
    inverse_variance = np.repeat(1.0 / np.asarray(sensor.noise_std, dtype=float) ** 2, per_camera)
    flat = measured.reshape(markers, cameras * per_camera)
    return np.asarray(np.where(np.isfinite(flat), inverse_variance, 0.0))


def linearize(
    sensor: Sensor,
    points_m: FloatArray,
    measured: FloatArray,
    camera_table: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """The Jacobian ``(N, M, K, D)`` and residual z ⊖ h(x̂) ``(N, M, K)`` at points ``(N, M, D)``
    (K = C prod(Z) measurement rows; NaN residual where z is not measured). A pinhole sensor
    with its packed ``camera_table`` (``pinhole_table``) is linearised by the compiled
    ``linearize_points``, any other by its ``jacobian`` and ``project``."""
    n, markers, d = points_m.shape
    if camera_table is not None and isinstance(sensor, PinholeCamera):
        # compiled: one pass instead of about fifty numpy calls on small arrays
        cameras = sensor.cameras
        jacobians = np.empty((n, markers, cameras, 2, d))
        residuals = np.empty((n, markers, cameras, 2))
        linearize_points(
            np.ascontiguousarray(points_m, dtype=float),
            np.ascontiguousarray(measured, dtype=float),
            camera_table,
            jacobians,
            residuals,
        )
        return jacobians.reshape(n, markers, -1, d), residuals.reshape(n, markers, -1)
    jacobian = np.asarray(sensor.jacobian(points_m), dtype=float).reshape(n, markers, -1, d)
    predicted = sensor.project(points_m)
    residual = np.asarray(sensor.residual(measured[None], predicted), dtype=float)
    return jacobian, residual.reshape(n, markers, -1)


@kernel
def _cholesky_in_place(a: FloatArray) -> float:
    """a (D, D) positive definite -> its lower Cholesky factor in the lower triangle; returns
    sum_j log L_jj (half log det a); -inf if a is not positive definite."""
    d = a.shape[0]
    half_log_det = 0.0
    for j in range(d):
        s = a[j, j]
        for k in range(j):
            s -= a[j, k] * a[j, k]
        if not s > 0.0:
            return -math.inf
        ljj = math.sqrt(s)
        a[j, j] = ljj
        half_log_det += math.log(ljj)
        for i in range(j + 1, d):
            t = a[i, j]
            for k in range(j):
                t -= a[i, k] * a[j, k]
            a[i, j] = t / ljj
    return half_log_det


@kernel
def _forward(lower: FloatArray, b: FloatArray, out: FloatArray) -> None:
    """out = L^{-1} b (L lower triangular)."""
    d = b.size
    for i in range(d):
        s = b[i]
        for k in range(i):
            s -= lower[i, k] * out[k]
        out[i] = s / lower[i, i]


@kernel
def _backward_add(
    lower: FloatArray, y: FloatArray, mean: FloatArray, tmp: FloatArray, out: FloatArray
) -> None:
    """out = mean + L^{-T} y (``tmp`` a work vector of the same size)."""
    d = y.size
    for i in range(d - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, d):
            s -= lower[k, i] * tmp[k]
        tmp[i] = s / lower[i, i]
    for i in range(d):
        out[i] = mean[i] + tmp[i]


@kernel
def _accumulate(
    jacobian: FloatArray,
    residual: FloatArray,
    row_weights: FloatArray,
    information: FloatArray,
    a: FloatArray,
    b: FloatArray,
) -> float:
    """a = Q_pp^{-1} + H^T R^{-1} H, b = H^T R^{-1} r over the usable rows of one (particle,
    marker): measured, finite residual and Jacobian; returns r^T R^{-1} r."""
    rows, d = jacobian.shape
    for i in range(d):
        b[i] = 0.0
        for j in range(d):
            a[i, j] = information[i, j]
    c = 0.0
    for k in range(rows):
        w = row_weights[k]
        r = residual[k]
        if w == 0.0 or not math.isfinite(r):
            continue
        finite = True
        for i in range(d):
            if not math.isfinite(jacobian[k, i]):
                finite = False
        if not finite:
            continue
        for i in range(d):
            hi = w * jacobian[k, i]
            b[i] += hi * r
            for j in range(i + 1):
                a[i, j] += hi * jacobian[k, j]
        c += w * r * r
    for i in range(d):
        for j in range(i + 1, d):
            a[i, j] = a[j, i]
    return c


@kernel
def _particle_update(
    jacobian: FloatArray,
    residual: FloatArray,
    row_weights: FloatArray,
    information: FloatArray,
    log_det_q: float,
    mean_p: FloatArray,
    noise: FloatArray,
    positions: FloatArray,
    increments: FloatArray,
) -> None:
    """The linearised update of every (particle, marker), each at its own Jacobian ``(N, M, K,
    D)`` and residual ``(N, M, K)``: draws into ``positions`` ``(N, M, D)``, log predictive
    likelihoods (up to the constant of R) into ``increments`` ``(N, M)``."""
    n, markers, d = mean_p.shape
    a = np.empty((d, d))
    b = np.empty(d)
    y = np.empty(d)
    tmp = np.empty(d)
    for i in range(n):
        for m in range(markers):
            c = _accumulate(jacobian[i, m], residual[i, m], row_weights[m], information, a, b)
            half_log_det = _cholesky_in_place(a)
            _forward(a, b, y)
            quad = c
            for j in range(d):
                quad -= y[j] * y[j]
                y[j] += noise[i, m, j]
            _backward_add(a, y, mean_p[i, m], tmp, positions[i, m])
            increments[i, m] = -0.5 * (quad + log_det_q + 2.0 * half_log_det)


@kernel
def _follow_position(
    predicted: FloatArray,
    positions: FloatArray,
    gain: FloatArray,
    factor: FloatArray,
    extra: FloatArray,
    out: FloatArray,
) -> None:
    """out = (p, v) with p the drawn positions ``(N, M, D)`` and v = v̄ + A (p - p̄) [+ L_c ε]
    (``factor`` L_c empty: a point)."""
    n, markers, s = predicted.shape
    d = positions.shape[2]
    noisy = factor.shape[0] > 0
    for i in range(n):
        for m in range(markers):
            for p in range(d):
                out[i, m, p] = positions[i, m, p]
            for v in range(s - d):
                value = predicted[i, m, d + v]
                for p in range(d):
                    value += gain[v, p] * (positions[i, m, p] - predicted[i, m, p])
                if noisy:
                    for u in range(s - d):
                        value += factor[v, u] * extra[i, m, u]
                out[i, m, d + v] = value


@kernel
def _weighted_state_mean(states: FloatArray, weights: FloatArray) -> FloatArray:
    """sum_i w_im x_im: ``(M, S)``; block of particles by block (``DRAW_BLOCK``), marker by
    marker, each sum in particle order."""
    n, markers, s = states.shape
    out = np.zeros((markers, s))
    total = np.empty(s)
    for start in range(0, n, DRAW_BLOCK):
        stop = min(n, start + DRAW_BLOCK)
        for m in range(markers):
            for j in range(s):
                total[j] = out[m, j]
            for i in range(start, stop):
                w = weights[i, m]
                for j in range(s):
                    total[j] += w * states[i, m, j]
            for j in range(s):
                out[m, j] = total[j]
    return out


@kernel
def _marker_terms(
    jacobian: FloatArray,
    residual: FloatArray,
    row_weights: FloatArray,
    information: FloatArray,
    log_det_q: float,
) -> MarkerTerms:
    """Per marker, from the Jacobian ``(M, K, D)`` and residual ``(M, K)`` at its
    linearisation point x̂: with J_z = H^T R^{-1} H, b̄ = H^T R^{-1} r̄, Σ = (Q_pp^{-1} + J_z)^{-1}
    = U U^T (U = L^{-T}),

        m̄ = Σ b̄,  G = Σ J_z,  g = H^T S^{-1} r̄ = b̄ - J_z m̄,  A = H^T S^{-1} H = J_z - J_z G,
        q̄ = r̄^T S^{-1} r̄ = r̄^T R^{-1} r̄ - b̄^T m̄,  κ = log det Q_pp + log det J,

    so that a particle predicted at μ (δ = μ - x̂, r = r̄ - H δ) draws p = μ + m̄ - G δ + U ε and
    has the increment -1/2 (q̄ - 2 g^T δ + δ^T A δ + κ). Returns (m̄ ``(M, D)``, G, U
    ``(M, D, D)``, g ``(M, D)``, A ``(M, D, D)``, q̄ ``(M,)``, κ ``(M,)``)."""
    markers, _, d = jacobian.shape
    mean_shift = np.empty((markers, d))
    g_gain = np.empty((markers, d, d))
    root = np.zeros((markers, d, d))
    g_vec = np.empty((markers, d))
    a_mat = np.empty((markers, d, d))
    q_bar = np.empty(markers)
    kappa = np.empty(markers)
    a = np.empty((d, d))
    b = np.empty(d)
    jz = np.empty((d, d))
    inverse = np.zeros((d, d))
    for m in range(markers):
        c = _accumulate(jacobian[m], residual[m], row_weights[m], information, a, b)
        for p in range(d):
            for q in range(d):
                jz[p, q] = a[p, q] - information[p, q]
        half_log_det = _cholesky_in_place(a)
        kappa[m] = log_det_q + 2.0 * half_log_det
        # L^{-1}, lower triangular, column by column
        for j in range(d):
            for i in range(d):
                inverse[i, j] = 0.0
            inverse[j, j] = 1.0 / a[j, j]
            for i in range(j + 1, d):
                t = 0.0
                for k in range(j, i):
                    t -= a[i, k] * inverse[k, j]
                inverse[i, j] = t / a[i, i]
        for p in range(d):
            for q in range(d):
                root[m, p, q] = inverse[q, p]  # U = L^{-T}
        # Σ = U U^T; m̄ = Σ b̄; G = Σ J_z
        for p in range(d):
            s = 0.0
            for q in range(d):
                sigma_pq = 0.0
                for k in range(d):
                    sigma_pq += root[m, p, k] * root[m, q, k]
                s += sigma_pq * b[q]
                a[p, q] = sigma_pq  # a now holds Σ (its factor is no longer needed)
            mean_shift[m, p] = s
        for p in range(d):
            for q in range(d):
                t = 0.0
                for k in range(d):
                    t += a[p, k] * jz[k, q]
                g_gain[m, p, q] = t
        q_bar[m] = c
        for p in range(d):
            t = 0.0
            for k in range(d):
                t += jz[p, k] * mean_shift[m, k]
            g_vec[m, p] = b[p] - t
            q_bar[m] -= b[p] * mean_shift[m, p]
            for q in range(d):
                t = 0.0
                for k in range(d):
                    t += jz[p, k] * g_gain[m, k, q]
                a_mat[m, p, q] = jz[p, q] - t
    return mean_shift, g_gain, root, g_vec, a_mat, q_bar, kappa


@kernel
def _shared_draw(
    states: FloatArray,
    f_rows: NDArray[np.intp],
    f_columns: NDArray[np.intp],
    f_values: FloatArray,
    centre: FloatArray,
    mean_shift: FloatArray,
    g_gain: FloatArray,
    root: FloatArray,
    g_vec: FloatArray,
    a_mat: FloatArray,
    q_bar: FloatArray,
    kappa: FloatArray,
    gain_rows: NDArray[np.intp],
    gain_columns: NDArray[np.intp],
    gain_values: FloatArray,
    factor: FloatArray,
    noise: FloatArray,
    extra: FloatArray,
    out: FloatArray,
    increments: FloatArray,
) -> None:
    """Every particle's draw and increment from its marker's terms (``_marker_terms``), its
    prediction μ = F x and its normals: p = μ_p + m̄ - G δ + U ε, v = μ_v + A_v (p - μ_p)
    [+ L_c ε'], increment -1/2 (q̄ - 2 g^T δ + δ^T A δ + κ), δ = μ_p - x̂. F and the velocity
    gain A_v come as their non-zero entries (``nonzeros``)."""
    n, markers, s = states.shape
    d = centre.shape[1]
    noisy = factor.shape[0] > 0
    predicted = np.empty(s)
    delta = np.empty(d)
    velocity = np.empty(s - d)
    for i in range(n):
        for m in range(markers):
            for j in range(s):
                predicted[j] = 0.0
            for e in range(f_values.size):
                predicted[f_rows[e]] += f_values[e] * states[i, m, f_columns[e]]
            quad = q_bar[m] + kappa[m]
            for p in range(d):
                delta[p] = predicted[p] - centre[m, p]
            for p in range(d):
                t = 0.0
                for q in range(d):
                    t += a_mat[m, p, q] * delta[q]
                quad += delta[p] * (t - 2.0 * g_vec[m, p])
            increments[i, m] = -0.5 * quad
            for p in range(d):
                t = predicted[p] + mean_shift[m, p]
                for q in range(d):
                    t += root[m, p, q] * noise[i, m, q] - g_gain[m, p, q] * delta[q]
                out[i, m, p] = t
            for v in range(s - d):
                velocity[v] = predicted[d + v]
            for e in range(gain_values.size):
                p = gain_columns[e]
                velocity[gain_rows[e]] += gain_values[e] * (out[i, m, p] - predicted[p])
            for v in range(s - d):
                t = velocity[v]
                if noisy:
                    for u in range(s - d):
                        t += factor[v, u] * extra[i, m, u]
                out[i, m, d + v] = t


@kernel
def _shared_draw_3d(
    states: FloatArray,
    transition: FloatArray,
    centre: FloatArray,
    mean_shift: FloatArray,
    g_gain: FloatArray,
    root: FloatArray,
    g_vec: FloatArray,
    a_mat: FloatArray,
    q_bar: FloatArray,
    kappa: FloatArray,
    noise: FloatArray,
    rng: np.random.Generator,
    out: FloatArray,
    increments: FloatArray,
) -> None:
    """``_shared_draw`` for a state that is the 3D position (S = D = 3, no velocity), written
    out: p = F x + m̄ - G δ + U ε, increment -1/2 (q̄ + κ + δ^T (A δ - 2 g)), δ = F x - x̂.
    Particle by particle, marker by marker (the arrays streamed in order, the markers' terms
    stay in cache); ε from ``noise`` ``(N, M, 3)``, or, if it is empty, drawn from ``rng`` in
    the same order as ``rng.standard_normal((N, M, 3))``."""
    n, markers, _ = states.shape
    f00, f01, f02 = transition[0, 0], transition[0, 1], transition[0, 2]
    f10, f11, f12 = transition[1, 0], transition[1, 1], transition[1, 2]
    f20, f21, f22 = transition[2, 0], transition[2, 1], transition[2, 2]
    given = noise.shape[0] > 0
    for i in range(n):
        for m in range(markers):
            x0, x1, x2 = states[i, m, 0], states[i, m, 1], states[i, m, 2]
            p0 = f00 * x0 + f01 * x1 + f02 * x2
            p1 = f10 * x0 + f11 * x1 + f12 * x2
            p2 = f20 * x0 + f21 * x1 + f22 * x2
            d0, d1, d2 = p0 - centre[m, 0], p1 - centre[m, 1], p2 - centre[m, 2]
            t0 = a_mat[m, 0, 0] * d0 + a_mat[m, 0, 1] * d1 + a_mat[m, 0, 2] * d2 - 2.0 * g_vec[m, 0]
            t1 = a_mat[m, 1, 0] * d0 + a_mat[m, 1, 1] * d1 + a_mat[m, 1, 2] * d2 - 2.0 * g_vec[m, 1]
            t2 = a_mat[m, 2, 0] * d0 + a_mat[m, 2, 1] * d1 + a_mat[m, 2, 2] * d2 - 2.0 * g_vec[m, 2]
            constant = q_bar[m] + kappa[m]
            increments[i, m] = -0.5 * (constant + d0 * t0 + d1 * t1 + d2 * t2)
            if given:
                e0, e1, e2 = noise[i, m, 0], noise[i, m, 1], noise[i, m, 2]
            else:
                e0 = rng.standard_normal()
                e1 = rng.standard_normal()
                e2 = rng.standard_normal()
            u, g = root[m], g_gain[m]
            out[i, m, 0] = (p0 + mean_shift[m, 0] + (u[0, 0] * e0 + u[0, 1] * e1 + u[0, 2] * e2)
                            - (g[0, 0] * d0 + g[0, 1] * d1 + g[0, 2] * d2))
            out[i, m, 1] = (p1 + mean_shift[m, 1] + (u[1, 0] * e0 + u[1, 1] * e1 + u[1, 2] * e2)
                            - (g[1, 0] * d0 + g[1, 1] * d1 + g[1, 2] * d2))
            out[i, m, 2] = (p2 + mean_shift[m, 2] + (u[2, 0] * e0 + u[2, 1] * e1 + u[2, 2] * e2)
                            - (g[2, 0] * d0 + g[2, 1] * d1 + g[2, 2] * d2))


_UNUSED_GENERATOR = np.random.default_rng(0)
"""Passed to ``_shared_draw_3d`` with given normals (a test's stand-in Generator)."""
