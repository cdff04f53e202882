"""Every method on the 3D presets (issue 13's numbers), through ``engine.run.run`` with the
RunSpec defaults of a 3D scene (every per-marker method: ``engine.spec.MOTION_MODEL_3D``, a
random walk of ``RANDOM_WALK_SPEED_3D_M_S * frame_period_s`` per frame; the Kalman family's
``motion_noise`` 'selected' was the default when the README's Kalman rows were measured and is
opt-in for iekf, ``engine.spec.SELECTED_3D_METHODS``: its rows with the noise explicit are
``bench_motion_decision.py``'s; rows marked 'fixed' name the random walk explicitly).

Prints tables (never asserts). Run: ``python bench/bench_3d_methods.py [SECTION ...]`` with
sections ``lab`` (lab-8-cams: worst-marker RMSE, RMSE / PCRB worst marker, median ESS / N,
filter wall s), ``occluded`` (lab-8-cams-occluded: worst-marker RMSE over the run and on the
frames where a marker is seen by exactly one camera, pooled over markers and worst marker),
``gait`` (gait-lab: ERM, RMSE, P(<= 5 mm), P(<= 20 mm), max, markers pooled; worst marker's
RMSE) and ``random`` (the default on seeded random scenes of the lab with and without the
panels: figure-eights, lines and random walks at 0.5 - 3 m/s; the Kalman family's selected
model) and ``evaluators`` (the motion selection by its two evaluators, ``kf`` and ``ekf``: the
level each chooses and its cost). Default: all. ``--rows REGEX``: only the lab / occluded /
gait rows whose label matches.

Wall times are the filter's (and smoother's) ``*_runtime_s`` of one run in a process that ran
the configuration once before (compilation excluded). RMSE / PCRB: each marker's RMSE over
its bound under the filter's own motion model (``engine.pcrb``), worst marker; a reference
curve on the presets' smooth paths, not a strict bound.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.presets3d import lab_8_cams, lab_8_cams_occluded
from engine.run import run
from engine.spec import RunSpec

Row = dict[str, Any]
ROWS = re.compile("")
"""Only the lab / occluded / gait rows whose label this matches (``--rows``)."""

LAB_METHODS: list[tuple[str, dict[str, Any]]] = [
    ("bootstrap (proposal bootstrap) 5000", {"method": "bootstrap", "proposal": "bootstrap",
                                             "particles": 5000}),
    ("bootstrap (linearized) 500", {"method": "bootstrap", "particles": 500}),
    ("bootstrap (linearized) 5000", {"method": "bootstrap", "particles": 5000}),
    ("bootstrap (linearized) 500 + ffbsi", {"method": "bootstrap", "particles": 500,
                                            "smoother": "ffbsi"}),
    ("bootstrap (linearized) 500, fixed random walk", {"method": "bootstrap", "particles": 500,
                                                       "motion_noise": "fixed"}),
    ("bootstrap (linearized) 5000, fixed random walk", {"method": "bootstrap",
                                                        "particles": 5000,
                                                        "motion_noise": "fixed"}),
    ("sis 500", {"method": "sis", "particles": 500}),
    ("regularized 500", {"method": "regularized", "particles": 500}),
    ("kf", {"method": "kf"}),
    ("ekf", {"method": "ekf"}),
    ("ekf + rts", {"method": "ekf", "smoother": "rts"}),
    ("ekf, motion_noise fixed (random walk)", {"method": "ekf", "motion_noise": "fixed"}),
    ("ukf, motion_noise fixed (random walk)", {"method": "ukf", "motion_noise": "fixed"}),
    ("iekf", {"method": "iekf"}),
    ("iekf + rts", {"method": "iekf", "smoother": "rts"}),
    ("ukf", {"method": "ukf"}),
    ("ukf + rts", {"method": "ukf", "smoother": "rts"}),
    ("rigid", {"method": "rigid"}),
    ("rigid + rts", {"method": "rigid", "smoother": "rts"}),
    ("triangulate", {"method": "triangulate"}),
    ("triangulate + spline", {"method": "triangulate", "gap_fill": "spline"}),
]
OCCLUDED_METHODS: list[tuple[str, dict[str, Any]]] = [
    ("triangulate + spline", {"method": "triangulate", "gap_fill": "spline"}),
    ("ekf", {"method": "ekf"}),
    ("iekf", {"method": "iekf"}),
    ("ukf", {"method": "ukf"}),
    ("ekf + rts", {"method": "ekf", "smoother": "rts"}),
    ("iekf + rts", {"method": "iekf", "smoother": "rts"}),
    ("ukf + rts", {"method": "ukf", "smoother": "rts"}),
    ("ekf, fixed random walk", {"method": "ekf", "motion_noise": "fixed"}),
    ("ukf + rts, fixed random walk", {"method": "ukf", "smoother": "rts",
                                      "motion_noise": "fixed"}),
    ("bootstrap (linearized) 500 + ffbsi", {"method": "bootstrap", "particles": 500,
                                            "smoother": "ffbsi"}),
    ("bootstrap (linearized) 500 + ffbsi, fixed random walk",
     {"method": "bootstrap", "particles": 500, "smoother": "ffbsi", "motion_noise": "fixed"}),
    ("rigid + rts (layout learned)", {"method": "rigid",
                                          "smoother": "rts", "rigid_layout": "learned"}),
    ("iekf + rts, constant velocity 30 m/s^2", {"method": "iekf", "smoother": "rts",
                                                "motion_model": "constant_velocity",
                                                "accel_noise_m_s2": 30.0}),
]
GAIT_METHODS = [
    (label, fields) for label, fields in LAB_METHODS
    if not label.startswith("bootstrap (proposal bootstrap)")
]


def run_spec(scene: dict[str, Any], fields: dict[str, Any], seed: int = 0,
             warm: bool = False) -> Any:
    """One run (after an untimed warm-up run on 20 frames when ``warm``)."""
    if warm:
        run(RunSpec.model_validate({"scene": {**scene, "frames": 20}, "filter": fields,
                                    "seed": seed}))
    return run(RunSpec.model_validate({"scene": scene, "filter": fields, "seed": seed}))


def _estimate_errors(result: Any) -> np.ndarray:
    """Errors (T, M) mm of the smoothed estimates where there are any, else the filter's."""
    arrays = result.arrays
    return np.asarray(arrays.get("smoothed_errors_mm", arrays["errors_mm"]), dtype=float)


