"""The reference scenes of the thesis, exactly (the tests pin them against shared fixtures).

``seed-cube``: the 2.1 m cube on the reference path, 201 frames, 5 cameras on a 15 m circle from
90 degrees, three segment obstacles, noise pi/180. Variants drop obstacles, add cameras, or swap
the obstacles for a corridor of two walls. The 3D presets (``lab-8-cams``,
``lab-8-cams-occluded``, ``seed-cube-3d``, ``gait-lab``) are ``engine.presets3d``'s.
"""

from __future__ import annotations

import math
from typing import Any

from engine.errors import SpecError
from engine.presets3d import PRESET_DESCRIPTIONS_3D, PRESETS_3D

Segment = tuple[tuple[float, float], tuple[float, float]]

CAMERA_CIRCLE_RADIUS_M = 15.0
SEED_OBSTACLES_M: list[Segment] = [
    ((-3.5, 4.0), (3.5, 4.0)),
    ((-3.5, -4.0), (3.5, -4.0)),
    ((8.0, -7.0), (8.0, -2.5)),
]
CORRIDOR_WALLS_M: list[Segment] = [((-6.0, 3.4), (6.0, 3.4)), ((-6.0, -3.4), (6.0, -3.4))]


def ring_cameras(count: int, radius_m: float = CAMERA_CIRCLE_RADIUS_M) -> list[dict[str, Any]]:
    """``count`` cameras evenly spaced on a circle, the first at 90 degrees, counter-clockwise."""
    angles = [math.pi / 2 + 2 * math.pi * j / count for j in range(count)]
    return [{"position_m": (radius_m * math.cos(a), radius_m * math.sin(a))} for a in angles]


def _scene(cameras: int, obstacles: list[Segment]) -> dict[str, Any]:
    return {
        "cameras": ring_cameras(cameras),
        "obstacles": [{"start_m": a, "end_m": b} for a, b in obstacles],
        "body": {"kind": "cube", "edge_m": 2.1},
        "motion": {"kind": "reference"},
        "frames": 201,
        "frame_period_s": 1 / 200,
        "noise_std_rad": math.pi / 180,
    }


PLANAR_PRESETS: dict[str, dict[str, Any]] = {
    "seed-cube": _scene(5, SEED_OBSTACLES_M),
    "seed-cube-1-obstacle": _scene(5, SEED_OBSTACLES_M[:1]),
    "seed-cube-2-obstacles": _scene(5, SEED_OBSTACLES_M[:2]),
    "seed-cube-6-cams": _scene(6, SEED_OBSTACLES_M),
    "seed-cube-7-cams": _scene(7, SEED_OBSTACLES_M),
    "corridor-5-cams": _scene(5, CORRIDOR_WALLS_M),
    "corridor-6-cams": _scene(6, CORRIDOR_WALLS_M),
    "corridor-7-cams": _scene(7, CORRIDOR_WALLS_M),
}
"""The planar presets (pinned against ``../shared/fixtures``)."""

_THESIS = "2.1 m cube on the thesis' path, 201 frames at 200 Hz, noise pi/180 rad"
PRESETS: dict[str, str] = {
    "seed-cube": f"The thesis' scene: {_THESIS}, 5 cameras on a 15 m circle, 3 segment "
    "obstacles.",
    "seed-cube-1-obstacle": f"seed-cube with its first obstacle only ({_THESIS}).",
    "seed-cube-2-obstacles": f"seed-cube with its first two obstacles ({_THESIS}).",
    "seed-cube-6-cams": f"seed-cube with 6 cameras on the circle ({_THESIS}).",
    "seed-cube-7-cams": f"seed-cube with 7 cameras on the circle ({_THESIS}).",
    "corridor-5-cams": f"A corridor of two 12 m walls, 5 cameras ({_THESIS}).",
    "corridor-6-cams": f"A corridor of two 12 m walls, 6 cameras ({_THESIS}).",
    "corridor-7-cams": f"A corridor of two 12 m walls, 7 cameras ({_THESIS}).",
    **PRESET_DESCRIPTIONS_3D,
}
"""Every preset's name and a one-line description (``python -m engine presets``)."""


def preset_scene(name: object) -> dict[str, Any]:
    """A fresh copy of a preset's scene, as the JSON a client would send."""
    if not isinstance(name, str) or name not in PRESETS:
        raise SpecError(
            "scene.preset", f"unknown preset {name!r}; expected one of {sorted(PRESETS)}"
        )
    if name in PRESETS_3D:
        return PRESETS_3D[name]()
    scene = PLANAR_PRESETS[name]
    return {**scene, "cameras": [dict(c) for c in scene["cameras"]]}
