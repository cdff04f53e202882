"""Motion models: how a state moves from frame to frame. The one source of F and Q.

A model is a small frozen dataclass that owns its linear-Gaussian dynamics
x_k = F x_{k-1} + q_k, q_k ~ N(0, Q): ``transition`` F, ``process_covariance`` Q, and
``backward_covariance`` Q_b, the covariance of the transition density f(x_k | x_{k-1}) =
N(x_k; F x_{k-1}, Q_b) that the backward-simulation smoother evaluates (Q itself where Q is
non-singular; see ``continuous_white_acceleration`` where it is not). The per-marker models
(``MotionModel``: ``state_dim``, the first ``dimension`` D state components are the position in
metres; D = 2 for planar scenes, 3 for pinhole ones)
add ``prior_covariance`` for the Kalman family and ``sample_prior`` / ``propagate`` on
``(N, M, D)`` states for the particle filters. The rigid pose's motion is ``PoseMotion``. The
registry maps a spec name to a factory ``(FilterSpec, frame_period_s, dimension) -> model``
(``motion_model_of(spec, frame_period_s, problem.dimension)``).

Adding a motion model: a dataclass with these methods and one ``MOTION_MODELS`` entry (and its
name in ``engine.methods.MotionModelName`` and the methods' ``CAPABILITIES`` that support it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from engine.compiled import kernel
from engine.geometry import FloatArray
from engine.spec import FilterSpec


class LinearGaussianMotion(Protocol):
    """x_k = F x_{k-1} + q_k, q_k ~ N(0, Q), and the smoothers' transition density."""

    @property
    def state_dim(self) -> int:
        """D, the state dimension."""
        ...

    def transition(self) -> FloatArray:
        """F ``(D, D)``."""
        ...

    def process_covariance(self) -> FloatArray:
        """Q ``(D, D)``."""
        ...

    def backward_covariance(self) -> FloatArray:
        """Q_b ``(D, D)``, positive definite: f(x_k | x_{k-1}) = N(x_k; F x_{k-1}, Q_b)."""
        ...