def _rmse(err: np.ndarray) -> np.ndarray:
    return np.sqrt(np.nanmean(err ** 2, axis=0))


def lab_row(label: str, result: Any) -> Row:
    """Worst-marker RMSE, RMSE / PCRB (worst marker), median ESS / N, wall s."""
    arrays, summary = result.arrays, result.summary
    err = _estimate_errors(result)
    rmse = _rmse(err)
    bound_key = "pcrb_smoothed_rmse_mm" if "smoothed_errors_mm" in arrays else "pcrb_rmse_mm"
    bound = np.sqrt(np.nanmean(np.asarray(arrays[bound_key], dtype=float) ** 2, axis=0))
    wall = summary["filter_runtime_s"] + (summary.get("smoother_runtime_s") or 0.0)
    return {"label": label, "worst_rmse_mm": float(np.max(rmse)),
            "ratio": float(np.max(rmse / bound)), "ess_over_n": float("nan"),
            "wall_s": float(wall)}


def single_camera_row(label: str, result: Any) -> Row:
    """Worst-marker RMSE over the run and on the frames seen by exactly one camera."""
    err = _estimate_errors(result)
    seen_by = np.asarray(result.arrays["visible"]).sum(axis=-1)
    single = seen_by == 1
    per_marker = [float(np.sqrt(np.nanmean(err[single[:, m], m] ** 2)))
                  for m in range(err.shape[1]) if single[:, m].any()]
    pooled = float(np.sqrt(np.nanmean(err[single] ** 2))) if single.any() else float("nan")
    return {"label": label, "worst_rmse_mm": float(np.max(_rmse(err))),
            "single_pooled_mm": pooled, "single_worst_mm": max(per_marker, default=float("nan")),
            "single_fraction": float(single.mean()),
            "unseen_fraction": float(np.mean(seen_by == 0))}


