"""The pinhole camera's compiled loops: the centroid log-likelihood over particles x markers x
cameras (what the particle filters call every frame) and the per-point Gauss-Newton
triangulation. ``engine.sensors.pinhole`` is their interface; the maths is documented there.

One projection, OpenCV's model (``engine.sensors.pinhole`` docstring), is written once here as
straight-line arithmetic the compiler vectorises over a block of particles: no temporaries, one
division (1 / z_cam), a select for a point behind the camera. (The helpers live in this file
because numba's cache tracks a kernel's own file only.)
"""

from __future__ import annotations

import math

import numpy as np

from engine.compiled import inline_kernel, kernel
from engine.geometry import FloatArray
from engine.sensors.base import CAMERA_CLEARANCE_M

PARTICLE_BLOCK = 512
"""Particles per block: a block's coordinates stay in cache while every camera is computed on
them."""

CAMERA_PARAMETERS = 21
"""Columns of the packed camera table (``pack_cameras``)."""


def pack_cameras(
    rotation: FloatArray,
    translation_m: FloatArray,
    focal_px: FloatArray,
    principal_point_px: FloatArray,
    distortion: FloatArray,
) -> FloatArray:
    """``(C, 21)`` C-contiguous rows R (row-major 9), t (3), fx, fy, cx, cy, k1, k2, p1, p2, k3:
    the one table the kernels read a camera from."""
    cameras = rotation.shape[0]
    table = np.ascontiguousarray(
        np.concatenate(
            [
                rotation.reshape(cameras, 9),
                translation_m,
                focal_px,
                principal_point_px,
                distortion,
            ],
            axis=1,
        ),
        dtype=float,
    )
    assert table.shape == (cameras, CAMERA_PARAMETERS)
    return table


@inline_kernel
def _distort(
    a: float, b: float, k1: float, k2: float, p1: float, p2: float, k3: float
) -> tuple[float, float]:
    """Brown-Conrady distortion of normalised coordinates (a, b) = (x/z, y/z)."""
    r2 = a * a + b * b
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    ab2 = 2.0 * a * b
    xd = a * radial + p1 * ab2 + p2 * (r2 + 2.0 * a * a)
    yd = b * radial + p1 * (r2 + 2.0 * b * b) + p2 * ab2
    return xd, yd


@inline_kernel
def _distortion_jacobian(
    a: float, b: float, k1: float, k2: float, p1: float, p2: float, k3: float
) -> tuple[float, float, float]:
    """d(x_d, y_d)/d(a, b) of ``_distort``: (dx_d/da, dx_d/db = dy_d/da, dy_d/db), with
    r^2 = a^2 + b^2, radial = 1 + k1 r^2 + k2 r^4 + k3 r^6 and
    slope = d radial / d(r^2) x 2 = 2 (k1 + 2 k2 r^2 + 3 k3 r^4)::

        dx_d/da = radial + a^2 slope + 2 p1 b + 6 p2 a
        dx_d/db = a b slope + 2 p1 a + 2 p2 b
        dy_d/db = radial + b^2 slope + 6 p1 b + 2 p2 a
    """
    r2 = a * a + b * b
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    slope = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))
    dxa = radial + a * a * slope + 2.0 * p1 * b + 6.0 * p2 * a
    dxb = a * b * slope + 2.0 * p1 * a + 2.0 * p2 * b
    dyb = radial + b * b * slope + 6.0 * p1 * b + 2.0 * p2 * a
    return dxa, dxb, dyb


