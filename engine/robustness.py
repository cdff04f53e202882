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
import sys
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


ROBUSTNESS_SCENE_SEED = 20261215
"""Seed of the study's scenes, drawn once the method was fixed (the method was developed on
scenes of seed 1)."""
ROBUSTNESS_SCENES = 20
TUNED_GRID: list[dict[str, float]] = [
    {
        "accel_noise_m_s2": accel,
        "angular_accel_noise_rad_s2": angular,
        "prior_angular_velocity_std_rad_s": spin,
    }
    for accel in (50.0, 150.0, 400.0, 1000.0)
    for angular, spin in ((20.0, 2.0), (60.0, 16.0))
]
"""The hand-tuned fixed-noise settings tried on every scene (including the spec's defaults 150,
20, 2); the best is "tuned"."""
DIVERGED_FACTOR = 5.0
"""A fixed-noise run diverged when its worst-marker ERM exceeds this times the tuned one."""


def _run(scene: dict[str, Any], filt: dict[str, Any], seed: int) -> Any:
    from engine.run import run
    from engine.spec import RunSpec

    return run(RunSpec.model_validate({"scene": scene, "filter": filt, "seed": seed}))


def worst_erm_mm(estimates_m: FloatArray, truth_m: FloatArray) -> float:
    """Worst marker's mean Euclidean error over the frames, mm."""
    errors = np.linalg.norm(estimates_m - truth_m, axis=-1) * 1000
    return float(np.nanmean(errors, axis=0).max())


def bearings_only_scene(scene: dict[str, Any], bearings_rad: FloatArray) -> dict[str, Any]:
    """The scene's cameras and measured bearings as a recording without truth."""
    return {
        "cameras": scene["cameras"],
        "frame_period_s": scene["frame_period_s"],
        "noise_std_rad": scene["noise_std_rad"],
        "recording": {
            "bearings_rad": [
                [[None if math.isnan(z) else float(z) for z in row] for row in frame]
                for frame in bearings_rad
            ]
        },
    }


def robustness_row(drawn: RobustnessScene, particles: int, seed: int) -> dict[str, Any]:
    """Every run of one scene (see the module docstring) and the issue's ratios."""
    base = {"method": "rigid", "particles": particles}
    grid = []
    for setting in TUNED_GRID:
        result = _run(drawn.scene, {**base, "rigid_noise": "fixed", **setting}, seed)
        grid.append(
            (
                worst_erm_mm(result.arrays["estimates_m"], drawn.truth_m),
                result.summary["inconsistent_frame_count"],
                setting,
            )
        )
    tuned_mm, _, tuned = min(grid, key=lambda g: g[0])
    runs = {}
    for name, filt in [
        ("default", base),
        ("fixed", {**base, "rigid_noise": "fixed"}),
        ("adaptive", {**base, "rigid_noise": "adaptive"}),
        ("bootstrap", {"method": "bootstrap", "particles": particles}),
    ]:
        runs[name] = _run(drawn.scene, filt, seed)
    worst = {k: worst_erm_mm(r.arrays["estimates_m"], drawn.truth_m) for k, r in runs.items()}
    recording = bearings_only_scene(drawn.scene, runs["default"].arrays["bearings_rad"])
    learned = _run(recording, base, seed)
    given = _run(recording, {**base, "prior_mean_m": drawn.truth_m[0].tolist()}, seed)
    learned_mm = worst_erm_mm(learned.arrays["estimates_m"], drawn.truth_m)
    given_mm = worst_erm_mm(given.arrays["estimates_m"], drawn.truth_m)
    # Every fixed-noise run of the grid (it holds the spec's default setting, the "fixed" run).
    diverged = [(mm, flagged) for mm, flagged, _ in grid if mm > DIVERGED_FACTOR * tuned_mm]
    fixed_default_mm = worst["fixed"]
    return {
        "scene": drawn.name,
        "markers": int(drawn.truth_m.shape[1]),
        "peak_accel_m_s2": drawn.peak_accel_m_s2,
        "spin_rad_s": drawn.spin_rad_s,
        "tuned_mm": tuned_mm,
        "tuned_setting": tuned,
        "default_mm": worst["default"],
        "default_over_tuned": worst["default"] / tuned_mm,
        "adaptive_mm": worst["adaptive"],
        "adaptive_over_tuned": worst["adaptive"] / tuned_mm,
        "fixed_default_mm": fixed_default_mm,
        "bootstrap_mm": worst["bootstrap"],
        "default_over_bootstrap": worst["default"] / worst["bootstrap"],
        "bearings_only_learned_mm": learned_mm,
        "bearings_only_true_layout_mm": given_mm,
        "learned_over_true_layout": learned_mm / given_mm,
        "diverged_fixed_runs": len(diverged),
        "diverged_flagged": sum(1 for _, flagged in diverged if flagged > 0),
        "default_inconsistent_frames": runs["default"].summary["inconsistent_frame_count"],
        "default_runtime_s": runs["default"].summary["filter_runtime_s"],
        "fixed_runtime_s": runs["fixed"].summary["filter_runtime_s"],
    }


