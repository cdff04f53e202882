"""Bearing-only measurement likelihood, vectorised over particles, markers and cameras."""

from __future__ import annotations

import numpy as np

from engine.geometry import FloatArray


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

    The wrapped innovation is computed without forming h: with d = x - camera and
    u = (cos z, sin z), wrap(z - h) = atan2(u_y d_x - u_x d_y, u_x d_x + u_y d_y). An unobserved
    camera gets u = 0, hence atan2(0, 0) = 0: it contributes nothing.
    """
    observed = ~np.isnan(bearings_rad)
    z = np.where(observed, bearings_rad, 0.0)
    ux = np.where(observed, np.cos(z), 0.0)
    uy = np.where(observed, np.sin(z), 0.0)
    dx = positions_m[..., 0, None] - cameras_m[:, 0]
    dy = positions_m[..., 1, None] - cameras_m[:, 1]
    innovation = np.arctan2(uy * dx - ux * dy, ux * dx + uy * dy)
    innovation *= 1.0 / noise_std_rad
    return -0.5 * np.einsum("nmc,nmc->nm", innovation, innovation)
