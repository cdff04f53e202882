"""The 3D reference scenes (issue 13), as the JSON a client would send.

- ``lab-8-cams``: a lab room: 8 pinhole cameras (2048 x 1088 px, focal 1400 px, noise 0.3 px)
  at 2.6 m height on a 4.5 m circle, looking at (0, 0, 0.9) m; a rigid 8-marker cluster (the
  corners of a 0.40 x 0.30 x 0.20 m box) carried along a figure-eight (3.0 x 1.0 m, about 1.3
  m/s mean speed, heading along the path, banking 0.25 rad, a 5 cm vertical bob), 100 Hz, 400
  frames.
- ``lab-8-cams-occluded``: the same with three tall 2 x 2 m panels in a U around the +x end of
  the figure-eight (``LAB_PANELS_M``): measured (``preset_visibility``), 15.8 % of the
  marker-frames are seen by exactly one camera, in stretches of 62 to 64 frames per marker.
- ``seed-cube-3d``: the thesis' experiment in 3D: the 2.1 m cube on the thesis' path (resting
  on the floor: centre at 1.05 m), 5 pinhole cameras on the thesis' 15 m ring at 3 m height
  looking at (0, 0, 1.05), the thesis' three segment obstacles extruded to 3 m tall panels.
- ``gait-lab``: the real gait trial ``Eb015pi_markers.csv`` (26 markers, 450 frames at 50 Hz,
  its own 1.93 % missing samples) as explicit 3D truth in the 8-camera lab (moved so that its
  mean position is above the lab's centre), with marker normals pointing away from each
  segment cluster's centroid and a 75 degree visibility half-angle. The recording is read at
  build time from ``MOCAP_REALDATA_DIR`` (default ``../shared/realdata`` beside the
  repository), never copied.

``preset_visibility`` computes a 3D scene's visibility mask ``(T, M, C)`` (in view, in range,
not occluded, not facing away) from the same pure functions the simulation calls; the
fixtures under ``tests/fixtures/presets3d/`` (``tools/make_3d_fixtures.py``) pin the truth and
that mask.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from engine.body_motion import (
    marker_normals_over_time,
    marker_truth,
    self_occlusion_half_angle_deg,
)
from engine.errors import SpecError
from engine.geometry import FloatArray
from engine.occluders import Occluders3D, facing_away
from engine.poses3d import box_corners
from engine.recordings import load_marker_csv
from engine.sensors.pinhole import PinholeCamera
from engine.spec import BoxOccluderSpec, SceneSpec

REALDATA_ENV = "MOCAP_REALDATA_DIR"
"""The setting naming the folder of the real recordings (default ``DEFAULT_REALDATA_DIR``)."""
DEFAULT_REALDATA_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"
"""``../shared/realdata`` relative to the repository root."""
GAIT_TRIAL = "Eb015pi_markers.csv"

LAB_CAMERA_HEIGHT_M = 2.6
LAB_CAMERA_RADIUS_M = 4.5
LAB_TARGET_M = (0.0, 0.0, 0.9)
LAB_INTRINSICS: dict[str, Any] = {
    "image_size_px": (2048, 1088), "focal_px": 1400.0, "noise_std_px": 0.3
}
LAB_CLUSTER_SIZE_M = (0.40, 0.30, 0.20)
LAB_FIGURE_EIGHT: dict[str, Any] = {
    "kind": "figure_eight",
    "centre_m": (0.0, 0.0, 1.0),
    "size_m": (3.0, 1.0),
    "mean_speed_m_s": 1.3,
    "bob_amplitude_m": 0.05,
    "yaw_follows_path": True,
    "tilt_rad": 0.25,
}


def _panel(a: tuple[float, float], b: tuple[float, float], height_m: float) -> dict[str, Any]:
    """A vertical panel over the floor segment a-b, from z = 0 to ``height_m``."""
    return {
        "kind": "polygon",
        "vertices_m": [(*a, 0.0), (*b, 0.0), (*b, height_m), (*a, height_m)],
    }


LAB_PANELS_M: list[tuple[tuple[float, float], tuple[float, float]]] = [
    ((1.9, -1.0), (1.9, 1.0)),
    ((-0.1, 0.85), (1.9, 0.85)),
    ((-0.1, -0.85), (1.9, -0.85)),
]
"""Floor segments of the occluded lab's three 2 m tall, 2 m wide panels: a U open towards -x
around the figure-eight's +x end (behind it at x = 1.9 m and on both sides at y = +-0.85 m;
the markers pass at least 0.15 m from them)."""
LAB_PANEL_HEIGHT_M = 2.0

SEED_OBSTACLES_M = [((-3.5, 4.0), (3.5, 4.0)), ((-3.5, -4.0), (3.5, -4.0)), ((8.0, -7.0),
                                                                            (8.0, -2.5))]
"""The thesis' three segment obstacles (``engine.presets.SEED_OBSTACLES_M``)."""
SEED_PANEL_HEIGHT_M = 3.0
SEED_CAMERA_HEIGHT_M = 3.0
SEED_RING_RADIUS_M = 15.0
SEED_CUBE_CENTRE_HEIGHT_M = 1.05
SEED_INTRINSICS: dict[str, Any] = {
    "image_size_px": (2048, 1088), "focal_px": 800.0, "noise_std_px": 0.3
}
"""A wide lens (82 x 69 degrees) so that every camera sees the whole path, as the thesis'
all-round cameras did, the occluders aside."""

