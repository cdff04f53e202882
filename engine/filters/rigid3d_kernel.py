"""The compiled per-frame linearisation of the 3D rigid filter (``engine.filters.rigid3d``).

For every active marker m and camera c that saw it (and that the point is in front of), the
pinhole projection h_c(x_m) and its Jacobian J_c (``engine.sensors.pinhole``: OpenCV's model
with Brown-Conrady distortion, the same formulas as ``PinholeCamera.project`` / ``jacobian``),
accumulated into the marker's point information and gradient

    I_m = sum_c J_c^T J_c / sigma_c^2,   g_m = sum_c J_c^T (z_c - h_c(x_m)) / sigma_c^2,

and nu^T W nu. One pass over M x C, no (M, C, 2, 3) temporaries: the numpy path
(``sensor.project`` + ``sensor.jacobian`` + einsum) costs the filter about a third of its time.
Camera rows are ``engine.sensors.pinhole_kernel.pack_cameras``' table.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from engine.compiled import kernel
from engine.geometry import FloatArray


@kernel
def point_information(
    world: FloatArray,
    measured: FloatArray,
    active: NDArray[np.bool_],
    table: FloatArray,
    inverse_variance: FloatArray,
    clearance_m: float,
    info: FloatArray,
    grad: FloatArray,
    seen: NDArray[np.bool_],
) -> float:
    """Fill I_m ``info`` ``(M, 3, 3)``, g_m ``grad`` ``(M, 3)`` and ``seen`` ``(M, C)`` (the
    cameras used) for points ``world`` ``(M, 3)`` and centroids ``measured`` ``(M, C, 2)``
    (NaN: not seen); returns nu^T W nu."""
    markers, cameras = measured.shape[0], measured.shape[1]
    square = 0.0
    for m in range(markers):
        for i in range(3):
            grad[m, i] = 0.0
            for j in range(3):
                info[m, i, j] = 0.0
        for c in range(cameras):
            seen[m, c] = False
            u_meas, v_meas = measured[m, c, 0], measured[m, c, 1]
            if not active[m] or np.isnan(u_meas) or np.isnan(v_meas):
                continue
            row = table[c]
            x, y, z = world[m, 0], world[m, 1], world[m, 2]
            xc = row[0] * x + row[1] * y + row[2] * z + row[9]
            yc = row[3] * x + row[4] * y + row[5] * z + row[10]
            zc = row[6] * x + row[7] * y + row[8] * z + row[11]
            if not zc > clearance_m:
                continue
            seen[m, c] = True
            fx, fy, cx, cy = row[12], row[13], row[14], row[15]
            k1, k2, p1, p2, k3 = row[16], row[17], row[18], row[19], row[20]
            inverse = 1.0 / zc
            a, b = xc * inverse, yc * inverse
            r2 = a * a + b * b
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            ab2 = 2.0 * a * b
            xd = a * radial + p1 * ab2 + p2 * (r2 + 2.0 * a * a)
            yd = b * radial + p1 * (r2 + 2.0 * b * b) + p2 * ab2
            du = u_meas - (fx * xd + cx)
            dv = v_meas - (fy * yd + cy)
            slope = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))
            dxa = radial + a * a * slope + 2.0 * p1 * b + 6.0 * p2 * a
            dxb = a * b * slope + 2.0 * p1 * a + 2.0 * p2 * b
            dya = a * b * slope + 2.0 * p1 * a + 2.0 * p2 * b
            dyb = radial + b * b * slope + 6.0 * p1 * b + 2.0 * p2 * a
            # d(u, v)/d(x_cam), then times R: rows ju, jv of J_c (2 x 3)
            cu0, cu1 = fx * dxa * inverse, fx * dxb * inverse
            cu2 = -fx * (dxa * a + dxb * b) * inverse
            cv0, cv1 = fy * dya * inverse, fy * dyb * inverse
            cv2 = -fy * (dya * a + dyb * b) * inverse
            w = inverse_variance[c]
            ju = np.empty(3)
            jv = np.empty(3)
            for k in range(3):
                ju[k] = cu0 * row[k] + cu1 * row[3 + k] + cu2 * row[6 + k]
                jv[k] = cv0 * row[k] + cv1 * row[3 + k] + cv2 * row[6 + k]
            for i in range(3):
                grad[m, i] += w * (ju[i] * du + jv[i] * dv)
                for j in range(3):
                    info[m, i, j] += w * (ju[i] * ju[j] + jv[i] * jv[j])
            square += w * (du * du + dv * dv)
    return square
