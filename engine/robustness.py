"""Robustness study of the rigid-body filter (issue 15): random scenes nobody tuned it for.

``robustness_scenes(count, seed)`` draws scenes from a seeded Generator: a ring of 4 to 8
cameras (radius 7 to 12 m, jittered), 0 to 3 segment obstacles, a body of 3 to 20 markers
(random layout within 0.15 to 0.6 m of its centre) moving on a figure-eight (peak acceleration
50 to 400 m/s^2, a slow rotation) or spinning (up to 15 rad/s) while drifting. The truth is
given as an explicit motion (``scene`` for runs that know it) and the same bearings again as a
recording without truth (``bearings_only_scene``: the layout must be learned).

``python -m engine study robustness`` (or ``python -m engine.robustness``) runs, per scene: the
default rigid filter, the fixed-noise rigid filter over a grid of hand-tuned settings (the best
of which is "tuned"), the bootstrap filter on the same bearings, and the bearings-only runs
with the learned layout and with the true layout, and prints the issue's ratios.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from engine.geometry import FloatArray

FRAMES = 201
FRAME_PERIOD_S = 1 / 200
MAX_ACCEL_M_S2 = 400.0
MAX_SPIN_RAD_S = 15.0


@dataclass(frozen=True)
class RobustnessScene:
    """A drawn scene: its spec dict (explicit truth), the truth ``(T, M, 2)`` and what it is."""

    name: str
    scene: dict[str, Any]
    truth_m: FloatArray
    peak_accel_m_s2: float
    spin_rad_s: float


def _layout(rng: np.random.Generator, markers: int) -> FloatArray:
    """``markers`` offsets in a disc of random radius, at least radius / 4 apart."""
    radius_m = rng.uniform(0.15, 0.6)
    points: list[FloatArray] = []
    while len(points) < markers:
        p = (
            radius_m
            * math.sqrt(rng.uniform())
            * np.array([math.cos(a := rng.uniform(0, 2 * math.pi)), math.sin(a)])
        )
        if all(np.hypot(*(p - q)) > radius_m / (1 + markers / 4) for q in points):
            points.append(p)
    offsets = np.array(points)
    return offsets - offsets.mean(axis=0)


def _figure_eight(
    rng: np.random.Generator, t_s: FloatArray
) -> tuple[FloatArray, FloatArray, float, float]:
    """Centre (a sin wt, a/2 sin 2wt) with w set so the peak acceleration is the drawn one."""
    a_m = rng.uniform(1.0, 3.0)
    target = rng.uniform(50.0, MAX_ACCEL_M_S2)
    # |c''| peaks at about a w^2 sqrt(1 + 4) / ... : solve numerically on the grid below.
    w = 1.0
    for _ in range(30):
        accel = np.hypot(a_m * w**2 * np.sin(w * t_s), 2 * a_m * w**2 * np.sin(2 * w * t_s))
        w *= math.sqrt(target / accel.max())
    phase = rng.uniform(0, 2 * math.pi)
    centre = np.stack([a_m * np.sin(w * t_s + phase), a_m / 2 * np.sin(2 * (w * t_s + phase))], -1)
    rate = rng.uniform(-3.0, 3.0)
    theta = rng.uniform(0, 2 * math.pi) + rate * t_s
    return centre, theta, float(np.max(accel)), abs(rate)


def _spin(rng: np.random.Generator, t_s: FloatArray) -> tuple[FloatArray, FloatArray, float, float]:
    """A slow drift (constant velocity up to 3 m/s) while spinning at 5 to 15 rad/s."""
    start = rng.uniform(-1.5, 1.5, 2)
    velocity = rng.uniform(-3.0, 3.0, 2)
    centre = start + t_s[:, None] * velocity
    rate = rng.choice([-1.0, 1.0]) * rng.uniform(5.0, MAX_SPIN_RAD_S)
    theta = rng.uniform(0, 2 * math.pi) + rate * t_s
    return centre, theta, 0.0, abs(rate)


def _cameras(rng: np.random.Generator) -> list[dict[str, Any]]:
    count = int(rng.integers(4, 9))
    radius_m = rng.uniform(7.0, 12.0)
    start = rng.uniform(0, 2 * math.pi)
    cameras = []
    for j in range(count):
        a = start + 2 * math.pi * j / count + rng.uniform(-0.3, 0.3)
        r = radius_m * rng.uniform(0.85, 1.15)
        cameras.append({"position_m": (r * math.cos(a), r * math.sin(a))})
    return cameras


def _obstacles(rng: np.random.Generator) -> list[dict[str, Any]]:
    obstacles = []
    for _ in range(int(rng.integers(0, 4))):
        r, a = rng.uniform(4.0, 6.0), rng.uniform(0, 2 * math.pi)
        centre = np.array([r * math.cos(a), r * math.sin(a)])
        half = rng.uniform(0.3, 1.2) * np.array([-math.sin(a), math.cos(a)])
        obstacles.append(
            {"start_m": tuple(map(float, centre - half)), "end_m": tuple(map(float, centre + half))}
        )
    return obstacles


def robustness_scenes(count: int, seed: int) -> list[RobustnessScene]:
    """``count`` scenes from ``np.random.default_rng(seed)``, alternating figure-eights and
    spins."""
    rng = np.random.default_rng(seed)
    t_s: FloatArray = np.arange(FRAMES, dtype=float) * FRAME_PERIOD_S
    scenes = []
    for i in range(count):
        markers = int(rng.integers(3, 21))
        offsets = _layout(rng, markers)
        kind = "figure-eight" if i % 2 == 0 else "spin"
        path = _figure_eight if kind == "figure-eight" else _spin
        centre, theta, accel, spin = path(rng, t_s)
        cos, sin = np.cos(theta)[:, None], np.sin(theta)[:, None]
        truth = np.stack(
            [
                centre[:, None, 0] + cos * offsets[:, 0] - sin * offsets[:, 1],
                centre[:, None, 1] + sin * offsets[:, 0] + cos * offsets[:, 1],
            ],
            axis=-1,
        )
        scene = {
            "cameras": _cameras(rng),
            "obstacles": _obstacles(rng),
            "motion": {"kind": "explicit", "positions_m": truth.tolist()},
            "frames": FRAMES,
            "frame_period_s": FRAME_PERIOD_S,
            "noise_std_rad": math.pi / 180,
        }
        name = f"{i + 1:02d} {kind} M={markers} a={accel:.0f} w={spin:.1f}"
        scenes.append(RobustnessScene(name, scene, truth, accel, spin))
    return scenes