@kernel
def accumulate_log_likelihood(
    positions_m: FloatArray,
    measured_px: FloatArray,
    cameras: FloatArray,
    scale: FloatArray,
    out: FloatArray,
) -> None:
    """Fill ``out`` ``(N, M)`` with sum_c scale_c |z_mc - h_c(x_nm)|^2 over the cameras whose
    centroid ``measured_px[m, c]`` is finite (scale_c = -1/(2 sigma_c^2)); -inf where a camera
    that saw the marker has the particle behind it (z_cam <= CAMERA_CLEARANCE_M).

    positions_m ``(N, M, 3)`` read in place, measured_px ``(M, C, 2)``, cameras the packed
    ``(C, 21)`` table. Block of particles by block, marker by marker, camera by camera; the
    loop over a block's particles is the vectorised one."""
    n, markers, _ = positions_m.shape
    count = cameras.shape[0]
    x, y, z = np.empty(PARTICLE_BLOCK), np.empty(PARTICLE_BLOCK), np.empty(PARTICLE_BLOCK)
    total = np.empty(PARTICLE_BLOCK)
    clearance = CAMERA_CLEARANCE_M
    for start in range(0, n, PARTICLE_BLOCK):
        size = min(PARTICLE_BLOCK, n - start)
        for m in range(markers):
            for i in range(size):
                x[i] = positions_m[start + i, m, 0]
                y[i] = positions_m[start + i, m, 1]
                z[i] = positions_m[start + i, m, 2]
                total[i] = 0.0
            for c in range(count):
                u, v = measured_px[m, c, 0], measured_px[m, c, 1]
                if math.isnan(u) or math.isnan(v):
                    continue
                row = cameras[c]
                r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
                    row[0], row[1], row[2], row[3], row[4], row[5], row[6], row[7], row[8]
                )
                t0, t1, t2 = row[9], row[10], row[11]
                fx, fy = row[12], row[13]
                ou, ov = row[14] - u, row[15] - v  # c_x - u, c_y - v
                k1, k2, p1, p2, k3 = row[16], row[17], row[18], row[19], row[20]
                k = scale[c]
                if k1 == 0.0 and k2 == 0.0 and p1 == 0.0 and p2 == 0.0 and k3 == 0.0:
                    # no distortion (the lab presets): (a', b') = (a, b), a third of the work
                    for i in range(size):
                        xc = r00 * x[i] + r01 * y[i] + r02 * z[i] + t0
                        yc = r10 * x[i] + r11 * y[i] + r12 * z[i] + t1
                        zc = r20 * x[i] + r21 * y[i] + r22 * z[i] + t2
                        inv = 1.0 / zc
                        du = fx * (xc * inv) + ou
                        dv = fy * (yc * inv) + ov
                        term = k * (du * du + dv * dv)
                        total[i] += term if zc > clearance else -np.inf
                    continue
                for i in range(size):
                    xc = r00 * x[i] + r01 * y[i] + r02 * z[i] + t0
                    yc = r10 * x[i] + r11 * y[i] + r12 * z[i] + t1
                    zc = r20 * x[i] + r21 * y[i] + r22 * z[i] + t2
                    inv = 1.0 / zc
                    xd, yd = _distort(xc * inv, yc * inv, k1, k2, p1, p2, k3)
                    du = fx * xd + ou
                    dv = fy * yd + ov
                    term = k * (du * du + dv * dv)
                    total[i] += term if zc > clearance else -np.inf
            for i in range(size):
                out[start + i, m] = total[i]


@kernel
def linearize_points(
    points_m: FloatArray,
    measured_px: FloatArray,
    cameras: FloatArray,
    jacobian: FloatArray,
    residual: FloatArray,
) -> None:
    """The Jacobian dh_c/dx into ``jacobian`` ``(N, M, C, 2, 3)`` and the residual z - h_c(x)
    into ``residual`` ``(N, M, C, 2)`` at points ``(N, M, 3)``, marker m's centroids
    ``measured_px[m]`` ``(M, C, 2)`` (NaN: not seen; the residual is NaN there):
    ``PinholeCamera.jacobian`` and ``project`` in one compiled pass (the linearised proposal
    calls it every frame). Both NaN where the point is not in front of the camera
    (z_cam <= CAMERA_CLEARANCE_M)."""
    n, markers, _ = points_m.shape
    ncam = cameras.shape[0]
    clearance = CAMERA_CLEARANCE_M
    for i in range(n):
        for m in range(markers):
            x, y, z = points_m[i, m, 0], points_m[i, m, 1], points_m[i, m, 2]
            for c in range(ncam):
                row = cameras[c]
                xc = row[0] * x + row[1] * y + row[2] * z + row[9]
                yc = row[3] * x + row[4] * y + row[5] * z + row[10]
                zc = row[6] * x + row[7] * y + row[8] * z + row[11]
                if not zc > clearance:
                    for k in range(2):
                        residual[i, m, c, k] = np.nan
                        for j in range(3):
                            jacobian[i, m, c, k, j] = np.nan
                    continue
                fx, fy, cx, cy = row[12], row[13], row[14], row[15]
                k1, k2, p1, p2, k3 = row[16], row[17], row[18], row[19], row[20]
                iz = 1.0 / zc
                a, b = xc * iz, yc * iz
                xd, yd = _distort(a, b, k1, k2, p1, p2, k3)
                residual[i, m, c, 0] = measured_px[m, c, 0] - (fx * xd + cx)
                residual[i, m, c, 1] = measured_px[m, c, 1] - (fy * yd + cy)
                dxa, dxb, dyb = _distortion_jacobian(a, b, k1, k2, p1, p2, k3)
                su, sv = fx * iz, fy * iz
                e0, e1, e2 = su * dxa, su * dxb, -su * (dxa * a + dxb * b)
                h0, h1, h2 = sv * dxb, sv * dyb, -sv * (dxb * a + dyb * b)
                for j in range(3):
                    jacobian[i, m, c, 0, j] = e0 * row[j] + e1 * row[3 + j] + e2 * row[6 + j]
                    jacobian[i, m, c, 1, j] = h0 * row[j] + h1 * row[3 + j] + h2 * row[6 + j]