class MotionModel(LinearGaussianMotion, Protocol):
    """x_k ~ p(x_k | x_{k-1}) for every particle of every marker."""

    def prior_covariance(self, position_std_m: float) -> FloatArray:
        """Prior covariance ``(D, D)`` of one marker's state."""
        ...

    def sample_prior(
        self, mean_m: FloatArray, std_m: float, particles: int, rng: np.random.Generator
    ) -> FloatArray:
        """Initial states ``(N, M, D)`` around the positions ``mean_m`` ``(M, P)``."""
        ...

    def propagate(self, states: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Next states ``(N, M, D)`` (may reuse the input array)."""
        ...


@dataclass(frozen=True)
class RandomWalk:
    """x_k = x_{k-1} + sigma_w w_k, w_k ~ N(0, I_D): the thesis' model (F = I, Q = sigma_w^2 I),
    state the position in D = ``dimension`` coordinates."""

    step_std_m: float
    dimension: int = 2

    @property
    def state_dim(self) -> int:
        return self.dimension

    def transition(self) -> FloatArray:
        return np.eye(self.dimension)

    def process_covariance(self) -> FloatArray:
        return self.step_std_m**2 * np.eye(self.dimension)

    def backward_covariance(self) -> FloatArray:
        return self.process_covariance()

    def prior_covariance(self, position_std_m: float) -> FloatArray:
        return position_std_m**2 * np.eye(self.dimension)

    def sample_prior(
        self, mean_m: FloatArray, std_m: float, particles: int, rng: np.random.Generator
    ) -> FloatArray:
        return mean_m + std_m * rng.standard_normal((particles, *mean_m.shape))

    def propagate(self, states: FloatArray, rng: np.random.Generator) -> FloatArray:
        states = np.ascontiguousarray(states)
        _add_scaled_normals(states.reshape(-1), self.step_std_m, rng)
        return states


def position_velocity_prior_covariance(
    position_std_m: float, velocity_std_m_s: float, dimension: int
) -> FloatArray:
    """diag(position_std^2 I_D, velocity_std^2 I_D): the prior of a (p, v) state."""
    return np.diag([position_std_m**2] * dimension + [velocity_std_m_s**2] * dimension)


def sample_position_velocity_prior(
    mean_m: FloatArray, std_m: float, velocity_std_m_s: float, particles: int,
    rng: np.random.Generator,
) -> FloatArray:
    """Initial (p, v) states ``(N, M, 2 D)``: p ~ N(mean, std^2 I), v ~ N(0, velocity_std^2 I),
    positions drawn first (the draw order the planar runs are pinned to)."""
    p = mean_m.shape[-1]
    states = np.empty((particles, mean_m.shape[0], 2 * p))
    states[..., :p] = mean_m + std_m * rng.standard_normal((particles, *mean_m.shape))
    states[..., p:] = velocity_std_m_s * rng.standard_normal((particles, *mean_m.shape))
    return states


@dataclass(frozen=True)
class ConstantVelocity:
    """Nearly-constant velocity, state (p, v) = (x, y[, z], v_x, v_y[, v_z]) in D = ``dimension``
    coordinates (state 2D), piecewise-constant white acceleration.

    With a ~ N(0, sigma_a^2 I_D) held over a frame of dt seconds:
    p_k = p_{k-1} + dt v_{k-1} + dt^2/2 a,  v_k = v_{k-1} + dt a, so
    F = [[I, dt I], [0, I]],  Q = sigma_a^2 [[dt^4/4 I, dt^3/2 I], [dt^3/2 I, dt^2 I]].
    The prior velocity is N(0, prior_velocity_std^2 I_D).
    """

    accel_std_m_s2: float
    frame_period_s: float
    prior_velocity_std_m_s: float
    dimension: int = 2

    @property
    def state_dim(self) -> int:
        return 2 * self.dimension

    def transition(self) -> FloatArray:
        d = self.dimension
        f = np.eye(2 * d)
        f[:d, d:] = self.frame_period_s * np.eye(d)
        return f

    def process_covariance(self) -> FloatArray:
        dt, var = self.frame_period_s, self.accel_std_m_s2**2
        block = var * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        covariance: FloatArray = np.kron(block, np.eye(self.dimension)).astype(float)
        return covariance

    def backward_covariance(self) -> FloatArray:
        """Q has rank D (no density): the continuous white-acceleration Q_b instead."""
        return continuous_white_acceleration(
            np.full(self.dimension, self.accel_std_m_s2**2), self.frame_period_s
        )

    def prior_covariance(self, position_std_m: float) -> FloatArray:
        return position_velocity_prior_covariance(
            position_std_m, self.prior_velocity_std_m_s, self.dimension)

    def sample_prior(
        self, mean_m: FloatArray, std_m: float, particles: int, rng: np.random.Generator
    ) -> FloatArray:
        return sample_position_velocity_prior(
            mean_m, std_m, self.prior_velocity_std_m_s, particles, rng)

    def propagate(self, states: FloatArray, rng: np.random.Generator) -> FloatArray:
        states = np.ascontiguousarray(states)
        _add_constant_velocity_step(
            states.reshape(-1, self.state_dim), self.frame_period_s, self.accel_std_m_s2, rng
        )
        return states


@dataclass(frozen=True)
class OrnsteinUhlenbeck:
    """Integrated Ornstein-Uhlenbeck velocity, state (p, v) in D = ``dimension`` coordinates
    (state 2D): the velocity reverts to zero, dv = -k v dt + sqrt(q) dW, dp = v dt, with
    k = 1 / ``time_constant_s`` and q = 2 k sigma_v^2 (sigma_v = ``velocity_std_m_s``, the
    stationary std of each velocity component). Exact over a frame of dt seconds (Bar-Shalom,
    Li & Kirubarajan 2001, sec. 6.2; Stone Soup's ``OrnsteinUhlenbeck``), per axis with
    e = exp(-k dt)::

        F = [[1, (1 - e) / k], [0, e]]
        Q = q [[(k dt - 2 (1 - e) + (1 - e^2) / 2) / k^3, (1 - e)^2 / (2 k^2)],
               [(1 - e)^2 / (2 k^2), (1 - e^2) / (2 k)]]

    (kron with I_D). Q is non-singular, so Q_b = Q; as k -> 0 at fixed q it tends to the
    continuous white-acceleration Q of ``ConstantVelocity``'s backward density, and in a long
    gap the position's variance grows like 2 sigma_v^2 tau t, not t^3 (no dead reckoning away).
    The prior velocity is the process' stationary law, N(0, sigma_v^2 I_D): a prior velocity
    wider than the motion model's own (the constant-velocity prior's 10 m/s) let a marker that
    no camera sees in its first frames pick up metres per second, which its later one-camera
    frames (depth unobserved) turned into metres of error (gait-lab: the iterated EKF's max
    error 6.7 m, 2.5 m with the stationary prior).
    """

    velocity_std_m_s: float
    time_constant_s: float
    frame_period_s: float
    dimension: int = 2

    @property
    def state_dim(self) -> int:
        return 2 * self.dimension

    def _blocks(self) -> tuple[FloatArray, FloatArray]:
        """The per-axis F and Q ``(2, 2)``."""
        dt, k = self.frame_period_s, 1.0 / self.time_constant_s
        q, x = 2.0 * k * self.velocity_std_m_s**2, k * dt
        one_minus_e = -math.expm1(-x)
        one_minus_e2 = -math.expm1(-2.0 * x)
        f = np.array([[1.0, dt * one_minus_e / x], [0.0, 1.0 - one_minus_e]])
        qpp = q * dt**3 * _ou_position_factor(x)
        qpv = q * dt**2 * one_minus_e**2 / (2.0 * x * x)
        qvv = q * dt * one_minus_e2 / (2.0 * x)
        return f, np.array([[qpp, qpv], [qpv, qvv]])

    def transition(self) -> FloatArray:
        return np.asarray(np.kron(self._blocks()[0], np.eye(self.dimension)))

    def process_covariance(self) -> FloatArray:
        return np.asarray(np.kron(self._blocks()[1], np.eye(self.dimension)))

    def backward_covariance(self) -> FloatArray:
        return self.process_covariance()

    def prior_covariance(self, position_std_m: float) -> FloatArray:
        return position_velocity_prior_covariance(
            position_std_m, self.velocity_std_m_s, self.dimension)

    def sample_prior(
        self, mean_m: FloatArray, std_m: float, particles: int, rng: np.random.Generator
    ) -> FloatArray:
        return sample_position_velocity_prior(
            mean_m, std_m, self.velocity_std_m_s, particles, rng)

    def propagate(self, states: FloatArray, rng: np.random.Generator) -> FloatArray:
        """F x + chol(Q) eps, eps ~ N(0, I) drawn in one call (``(N, M, 2, D)`` order)."""
        states = np.ascontiguousarray(states)
        f, q = self._blocks()
        chol = np.linalg.cholesky(q)
        rows = states.reshape(-1, 2, self.dimension)
        eps = rng.standard_normal(rows.shape)
        p, v = rows[:, 0], rows[:, 1]
        p += f[0, 1] * v + chol[0, 0] * eps[:, 0]
        v *= f[1, 1]
        v += chol[1, 0] * eps[:, 0] + chol[1, 1] * eps[:, 1]
        return states


def _ou_position_factor(x: float) -> float:
    """(x - 2 (1 - e^-x) + (1 - e^-2x) / 2) / x^3, the integrated OU position variance over
    q dt^3: the series sum_{n>=3} (-1)^(n+1) (2^(n-1) - 2) x^(n-3) / n! where the closed form
    cancels (x < 0.5; 1/3 at x = 0), the closed form beyond."""
    if x >= 0.5:
        return (x + 2.0 * math.expm1(-x) - 0.5 * math.expm1(-2.0 * x)) / x**3
    total, term = 0.0, 1.0 / 6.0  # term = x^(n-3) / n!, n = 3
    for n in range(3, 30):
        total += (-1) ** (n + 1) * (2.0 ** (n - 1) - 2.0) * term
        term *= x / (n + 1)
    return total


POSE_DIM = 6
"""The rigid pose (c_x, c_y, theta, v_x, v_y, omega)."""


@dataclass(frozen=True)
class PoseMotion:
    """The rigid body's pose under nearly-constant linear and angular velocity, state
    (c_x, c_y, theta, v_x, v_y, omega) then ``jitter_dim`` layout-jitter components.

    Piecewise-constant white accelerations a ~ N(0, sigma_a² I), alpha ~ N(0, sigma_alpha²)
    held over a frame of dt seconds: (c, theta)_k = (c, theta)_{k-1} + dt (v, omega)_{k-1} +
    dt²/2 (a, alpha), (v, omega)_k = (v, omega)_{k-1} + dt (a, alpha); the layout jitter is a
    random walk of std ``layout_jitter_m`` per frame. F = [[I_3, dt I_3], [0, I_3]] (identity on
    the jitter), Q = kron([[dt⁴/4, dt³/2], [dt³/2, dt²]], diag(sigma_a², sigma_a², sigma_alpha²))
    (+ layout_jitter_m² I); Q_b the continuous white-acceleration form with the same variances.
    """

    accel_std_m_s2: float
    angular_accel_std_rad_s2: float
    frame_period_s: float
    layout_jitter_m: float = 0.0
    jitter_dim: int = 0

    @property
    def state_dim(self) -> int:
        return POSE_DIM + self.jitter_dim

    def scaled(self, linear: float, angular: float) -> PoseMotion:
        """The model with its accelerations' stds multiplied by ``linear`` and ``angular``."""
        return PoseMotion(
            self.accel_std_m_s2 * linear,
            self.angular_accel_std_rad_s2 * angular,
            self.frame_period_s,
            self.layout_jitter_m,
            self.jitter_dim,
        )

    def transition(self) -> FloatArray:
        f = np.eye(self.state_dim)
        f[0:3, 3:6] = self.frame_period_s * np.eye(3)
        return f

    def _variances(self) -> FloatArray:
        linear, angular = self.accel_std_m_s2**2, self.angular_accel_std_rad_s2**2
        return np.array([linear, linear, angular])

    def _with_jitter(self, pose_block: FloatArray) -> FloatArray:
        q = np.zeros((self.state_dim, self.state_dim))
        q[:POSE_DIM, :POSE_DIM] = pose_block
        if self.jitter_dim:
            q[POSE_DIM:, POSE_DIM:] = self.layout_jitter_m**2 * np.eye(self.jitter_dim)
        return q

    def process_covariance(self) -> FloatArray:
        dt = self.frame_period_s
        block = np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        return self._with_jitter(np.kron(block, np.diag(self._variances())))

    def backward_covariance(self) -> FloatArray:
        """Q has rank 3 on the pose: the continuous white-acceleration Q_b instead."""
        return self._with_jitter(
            continuous_white_acceleration(self._variances(), self.frame_period_s)
        )

    def accelerations(self, particles: int, rng: np.random.Generator) -> FloatArray:
        """One frame's (a_x, a_y, alpha) per particle ``(N, 3)``."""
        accel = rng.standard_normal((particles, 3))
        accel[:, :2] *= self.accel_std_m_s2
        accel[:, 2] *= self.angular_accel_std_rad_s2
        return accel

    def advance(self, poses: FloatArray, accel: FloatArray) -> None:
        """poses ``(N, 6)`` one frame on, in place, under accelerations ``(N, 3)``."""
        dt = self.frame_period_s
        poses[:, 0:3] += dt * poses[:, 3:6] + (dt * dt / 2) * accel
        poses[:, 3:6] += dt * accel


def continuous_white_acceleration(variances: FloatArray, dt: float) -> FloatArray:
    """Q of the continuous white-noise acceleration model, state (positions, velocities):
    kron([[dt⁴/3, dt³/2], [dt³/2, dt²]], diag(variances)) (velocity variance sigma_a² dt²).

    The backward density of the piecewise-constant white-acceleration models, whose Q is
    singular (rank 1 per axis): the same velocity variance, a positive-definite covariance."""
    block = np.array([[dt**4 / 3, dt**3 / 2], [dt**3 / 2, dt**2]])
    return np.asarray(np.kron(block, np.diag(variances)))


@kernel
def _add_scaled_normals(values: FloatArray, scale: float, rng: np.random.Generator) -> None:
    """values += scale * rng.standard_normal(values.shape), without the temporary."""
    for i in range(values.size):
        values[i] += scale * rng.standard_normal()


@kernel
def _add_constant_velocity_step(
    states: FloatArray, dt: float, accel_std: float, rng: np.random.Generator
) -> None:
    """One step of ``ConstantVelocity`` on ``(N M, 2 D)`` rows (p, v), accelerations drawn row
    by row as ``rng.standard_normal((N M, D))`` would draw them."""
    half_dt2 = dt * dt / 2
    d = states.shape[1] // 2
    accel = np.empty(d)
    for i in range(states.shape[0]):
        for j in range(d):
            accel[j] = accel_std * rng.standard_normal()
        for j in range(d):  # written out so that the rounding (and FMAs) are the planar ones
            a = accel[j]
            v = states[i, d + j]
            states[i, j] = states[i, j] + (dt * v + half_dt2 * a)
            states[i, d + j] = v + dt * a


def _random_walk(spec: FilterSpec, frame_period_s: float, dimension: int = 2) -> RandomWalk:
    return RandomWalk(step_std_m=spec.process_noise_m, dimension=dimension)


def _constant_velocity(
    spec: FilterSpec, frame_period_s: float, dimension: int = 2
) -> ConstantVelocity:
    return ConstantVelocity(
        accel_std_m_s2=spec.accel_noise_m_s2,
        frame_period_s=frame_period_s,
        prior_velocity_std_m_s=spec.prior_velocity_std_m_s,
        dimension=dimension,
    )


def _ornstein_uhlenbeck(
    spec: FilterSpec, frame_period_s: float, dimension: int = 2
) -> OrnsteinUhlenbeck:
    return OrnsteinUhlenbeck(
        velocity_std_m_s=spec.velocity_std_m_s,
        time_constant_s=spec.velocity_time_constant_s,
        frame_period_s=frame_period_s,
        dimension=dimension,
    )


MOTION_MODELS: dict[str, Callable[[FilterSpec, float, int], MotionModel]] = {
    "random_walk": _random_walk,
    "constant_velocity": _constant_velocity,
    "ornstein_uhlenbeck": _ornstein_uhlenbeck,
}


def motion_model_of(spec: FilterSpec, frame_period_s: float, dimension: int = 2) -> MotionModel:
    """The spec's per-marker motion model (``MOTION_MODELS[spec.motion_model]``) for positions
    of D = ``dimension`` coordinates (the problem's: ``problem.dimension``)."""
    return MOTION_MODELS[spec.motion_model](spec, frame_period_s, dimension)


def pose_motion_of(spec: FilterSpec, frame_period_s: float, jitter_dim: int = 0) -> PoseMotion:
    """The rigid filter's pose motion from the spec's base noise levels."""
    return PoseMotion(
        accel_std_m_s2=spec.accel_noise_m_s2,
        angular_accel_std_rad_s2=spec.angular_accel_noise_rad_s2,
        frame_period_s=frame_period_s,
        layout_jitter_m=spec.layout_jitter_m,
        jitter_dim=jitter_dim,
    )