GAIT_HALF_ANGLE_DEG = 75.0


def ring_pinhole_cameras(
    count: int,
    radius_m: float,
    height_m: float,
    target_m: tuple[float, float, float],
    intrinsics: dict[str, Any],
    first_angle_rad: float = 0.0,
) -> list[dict[str, Any]]:
    """``count`` pinhole cameras evenly spaced on a horizontal circle about the z axis (the
    first at ``first_angle_rad``, counter-clockwise), all looking at ``target_m``."""
    angles = [first_angle_rad + 2 * math.pi * j / count for j in range(count)]
    return [
        {
            "kind": "pinhole",
            "position_m": (radius_m * math.cos(a), radius_m * math.sin(a), height_m),
            "look_at_m": target_m,
            **intrinsics,
        }
        for a in angles
    ]


def lab_cameras() -> list[dict[str, Any]]:
    """The lab's 8 cameras: 2.6 m high on a 4.5 m circle, looking at (0, 0, 0.9) m."""
    return ring_pinhole_cameras(
        8, LAB_CAMERA_RADIUS_M, LAB_CAMERA_HEIGHT_M, LAB_TARGET_M, LAB_INTRINSICS
    )


def lab_cluster() -> dict[str, Any]:
    """The rigid 8-marker cluster: the corners of a 0.40 x 0.30 x 0.20 m box."""
    offsets, _ = box_corners(LAB_CLUSTER_SIZE_M)
    return {"kind": "markers", "offsets_m": [tuple(float(v) for v in o) for o in offsets]}


def lab_8_cams() -> dict[str, Any]:
    """``lab-8-cams``."""
    return {
        "cameras": lab_cameras(),
        "body": lab_cluster(),
        "motion": dict(LAB_FIGURE_EIGHT),
        "frames": 400,
        "frame_period_s": 0.01,
        "noise_std_px": 0.3,
    }


def lab_8_cams_occluded() -> dict[str, Any]:
    """``lab-8-cams-occluded``: ``lab-8-cams`` with the three panels of ``LAB_PANELS_M``."""
    return {
        **lab_8_cams(),
        "occluders": [_panel(a, b, LAB_PANEL_HEIGHT_M) for a, b in LAB_PANELS_M],
    }


def seed_cube_3d() -> dict[str, Any]:
    """``seed-cube-3d``."""
    target = (0.0, 0.0, SEED_CUBE_CENTRE_HEIGHT_M)
    return {
        "cameras": ring_pinhole_cameras(
            5, SEED_RING_RADIUS_M, SEED_CAMERA_HEIGHT_M, target, SEED_INTRINSICS, math.pi / 2
        ),
        "occluders": [_panel(a, b, SEED_PANEL_HEIGHT_M) for a, b in SEED_OBSTACLES_M],
        "body": {"kind": "cube", "edge_m": 2.1},
        "motion": {"kind": "reference", "height_m": SEED_CUBE_CENTRE_HEIGHT_M},
        "frames": 201,
        "frame_period_s": 1 / 200,
        "noise_std_px": 0.3,
    }


def realdata_dir() -> Path:
    """The folder of the real recordings: ``$MOCAP_REALDATA_DIR``, else ``../shared/realdata``
    beside the repository."""
    configured = os.environ.get(REALDATA_ENV)
    return Path(configured) if configured else DEFAULT_REALDATA_DIR


def gait_segments(marker_names: list[str]) -> list[list[int]]:
    """1-based marker groups by segment: the names' letters without the trailing digit
    (RFT1..3 the right foot, ..., PV1..pv4 the pelvis), in order of first appearance."""
    groups: dict[str, list[int]] = {}
    for m, name in enumerate(marker_names):
        groups.setdefault(name.rstrip("0123456789").upper(), []).append(m + 1)
    return list(groups.values())