def robustness_study(
    scenes: int = ROBUSTNESS_SCENES,
    particles: int = 2000,
    seed: int = 0,
    progress: Any = None,
) -> list[dict[str, Any]]:
    """One row per scene of ``robustness_scenes(scenes, ROBUSTNESS_SCENE_SEED + seed)``."""
    rows = []
    drawn = robustness_scenes(scenes, ROBUSTNESS_SCENE_SEED + seed)
    for i, scene in enumerate(drawn):
        rows.append(robustness_row(scene, particles, seed))
        if progress is not None:
            progress(i + 1, len(drawn))
    return rows


def robustness_report(rows: list[dict[str, Any]]) -> list[str]:
    """The table and the issue's targets, as lines."""
    lines = [
        "scene | tuned mm | default mm (x tuned) | fixed default mm | bootstrap mm | "
        "bearings-only learned / true layout mm | diverged fixed runs flagged",
    ]
    for r in rows:
        lines.append(
            f"{r['scene']} | {r['tuned_mm']:.1f} | {r['default_mm']:.1f} "
            f"({r['default_over_tuned']:.2f}x) | {r['fixed_default_mm']:.1f} | "
            f"{r['bootstrap_mm']:.1f} | {r['bearings_only_learned_mm']:.1f} / "
            f"{r['bearings_only_true_layout_mm']:.1f} ({r['learned_over_true_layout']:.2f}x) | "
            f"{r['diverged_flagged']}/{r['diverged_fixed_runs']}"
        )
    ratio = [r["default_over_tuned"] for r in rows]
    boot = [r["default_over_bootstrap"] for r in rows]
    layout = [r["learned_over_true_layout"] for r in rows]
    diverged = sum(r["diverged_fixed_runs"] for r in rows)
    flagged = sum(r["diverged_flagged"] for r in rows)
    time_ratio = float(np.median([r["default_runtime_s"] / r["fixed_runtime_s"] for r in rows]))
    lines += [
        f"default / tuned: max {max(ratio):.2f}x, median {np.median(ratio):.2f}x; "
        f"scenes within 1.3x: {sum(x <= 1.3 for x in ratio)}/{len(rows)}",
        f"default / bootstrap: max {max(boot):.2f}x; scenes not worse: "
        f"{sum(x <= 1.0 for x in boot)}/{len(rows)}",
        f"bearings-only learned / true layout: max {max(layout):.2f}x, median "
        f"{np.median(layout):.2f}x; scenes within 1.3x: {sum(x <= 1.3 for x in layout)}/"
        f"{len(rows)}",
        f"diverged fixed-noise runs (ERM > {DIVERGED_FACTOR:.0f}x tuned) flagged inconsistent: "
        f"{flagged}/{diverged}",
        f"wall time default / fixed rigid: median {time_ratio:.2f}x",
    ]
    return lines


ROBUSTNESS_STUDY = "robustness"
"""Its name under ``python -m engine study``."""


def robustness_command(args: Any) -> int:
    """``python -m engine study robustness [--repeats SCENES] [--particles N] [--seed S]
    [--json PATH] [--quiet]``: the study, its table and the issue's targets."""
    import json

    scenes = ROBUSTNESS_SCENES if args.repeats is None else args.repeats
    print(
        f"study robustness: rigid filter on {scenes} random unseen scenes (seed "
        f"{ROBUSTNESS_SCENE_SEED + args.seed}), {args.particles} particles"
    )
    rows = robustness_study(
        scenes,
        args.particles,
        args.seed,
        progress=None
        if args.quiet
        else lambda done, total: print(f"scene {done}/{total}", file=sys.stderr, flush=True),
    )
    for line in robustness_report(rows):
        print(line)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"study": ROBUSTNESS_STUDY, "rows": rows}, f, indent=1)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m engine.robustness [--scenes N] [--particles N] [--seed S] [--json PATH]``."""
    import argparse
    import json

    parser = argparse.ArgumentParser(prog="python -m engine.robustness")
    parser.add_argument("--scenes", type=int, default=ROBUSTNESS_SCENES)
    parser.add_argument("--particles", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="PATH")
    args = parser.parse_args(argv)
    rows = robustness_study(
        args.scenes,
        args.particles,
        args.seed,
        progress=lambda done, total: print(f"scene {done}/{total}", flush=True),
    )
    for line in robustness_report(rows):
        print(line)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"study": "robustness", "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