@inline_kernel
def _undistort(
    u: float, v: float, row: FloatArray, iterations: int
) -> tuple[float, float]:
    """OpenCV's fixed point for the normalised coordinates of pixel (u, v) (``undistort``)."""
    fx, fy, cx, cy = row[12], row[13], row[14], row[15]
    k1, k2, p1, p2, k3 = row[16], row[17], row[18], row[19], row[20]
    a0, b0 = (u - cx) / fx, (v - cy) / fy
    if k1 == 0.0 and k2 == 0.0 and p1 == 0.0 and p2 == 0.0 and k3 == 0.0:
        return a0, b0  # every iteration would return (a0, b0)
    a, b = a0, b0
    for _ in range(iterations):
        r2 = a * a + b * b
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        if radial < 0.0:
            return a0, b0
        inverse = 1.0 / radial
        ab2 = 2.0 * a * b
        a_next = (a0 - (p1 * ab2 + p2 * (r2 + 2.0 * a * a))) * inverse
        b = (b0 - (p1 * (r2 + 2.0 * b * b) + p2 * ab2)) * inverse
        a = a_next
    return a, b


@inline_kernel
def _solve_symmetric(
    s00: float, s01: float, s02: float, s11: float, s12: float, s22: float,
    g0: float, g1: float, g2: float, relative: float,
) -> tuple[bool, float, float, float, float, float, float, float, float, float, float]:
    """(regular, x, S^-1 upper triangle) of the symmetric 3 x 3 system S x = g by cofactors;
    regular: det S > ``relative`` trace(S)^3 (as ``engine.sensors.pinhole._regular``)."""
    c00 = s11 * s22 - s12 * s12
    c01 = s02 * s12 - s01 * s22
    c02 = s01 * s12 - s02 * s11
    c11 = s00 * s22 - s02 * s02
    c12 = s01 * s02 - s00 * s12
    c22 = s00 * s11 - s01 * s01
    det = s00 * c00 + s01 * c01 + s02 * c02
    trace = s00 + s11 + s22
    if not det > relative * trace * trace * trace:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    inv = 1.0 / det
    i00, i01, i02, i11, i12, i22 = c00 * inv, c01 * inv, c02 * inv, c11 * inv, c12 * inv, c22 * inv
    x0 = i00 * g0 + i01 * g1 + i02 * g2
    x1 = i01 * g0 + i11 * g1 + i12 * g2
    x2 = i02 * g0 + i12 * g1 + i22 * g2
    return True, x0, x1, x2, i00, i01, i02, i11, i12, i22, det


