"""The decision rule for the Kalman family's 3D default motion noise (README, 3D capture:
"Motion noise selected by the data"): ``motion_noise`` 'selected' (now with the integrated
Ornstein-Uhlenbeck candidates, ``engine.motion_selection``) against the fixed random walk.

Prints tables (never asserts). Run: ``python bench/bench_motion_decision.py [gait] [random[=SEED]]``
(default both; gait-lab needs ``MOCAP_REALDATA_DIR``):

- ``gait``: gait-lab, seed 0, kf / ekf / iekf / ukf, filtered and + rts, each at 'selected'
  and 'fixed': markers pooled ERM, RMSE, max, P(<= 5 mm), P(<= 20 mm), worst-marker RMSE (mm),
  the selection. Rule (1): every selected row max <= 4 m and ERM <= 1.2 x its fixed row.
- ``random``: the 10 seeded random lab scenes of ``bench_3d_methods.random_scenes``, worst-
  marker RMSE mm of triangulate + spline and ekf / ukf (+ rts) at 'selected'. Rule (3): each
  + rts <= 1.1 x triangulate + spline.

Rule (2), the occluded lab's single-camera worst marker: ``bench_single_camera.py
--selected-only``. Both 'selected' and 'fixed' are explicit, so the table does not depend on
which of them is the default (``engine.spec.SELECTED_3D_METHODS``).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_3d_methods import _selected, gait_row, random_scenes, run_spec, single_camera_row


def gait() -> None:
    print("-- gait-lab (seed 0): markers pooled, mm")
    rows = [("triangulate + spline", {"method": "triangulate", "gap_fill": "spline"})]
    for method in ("kf", "ekf", "iekf", "ukf"):
        for smoother in ("none", "rts"):
            for noise in ("selected", "fixed"):
                label = f"{method}{' + rts' if smoother == 'rts' else ''}, {noise}"
                rows.append((label, {"method": method, "smoother": smoother,
                                     "motion_noise": noise}))
    for label, fields in rows:
        result = run_spec({"preset": "gait-lab"}, fields)
        r = gait_row(label, result)
        print(f"{label:<24} ERM {r['erm_mm']:8.1f} RMSE {r['rmse_mm']:8.1f} max "
              f"{r['max_mm']:8.1f} P5 {r['p5']:.3f} P20 {r['p20']:.3f} worst "
              f"{r['worst_rmse_mm']:8.1f}  {_selected(result)}", flush=True)


def random(seed: int = 2026) -> None:
    columns = [("triangulate+spline", {"method": "triangulate", "gap_fill": "spline"})] + [
        (f"{m}{'+rts' if s == 'rts' else ''}", {"method": m, "smoother": s,
                                                "motion_noise": "selected"})
        for m in ("kf", "ekf", "ukf") for s in ("none", "rts")]
    smoothed = [i for i, (label, _) in enumerate(columns) if label.endswith("+rts")]
    print(f"-- random lab scenes (seed {seed}): worst-marker RMSE mm, motion_noise selected")
    print("scene | " + " | ".join(c for c, _ in columns) + " | selected | "
          + " | ".join(f"{columns[i][0]} / tri" for i in smoothed))
    for item in random_scenes(seed=seed):
        values, chosen = [], "-"
        for label, fields in columns:
            result = run_spec(item["scene"], fields)
            values.append(single_camera_row("", result)["worst_rmse_mm"])
            if label == "ekf":
                chosen = _selected(result)
        print(f"{item['label']} | " + " | ".join(f"{v:.2f}" for v in values)
              + f" | {chosen} | " + " | ".join(f"{values[i] / values[0]:.2f}" for i in smoothed),
              flush=True)


if __name__ == "__main__":
    # "random=SEED" draws other scenes (2027: the scenes measured once after the Ornstein-
    # Uhlenbeck prior was fixed, never used to choose anything)
    sections = sys.argv[1:] or ["gait", "random"]
    for name in sections:
        section, _, seed = name.partition("=")
        if section == "random":
            random(int(seed or 2026))
        else:
            {"gait": gait}[section]()
