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

    The wrapped innovation needs no h: with d = x - camera_c and u = (cos z_c, sin z_c),
    wrap(z_c - h_c) = atan2(u_y d_x - u_x d_y, u_x d_x + u_y d_y). Both arguments are affine in
    x, so one batched matrix product [x, y, 1] @ W_m ``(M, N, 3) @ (M, 3, 2C)`` gives them all.
    An unobserved camera gets the row pair (0, 1): atan2(0, 1) = 0, it contributes nothing.
    The product and the arctangent run in float32 (the innovation's round-off, ~1e-7 rad, is
    far below any bearing noise); the sum over cameras returns to float64.
    """
    observed = ~np.isnan(bearings_rad)
    z = np.where(observed, bearings_rad, 0.0)
    ux = np.where(observed, np.cos(z), 0.0)
    uy = np.where(observed, np.sin(z), 0.0)
    markers, cameras = bearings_rad.shape
    cx, cy = cameras_m[:, 0], cameras_m[:, 1]
    affine = np.empty((markers, 3, 2 * cameras))
    affine[:, 0, :cameras] = uy
    affine[:, 1, :cameras] = -ux
    affine[:, 2, :cameras] = ux * cy - uy * cx
    affine[:, 0, cameras:] = ux
    affine[:, 1, cameras:] = uy
    affine[:, 2, cameras:] = np.where(observed, -(ux * cx + uy * cy), 1.0)
    homogeneous = np.empty((markers, positions_m.shape[0], 3), dtype=np.float32)
    homogeneous[..., :2] = positions_m.transpose(1, 0, 2)
    homogeneous[..., 2] = 1.0
    projected = np.matmul(homogeneous, affine.astype(np.float32))  # (M, N, 2C)
    innovation = np.arctan2(projected[..., :cameras], projected[..., cameras:])
    innovation *= innovation
    log_lik = innovation @ (-0.5 / noise_std_rad**2).astype(np.float32)  # (M, N)
    return log_lik.T.astype(np.float64)