def gait_row(label: str, result: Any) -> Row:
    """Markers pooled: ERM (mean error), RMSE, P(<= 5 mm), P(<= 20 mm), max; worst RMSE."""
    err = _estimate_errors(result)
    valid = err[np.isfinite(err)]
    return {"label": label, "erm_mm": float(valid.mean()),
            "rmse_mm": float(np.sqrt(np.mean(valid ** 2))),
            "p5": float(np.mean(valid <= 5.0)), "p20": float(np.mean(valid <= 20.0)),
            "max_mm": float(valid.max()), "worst_rmse_mm": float(np.max(_rmse(err)))}


def _print(rows: list[Row], columns: list[tuple[str, str, str]]) -> None:
    print(" | ".join(title for _, title, _ in columns))
    for row in rows:
        print(" | ".join(format(row[key], fmt) for key, _, fmt in columns), flush=True)


def lab() -> None:
    """lab-8-cams, seed 0, every method."""
    print("-- lab-8-cams (seed 0)")
    rows = []
    for label, fields in LAB_METHODS:
        if not ROWS.search(label):
            continue
        result = run_spec({"preset": "lab-8-cams"}, fields, warm=True)
        row = lab_row(label, result)
        if fields.get("method") in ("bootstrap", "sis", "regularized"):  # 3D rigid: a Kalman
            row["ess_over_n"] = float(np.nanmedian(result.arrays["ess"]) / fields["particles"])
        rows.append(row)
        _print([row], [("label", "method", "<40"), ("worst_rmse_mm", "worst RMSE mm", ">8.3f"),
                       ("ratio", "RMSE/PCRB", ">6.2f"), ("ess_over_n", "ESS/N", ">6.3f"),
                       ("wall_s", "wall s", ">7.3f")])


def occluded(seeds: int = 1) -> None:
    """lab-8-cams-occluded: whole run and single-camera frames."""
    for seed in range(seeds):
        print(f"-- lab-8-cams-occluded (seed {seed})")
        for label, fields in OCCLUDED_METHODS:
            if not ROWS.search(label):
                continue
            row = single_camera_row(label, run_spec({"preset": "lab-8-cams-occluded"}, fields,
                                                    seed))
            _print([row], [("label", "method", "<40"),
                           ("worst_rmse_mm", "worst RMSE mm", ">8.2f"),
                           ("single_pooled_mm", "1-camera pooled mm", ">8.2f"),
                           ("single_worst_mm", "1-camera worst mm", ">8.2f"),
                           ("single_fraction", "1-camera fraction", ">6.3f")])


def gait() -> None:
    """gait-lab, every method, triangulate + spline first (the reference row)."""
    print("-- gait-lab (seed 0)")
    order = sorted(GAIT_METHODS, key=lambda item: item[0] != "triangulate + spline")
    for label, fields in order:
        if not ROWS.search(label):
            continue
        try:
            row = gait_row(label, run_spec({"preset": "gait-lab"}, fields))
        except Exception as error:  # a method that cannot run here: say so, go on
            print(f"{label}: {type(error).__name__}: {str(error)[:120]}", flush=True)
            continue
        _print([row], [("label", "method", "<40"), ("erm_mm", "ERM mm", ">8.2f"),
                       ("rmse_mm", "RMSE mm", ">8.2f"), ("p5", "P(<=5mm)", ">6.3f"),
                       ("p20", "P(<=20mm)", ">6.3f"), ("max_mm", "max mm", ">8.1f"),
                       ("worst_rmse_mm", "worst RMSE mm", ">8.2f")])


