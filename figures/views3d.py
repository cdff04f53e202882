"""Geometry the 3D views draw (report figures and the dashboard's room and camera views).

Pure numpy on what a built scene holds (``engine.scene.Scene`` with a pinhole sensor and
``engine.occluders.Occluders3D``): the JavaScript never re-implements a projection, it draws
these arrays.

- **Frustum** of camera c at depth d: the image corners ``(u, v)`` in
  ``(0, 0), (w, 0), (w, h), (0, h)`` back-projected without distortion, ``x_cam = d ((u - cx) /
  fx, (v - cy) / fy, 1)``, to the world ``x = R^T (x_cam - t)``: ``(C, 4, 3)`` beside the
  centres ``(C, 3)``.
- **Box edges**: a box (centre b, size s, yaw psi) has corners ``b + R(psi) (+-s/2)``; its 12
  edges as ``(12, 2, 3)`` segments.
- **Camera view** of camera c at frame k: the measured centroids ``(M, 2)`` (NaN = not seen),
  the projections ``sensor.project`` of the truth and of the estimate ``(M, 2)`` and whether
  the marker was seen, occluded or out of view for that camera.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from engine.geometry import FloatArray
from engine.scene import Scene

Arrays = dict[str, np.ndarray]
FRUSTUM_DEPTH_M = 0.6
"""Depth at which the dashboard and the figures draw a camera's image rectangle (m)."""

_UNIT_CORNERS = np.array(
    [[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)], dtype=float
)
_BOX_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8)
              if np.count_nonzero(_UNIT_CORNERS[a] != _UNIT_CORNERS[b]) == 1]


def is_pinhole(scene: Scene) -> bool:
    """Whether the scene's cameras are pinhole cameras (a 3D scene)."""
    return getattr(scene.sensor, "kind", None) == "pinhole"


def frustum_corners_m(scene: Scene, depth_m: float = FRUSTUM_DEPTH_M) -> FloatArray:
    """``(C, 4, 3)`` world positions of each camera's image corners at ``depth_m`` (module
    docstring); corners in the order (0, 0), (w, 0), (w, h), (0, h)."""
    sensor: Any = scene.sensor
    width, height = sensor.image_size_px[:, 0], sensor.image_size_px[:, 1]
    zero = np.zeros_like(width)
    u = np.stack([zero, width, width, zero], axis=1)  # (C, 4)
    v = np.stack([zero, zero, height, height], axis=1)
    fx, fy = sensor.focal_px[:, :1], sensor.focal_px[:, 1:]
    cx, cy = sensor.principal_point_px[:, :1], sensor.principal_point_px[:, 1:]
    camera = depth_m * np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)
    shifted = camera - sensor.translation_m[:, None, :]
    return np.ascontiguousarray(np.einsum("cji,ckj->cki", sensor.rotation, shifted))


def box_edges_m(scene: Scene) -> FloatArray:
    """``(K * 12, 2, 3)`` the edges of the scene's boxes (none for a planar scene)."""
    occluders: Any = scene.occluders
    centres = np.asarray(getattr(occluders, "box_centre_m", np.zeros((0, 3))))
    if centres.shape[0] == 0:
        return np.zeros((0, 2, 3))
    sizes, yaws = occluders.box_size_m, occluders.box_yaw_rad
    c, s = np.cos(yaws), np.sin(yaws)
    rotation = np.zeros((len(yaws), 3, 3))
    rotation[:, 0, 0], rotation[:, 0, 1], rotation[:, 1, 0], rotation[:, 1, 1] = c, -s, s, c
    rotation[:, 2, 2] = 1.0
    corners = centres[:, None, :] + np.einsum(
        "kij,kvj->kvi", rotation, _UNIT_CORNERS[None] * sizes[:, None, :])
    edges = np.stack([corners[:, [a, b]] for a, b in _BOX_EDGES], axis=1)  # (K, 12, 2, 3)
    return np.ascontiguousarray(edges.reshape(-1, 2, 3))


def polygons_m(scene: Scene) -> list[FloatArray]:
    """The scene's polygons, each ``(V, 3)`` (none for a planar scene)."""
    occluders: Any = scene.occluders
    counts = np.asarray(getattr(occluders, "polygon_vertex_counts", np.zeros(0)), dtype=int)
    return [np.ascontiguousarray(occluders.polygon_vertices_m[p, :n])
            for p, n in enumerate(counts)]


def occluders_json(scene: Scene) -> dict[str, Any]:
    """Boxes (centre, size, yaw and their edges) and polygons of a 3D scene, for the page."""
    occluders: Any = scene.occluders
    centres = np.asarray(getattr(occluders, "box_centre_m", np.zeros((0, 3))))
    return {
        "boxes": [
            {"centre_m": np.ascontiguousarray(centres[k]),
             "size_m": np.ascontiguousarray(occluders.box_size_m[k]),
             "yaw_rad": float(occluders.box_yaw_rad[k])}
            for k in range(centres.shape[0])
        ],
        "box_edges_m": box_edges_m(scene),
        "polygons_m": polygons_m(scene),
    }


def cameras_json(scene: Scene) -> dict[str, Any]:
    """The pinhole cameras as the page draws them: centres, frusta, image sizes, intrinsics."""
    sensor: Any = scene.sensor
    return {
        "positions_m": np.ascontiguousarray(sensor.positions_m),
        "frustum_m": frustum_corners_m(scene),
        "frustum_depth_m": FRUSTUM_DEPTH_M,
        "image_size_px": sensor.image_size_px,
        "focal_px": sensor.focal_px,
        "principal_point_px": sensor.principal_point_px,
        "rotation": sensor.rotation,
        "translation_m": sensor.translation_m,
        "noise_std_px": sensor.noise_std_px,
    }


def camera_view(scene: Scene, arrays: Arrays, camera: int, frame: int) -> dict[str, Any]:
    """What camera ``camera`` saw at ``frame`` (module docstring): ``measured_px``,
    ``truth_px``, ``estimate_px`` ``(M, 2)`` (NaN where none / behind the camera),
    ``seen``, ``occluded`` ``(M,)`` and the image size."""
    sensor: Any = scene.sensor
    truth = arrays["truth_m"][frame]
    estimate = arrays["estimates_m"][frame]
    measured = arrays.get("centroids_px")
    seen = arrays["visible"][frame, :, camera].astype(bool)
    occluded = arrays["occluded"][frame, :, camera].astype(bool) if "occluded" in arrays \
        else np.zeros_like(seen)
    measured_px = (measured[frame, :, camera] if measured is not None
                   else np.full((truth.shape[0], 2), np.nan))
    contiguous = np.ascontiguousarray  # rows of bigger arrays, served as JSON
    return {
        "camera": camera,
        "frame": frame,
        "image_size_px": contiguous(sensor.image_size_px[camera]),
        "noise_std_px": float(sensor.noise_std_px[camera]),
        "measured_px": contiguous(measured_px),
        "truth_px": contiguous(sensor.project(truth)[:, camera]),
        "estimate_px": contiguous(sensor.project(estimate)[:, camera]),
        "seen": contiguous(seen),
        "occluded": contiguous(occluded),
    }