@kernel
def triangulate_points(
    measured_px: FloatArray,
    cameras: FloatArray,
    inverse_std: FloatArray,
    undistort_iterations: int,
    gauss_newton_steps: int,
    tolerance_m: float,
    relative: float,
    points_out: FloatArray,
    covariance_out: FloatArray,
) -> None:
    """Triangulate each of P points from its centroids ``measured_px`` ``(P, C, 2)`` (NaN: not
    seen) into ``points_out`` ``(P, 3)`` and ``covariance_out`` ``(P, 3, 3)``: undistortion,
    the DLT's 3 x 3 normal equations, Gauss-Newton on the whitened reprojection error (at most
    ``gauss_newton_steps``, until a step is shorter than ``tolerance_m``)
    (``engine.sensors.pinhole.PinholeCamera.triangulate_with_covariance`` gives the maths).
    NaN points where fewer than 2 cameras saw or the DLT is singular; NaN covariance also where
    the final normal matrix is (fewer than 2 cameras in front of the point)."""
    count, ncam, _ = measured_px.shape
    clearance = CAMERA_CLEARANCE_M
    converged2 = tolerance_m * tolerance_m
    for p in range(count):
        for i in range(3):
            points_out[p, i] = np.nan
            for j in range(3):
                covariance_out[p, i, j] = np.nan
        seen = 0
        s00 = s01 = s02 = s11 = s12 = s22 = g0 = g1 = g2 = 0.0
        for c in range(ncam):
            u, v = measured_px[p, c, 0], measured_px[p, c, 1]
            if math.isnan(u) or math.isnan(v):
                continue
            seen += 1
            row = cameras[c]
            a, b = _undistort(u, v, row, undistort_iterations)
            for coordinate in range(2):
                n = a if coordinate == 0 else b
                base = 3 * coordinate  # P^1 or P^2: rotation rows 0 or 1
                q0 = n * row[6] - row[base]
                q1 = n * row[7] - row[base + 1]
                q2 = n * row[8] - row[base + 2]
                q3 = n * row[11] - row[9 + coordinate]
                s00 += q0 * q0
                s01 += q0 * q1
                s02 += q0 * q2
                s11 += q1 * q1
                s12 += q1 * q2
                s22 += q2 * q2
                g0 -= q0 * q3
                g1 -= q1 * q3
                g2 -= q2 * q3
        if seen < 2:
            continue
        regular, x, y, z, _, _, _, _, _, _, _ = _solve_symmetric(
            s00, s01, s02, s11, s12, s22, g0, g1, g2, relative
        )
        if not regular:
            continue
        ok = False
        i00 = i01 = i02 = i11 = i12 = i22 = 0.0
        for iteration in range(gauss_newton_steps + 1):
            used = 0
            s00 = s01 = s02 = s11 = s12 = s22 = g0 = g1 = g2 = 0.0
            for c in range(ncam):
                u, v = measured_px[p, c, 0], measured_px[p, c, 1]
                if math.isnan(u) or math.isnan(v):
                    continue
                row = cameras[c]
                xc = row[0] * x + row[1] * y + row[2] * z + row[9]
                yc = row[3] * x + row[4] * y + row[5] * z + row[10]
                zc = row[6] * x + row[7] * y + row[8] * z + row[11]
                if not zc > clearance:
                    continue
                used += 1
                w = inverse_std[c]
                fx, fy, cx, cy = row[12], row[13], row[14], row[15]
                k1, k2, p1, p2, k3 = row[16], row[17], row[18], row[19], row[20]
                iz = 1.0 / zc
                a, b = xc * iz, yc * iz
                xd, yd = _distort(a, b, k1, k2, p1, p2, k3)
                ru = (u - (fx * xd + cx)) * w
                rv = (v - (fy * yd + cy)) * w
                dxa, dxb, dyb = _distortion_jacobian(a, b, k1, k2, p1, p2, k3)
                # d(u, v)/d(x_cam), whitened: rows (e0, e1, e2), (h0, h1, h2)
                su, sv = fx * w * iz, fy * w * iz
                e0, e1, e2 = su * dxa, su * dxb, -su * (dxa * a + dxb * b)
                h0, h1, h2 = sv * dxb, sv * dyb, -sv * (dxb * a + dyb * b)
                # times R: d(u, v)/dx
                j0 = e0 * row[0] + e1 * row[3] + e2 * row[6]
                j1 = e0 * row[1] + e1 * row[4] + e2 * row[7]
                j2 = e0 * row[2] + e1 * row[5] + e2 * row[8]
                l0 = h0 * row[0] + h1 * row[3] + h2 * row[6]
                l1 = h0 * row[1] + h1 * row[4] + h2 * row[7]
                l2 = h0 * row[2] + h1 * row[5] + h2 * row[8]
                s00 += j0 * j0 + l0 * l0
                s01 += j0 * j1 + l0 * l1
                s02 += j0 * j2 + l0 * l2
                s11 += j1 * j1 + l1 * l1
                s12 += j1 * j2 + l1 * l2
                s22 += j2 * j2 + l2 * l2
                g0 += j0 * ru + l0 * rv
                g1 += j1 * ru + l1 * rv
                g2 += j2 * ru + l2 * rv
            ok, d0, d1, d2, i00, i01, i02, i11, i12, i22, _ = _solve_symmetric(
                s00, s01, s02, s11, s12, s22, g0, g1, g2, relative
            )
            ok = ok and used >= 2
            if iteration == gauss_newton_steps or not ok:
                break
            x, y, z = x + d0, y + d1, z + d2
            if d0 * d0 + d1 * d1 + d2 * d2 < converged2:
                break  # H^-1 of a point within the tolerance of x serves as its covariance
        points_out[p, 0], points_out[p, 1], points_out[p, 2] = x, y, z
        if ok:
            covariance_out[p, 0, 0], covariance_out[p, 1, 1] = i00, i11
            covariance_out[p, 2, 2] = i22
            covariance_out[p, 0, 1] = covariance_out[p, 1, 0] = i01
            covariance_out[p, 0, 2] = covariance_out[p, 2, 0] = i02
            covariance_out[p, 1, 2] = covariance_out[p, 2, 1] = i12