def random_scenes(count: int = 10, seed: int = 2026) -> list[dict[str, Any]]:
    """Seeded random lab scenes: figure-eights, lines and random walks at 0.5 - 3 m/s, 300
    frames at 100 Hz, alternately without and with the three panels; with them, the paths
    reach into the panels' U (x in [-0.1, 1.9] m, |y| < 0.85 m) where single cameras see."""
    rng = np.random.default_rng(seed)
    scenes = []
    for k in range(count):
        frames = 300
        base = lab_8_cams_occluded() if k % 2 else lab_8_cams()
        motion: dict[str, Any]
        speed = float(rng.uniform(0.5, 3.0))
        kind = ("figure_eight", "line", "random_walk")[k % 3]
        panels = bool(k % 2)
        if kind == "figure_eight" and panels:
            motion = {
                "kind": "figure_eight", "mean_speed_m_s": speed,
                "centre_m": (float(rng.uniform(0.0, 0.3)), float(rng.uniform(-0.1, 0.1)),
                             float(rng.uniform(0.6, 1.3))),
                "size_m": (float(rng.uniform(2.4, 3.2)), float(rng.uniform(0.6, 1.3))),
                "start_phase_rad": float(rng.uniform(0, 2 * np.pi)),
                "bob_amplitude_m": float(rng.uniform(0.0, 0.1)),
                "tilt_rad": float(rng.uniform(0.0, 0.4)),
            }
        elif kind == "figure_eight":
            motion = {
                "kind": "figure_eight", "mean_speed_m_s": speed,
                "centre_m": (float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.5, 0.5)),
                             float(rng.uniform(0.6, 1.3))),
                "size_m": (float(rng.uniform(1.0, 2.5)), float(rng.uniform(0.5, 1.5))),
                "start_phase_rad": float(rng.uniform(0, 2 * np.pi)),
                "bob_amplitude_m": float(rng.uniform(0.0, 0.1)),
                "tilt_rad": float(rng.uniform(0.0, 0.4)),
            }
        elif kind == "line":
            heading = rng.uniform(0, 2 * np.pi)
            half = 1.5  # a 3 m line inside the 4.5 m camera circle, at 100 Hz
            frames = min(300, int(100 * 2 * half / speed))
            direction = np.array([np.cos(heading), np.sin(heading), rng.uniform(-0.1, 0.1)])
            centre = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 0.9])
            if panels:  # along x into the U
                heading = rng.uniform(-0.2, 0.2)
                direction = np.array([np.cos(heading), np.sin(heading), 0.0])
                centre = np.array([0.2, rng.uniform(-0.4, 0.4), rng.uniform(0.6, 1.3)])
            motion = {"kind": "line",
                      "start_m": tuple(float(v) for v in centre - half * direction),
                      "end_m": tuple(float(v) for v in centre + half * direction),
                      "orientation": {"kind": "spin", "axis": (0.3, 0.0, 1.0),
                                      "rate_rad_s": float(rng.uniform(0.0, 3.0))}}
        else:
            motion = {"kind": "random_walk", "start_m": (1.0 if panels else 0.0, 0.0, 0.9),
                      "step_std_m": speed * 0.01 / np.sqrt(3.0),
                      "seed": int(rng.integers(1000))}
        scenes.append({"label": f"{k} {kind} {speed:.2f} m/s{' panels' if panels else ''}",
                       "scene": {**base, "motion": motion, "frames": frames}})
    return scenes


RANDOM_COLUMNS: list[tuple[str, dict[str, Any]]] = [
    ("triangulate+spline", {"method": "triangulate", "gap_fill": "spline"}),
    ("bootstrap(lin) 500", {"method": "bootstrap", "particles": 500}),
    ("bootstrap(lin) 500 fixed rw", {"method": "bootstrap", "particles": 500,
                                     "motion_noise": "fixed"}),
    ("ekf", {"method": "ekf"}),
    ("ekf+rts", {"method": "ekf", "smoother": "rts"}),
    ("ukf", {"method": "ukf"}),
    ("ukf+rts", {"method": "ukf", "smoother": "rts"}),
    ("ekf fixed rw", {"method": "ekf", "motion_noise": "fixed"}),
    ("ekf+rts fixed rw", {"method": "ekf", "smoother": "rts", "motion_noise": "fixed"}),
    ("ekf+rts const. velocity 30 m/s^2", {"method": "ekf", "smoother": "rts",
                                          "motion_model": "constant_velocity",
                                          "accel_noise_m_s2": 30.0}),
]
"""The random section's columns: the defaults (the Kalman family's selected noise), the
random walk the Kalman family had before ('fixed rw'), and constant velocity at 30 m/s^2."""