def gait_lab() -> dict[str, Any]:
    """``gait-lab``: reads ``realdata_dir() / GAIT_TRIAL`` (a SpecError naming the setting
    when it is missing)."""
    path = realdata_dir() / GAIT_TRIAL
    if not path.is_file():
        raise SpecError(
            "scene.preset", f"preset 'gait-lab' reads the gait recording {path}, which does not "
            f"exist: set {REALDATA_ENV} to the folder holding {GAIT_TRIAL}"
        )
    recording = load_marker_csv(path)
    positions = recording.positions_mm / 1000.0
    centre = np.nanmean(positions, axis=(0, 1))
    positions[..., :2] -= centre[:2]  # above the lab's centre, its floor kept
    rounded = np.round(positions, 9).tolist()
    rows = [
        [(None, None, None) if math.isnan(p[0]) else tuple(p) for p in frame] for frame in rounded
    ]
    period = float(np.median(np.diff(recording.time_s)))
    return {
        "cameras": lab_cameras(),
        "motion": {
            "kind": "explicit",
            "positions_m": rows,
            "segments": gait_segments(recording.marker_names),
            "visibility_half_angle_deg": GAIT_HALF_ANGLE_DEG,
        },
        "frame_period_s": round(period, 9),
        "noise_std_px": 0.3,
    }


PRESETS_3D = {
    "lab-8-cams": lab_8_cams,
    "lab-8-cams-occluded": lab_8_cams_occluded,
    "seed-cube-3d": seed_cube_3d,
    "gait-lab": gait_lab,
}
"""The 3D presets' builders (``engine.presets`` lists them beside the planar ones)."""


def scene_occluders(spec: SceneSpec) -> Occluders3D:
    """The scene's occluders as arrays."""
    boxes = [(o.centre_m, o.size_m, o.yaw_rad) for o in spec.occluders
             if isinstance(o, BoxOccluderSpec)]
    polygons = [o.vertices_m for o in spec.occluders if not isinstance(o, BoxOccluderSpec)]
    return Occluders3D.from_boxes_and_polygons(boxes, polygons)


def preset_visibility(spec: SceneSpec) -> tuple[FloatArray, np.ndarray]:
    """A simulated 3D scene's truth ``(T, M, 3)`` and visibility ``(T, M, C)``: the marker is
    recorded, in front of the camera and inside its image and range
    (``PinholeCamera.visible``), no occluder cuts the sight line (``Occluders3D.occluded``)
    and it does not face away (``facing_away``, with ``marker_normals_over_time``)."""
    assert spec.motion is not None and spec.dimension == 3
    truth = marker_truth(spec.body, spec.motion, spec.frames, spec.frame_period_s, 3)
    sensor = PinholeCamera.from_specs(spec.pinhole_cameras, spec.noise_std_px)
    cameras = sensor.positions_m
    visible = sensor.visible(truth) & ~scene_occluders(spec).occluded(truth, cameras)
    normals = marker_normals_over_time(spec.body, spec.motion, spec.frames, spec.frame_period_s)
    half_angle = self_occlusion_half_angle_deg(spec.body, spec.motion)
    if normals is not None and half_angle is not None:
        visible &= ~facing_away(truth, normals, cameras, half_angle)
    visible &= ~np.isnan(truth[..., :1])
    return truth, np.asarray(visible)


PRESET_DESCRIPTIONS_3D = {
    "lab-8-cams": "A lab: 8 pinhole cameras (2048 x 1088 px, focal 1400 px, 0.3 px) 2.6 m high "
    "on a 4.5 m circle; a rigid 8-marker cluster (0.40 x 0.30 x 0.20 m box corners) on a 3.0 x "
    "1.0 m figure-eight at 1.3 m/s mean speed with yaw and banking, 400 frames at 100 Hz.",
    "lab-8-cams-occluded": "lab-8-cams with three 2 x 2 m panels in a U around the +x end of "
    "the figure-eight: 15.8 % of marker-frames are seen by exactly one camera (none by no "
    "camera), in stretches of 62 to 64 frames (0.62 s) per marker.",
    "seed-cube-3d": "The thesis' experiment in 3D: the 2.1 m cube on the thesis' path, 5 pinhole "
    "cameras on the 15 m ring at 3 m height, the thesis' 3 obstacles as 3 m tall panels; 201 "
    "frames at 200 Hz.",
    "gait-lab": "The real gait trial Eb015pi (26 markers, 450 frames at 50 Hz, its 1.93 % "
    "missing samples) as 3D truth in the 8-camera lab; normals away from each segment's "
    "centroid, 75 degree visibility half-angle: of the recorded marker-frames 4.7 % are seen by "
    "one camera and 11.3 % by none (read from $MOCAP_REALDATA_DIR, default "
    "../shared/realdata).",
}
"""One line per 3D preset (``engine.presets.PRESETS``)."""
