"""Bearing-only measurement likelihood, compiled over particles, markers and cameras: the
kernel of ``engine.sensors.BearingCamera.log_likelihood``, which is what the filters call.

The library ``atan2`` is an opaque call that keeps a loop scalar; ``atan2`` here is arithmetic
and selects only, so the compiler vectorises the likelihood over particles.

Its reduction to a small interval: with t = min(|x|, |y|) / max(|x|, |y|) in [0, 1],
atan(t) = pi/4 + atan((t - 1) / (t + 1)) for t > tan(pi/8), which leaves an argument s with
|s| <= tan(pi/8). There atan(s) = s P(s^2), P of degree 7: least squares on 20001 Chebyshev
nodes of [0, tan(pi/8)] (``tools/fit_arctangent.py`` regenerates the coefficients; max error
1.5e-13 rad there). Then the octant: pi/2 - r when |y| > |x|, pi - r when x < 0 (or is
-0), and the sign of y. The maximum error against numpy's arctan2 is 2e-13 rad
(``tests/engine/test_compiled.py``), ten orders of magnitude below any bearing noise. (It lives
in this file because numba's cache tracks a kernel's own file only.)
"""

from __future__ import annotations

import math

import numpy as np

from engine.compiled import inline_kernel, kernel
from engine.geometry import FloatArray

TAN_PI_8 = math.tan(math.pi / 8)

ATAN_COEFFICIENTS = (
    0.9999999999955786,
    -0.33333333191669684,
    0.1999998752822123,
    -0.14285230697644358,
    0.11101213684867026,
    -0.08975318640210266,
    0.06906899628823164,
    -0.03660525661306071,
)
"""atan(s) ~ s sum_j a_j s^(2 j) on |s| <= tan(pi/8): the least-squares fit of
``tools/fit_arctangent.py``, which reproduces a_0 exactly, a_1..a_3 to 5e-12 relative, a_7 to
5e-9, and the polynomial to within one ulp: the high coefficients of that Vandermonde fit move
with the solver's rounding, the function does not (``tests/engine/test_compiled.py``)."""

_A0, _A1, _A2, _A3, _A4, _A5, _A6, _A7 = ATAN_COEFFICIENTS
_QUARTER_PI = math.pi / 4
_HALF_PI = math.pi / 2
_PI = math.pi
_TINY = 1e-300


@inline_kernel
def atan2(y: float, x: float) -> float:
    """atan2(y, x) in [-pi, pi], the quadrant from the signs of x and y, signed zeros included
    (atan2(+-0, +0) = +-0, atan2(+-0, -0) = +-pi, as in C)."""
    ax, ay = abs(x), abs(y)
    low, high = min(ax, ay), max(max(ax, ay), _TINY)
    far = 1.0 if low > TAN_PI_8 * high else 0.0
    # s = (t - far) / (1 + far t) with t = low / high, in one division (the loop's slowest op)
    s = (low - far * high) / (high + far * low)
    s2 = s * s
    p = ((((((_A7 * s2 + _A6) * s2 + _A5) * s2 + _A4) * s2 + _A3) * s2 + _A2) * s2 + _A1) * s2
    r = s * (p + _A0) + far * _QUARTER_PI
    r = _HALF_PI - r if ay > ax else r
    r = _PI - r if math.copysign(1.0, x) < 0.0 else r  # x = -0 too, as in C's atan2
    return math.copysign(r, y)


def bearing_log_likelihood(
    positions_m: FloatArray,
    bearings_rad: FloatArray,
    cameras_m: FloatArray,
    noise_std_rad: FloatArray,
) -> FloatArray:
    """log p(z_k | x) up to a constant per marker, for positions ``(N, M, 2)``.

    bearings_rad ``(M, C)`` (NaN: camera c did not see marker m), cameras_m ``(C, 2)``,
    noise_std_rad ``(C,)``. Returns ``(N, M)``:

        log p = -1/2 sum_c [wrap(z_c - h_c(x)) / sigma_c]^2,  h_c(x) = atan2(y - y_c, x - x_c).

    The wrapped innovation needs no h: with d = x - camera_c and u = (cos z_c, sin z_c),
    wrap(z_c - h_c) = atan2(u_y d_x - u_x d_y, u_x d_x + u_y d_y). An unobserved camera
    contributes nothing.
    """
    n, markers, _ = positions_m.shape
    out = np.empty((n, markers))
    _accumulate_log_likelihood(
        positions_m,  # read in place: only components 0 and 1 of the last axis are used
        np.ascontiguousarray(bearings_rad, dtype=float),
        np.ascontiguousarray(cameras_m, dtype=float),
        np.ascontiguousarray(noise_std_rad, dtype=float),
        out,
    )
    return out


PARTICLE_BLOCK = 512
"""Particles per block: a block's rows stay in cache while every marker is computed on them."""


@kernel
def _accumulate_log_likelihood(
    positions_m: FloatArray,
    bearings_rad: FloatArray,
    cameras_m: FloatArray,
    noise_std_rad: FloatArray,
    out: FloatArray,
) -> None:
    """Fill ``out`` ``(N, M)`` block of particles by block, marker by marker; the loop over a
    block's particles is the vectorised one."""
    n, markers, _ = positions_m.shape
    cameras = cameras_m.shape[0]
    ux, uy = np.cos(bearings_rad), np.sin(bearings_rad)  # (M, C)
    scale = -0.5 / noise_std_rad**2
    x, y = np.empty(PARTICLE_BLOCK), np.empty(PARTICLE_BLOCK)
    total = np.empty(PARTICLE_BLOCK)
    for start in range(0, n, PARTICLE_BLOCK):
        size = min(PARTICLE_BLOCK, n - start)
        for m in range(markers):
            for i in range(size):
                x[i] = positions_m[start + i, m, 0]
                y[i] = positions_m[start + i, m, 1]
                total[i] = 0.0
            for c in range(cameras):
                if math.isnan(bearings_rad[m, c]):
                    continue
                cx, cy, vx, vy, k = cameras_m[c, 0], cameras_m[c, 1], ux[m, c], uy[m, c], scale[c]
                for i in range(size):
                    dx, dy = x[i] - cx, y[i] - cy
                    innovation = atan2(vy * dx - vx * dy, vx * dx + vy * dy)
                    total[i] += k * innovation * innovation
            for i in range(size):
                out[start + i, m] = total[i]