def _selected(result: Any) -> str:
    info = result.summary.get("motion_selection")
    if not info:
        return "-"
    if info["motion_model"] == "random_walk":
        return f"rw {1000 * info['level']:.3g} mm"
    if info["motion_model"] == "ornstein_uhlenbeck":
        return f"ou {info['level']:.3g} m/s tau {info['time_constant_s']:.3g} s"
    return f"cv {info['level']:.3g}"


def random_section() -> None:
    """The 3D default on the random scenes: worst-marker RMSE against triangulate + spline."""
    print("-- random lab scenes (seed 2026): worst-marker RMSE mm")
    print("scene | " + " | ".join(label for label, _ in RANDOM_COLUMNS)
          + " | selected | 1-camera frac | 0-camera frac")
    for item in random_scenes():
        values = []
        single = unseen = float("nan")
        chosen = "-"
        for label, fields in RANDOM_COLUMNS:
            try:
                result = run_spec(item["scene"], fields)
                row = single_camera_row("", result)
                values.append(f"{row['worst_rmse_mm']:.2f}")
                single, unseen = row["single_fraction"], row["unseen_fraction"]
                if label == "ekf":
                    chosen = _selected(result)
            except Exception as error:
                values.append(f"{type(error).__name__}: {str(error)[:60]}")
        print(f"{item['label']} | {' | '.join(values)} | {chosen} | {single:.3f} | "
              f"{unseen:.3f}", flush=True)


def evaluators_section() -> None:
    """The motion selection's two evaluators on the presets and the random scenes: the model
    and level each chooses and its cost against one EKF run at that model (seed 0)."""
    import time

    from engine.filters import FILTERS, FilterHooks
    from engine.measurement import simulate_capture
    from engine.motion_selection import select_motion
    from engine.run import build_problem, random_streams
    from engine.scene import build_scene

    print("-- motion selection: kf (position fixes, default) against ekf (centroids)")
    print("scene | kf choice | kf s | ekf choice | ekf s | one ekf run s")
    items = [{"label": name, "scene": {"preset": name}}
             for name in ("lab-8-cams", "lab-8-cams-occluded", "gait-lab")] + random_scenes()
    for item in items:
        spec = RunSpec.model_validate({"scene": item["scene"], "filter": {"method": "ekf"}})
        scene = build_scene(spec.scene)
        capture = simulate_capture(scene, random_streams(0)[0])
        problem = build_problem(scene, capture, spec.filter)
        cells = []
        chosen = None
        for evaluator in ("kf", "ekf"):
            selection = select_motion(problem, spec.filter, evaluator=evaluator)
            chosen = chosen or selection
            c = selection.candidates[selection.chosen]
            level = (f"rw {1000 * c.level:.3g} mm" if c.motion_model == "random_walk"
                     else f"ou {c.level:.3g} m/s tau {c.time_constant_s:.3g} s"
                     if c.motion_model == "ornstein_uhlenbeck" else f"cv {c.level:.3g}")
            cells += [level, f"{selection.runtime_s:.2f}"]
        assert chosen is not None
        started = time.perf_counter()
        FILTERS["ekf"](problem, chosen.spec, np.random.default_rng(0), FilterHooks())
        cells.append(f"{time.perf_counter() - started:.2f}")
        print(f"{item['label']} | " + " | ".join(cells), flush=True)


SECTIONS = {"random": random_section, "lab": lab, "occluded": occluded, "gait": gait,
            "evaluators": evaluators_section}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sections", nargs="*", choices=list(SECTIONS), default=[])
    parser.add_argument("--seeds", type=int, default=1, help="occluded: seeds 0 .. N-1")
    parser.add_argument("--rows", default="", help="lab / occluded / gait: only the rows whose "
                        "label matches this regular expression")
    args = parser.parse_args()
    global ROWS
    ROWS = re.compile(args.rows)
    for name in args.sections or list(SECTIONS):
        if name == "occluded":
            occluded(args.seeds)
        else:
            SECTIONS[name]()


if __name__ == "__main__":
    main()
