"""Generate the 3D presets' fixtures once: ``python tools/make_3d_fixtures.py``.

Writes ``tests/fixtures/presets3d/`` (``tests/engine/test_presets_3d.py`` pins each preset to
them):

- ``<preset>.npz``: the truth ``truth_m`` ``(T, M, 3)`` and the visibility mask ``visible``
  ``(T, M, C)`` (``engine.presets3d.preset_visibility``) packed with ``numpy.packbits``, for
  the simulated presets. ``gait-lab``'s truth is the shared recording's: it is never copied
  here, only its SHA-256.
- ``summary.json``: per preset the shapes, SHA-256 of the truth and of the mask, the fraction
  of marker-frames seen by exactly one camera and by none, the longest single-camera stretch
  per marker, and the marker-frames each camera sees.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "fixtures" / "presets3d"
COPIED_NOT = ("gait-lab",)
"""Presets whose truth is shared data (summarised, never copied)."""


def summary(truth_m: np.ndarray, visible: np.ndarray) -> dict[str, Any]:
    """The numbers a fixture pins (module docstring)."""
    from engine.occluders import single_camera_fraction

    recorded = ~np.isnan(truth_m[..., 0])
    counts = visible.sum(axis=-1)
    stats = single_camera_fraction(visible)
    return {
        "truth_shape": list(truth_m.shape),
        "visible_shape": list(visible.shape),
        "truth_sha256": hashlib.sha256(np.ascontiguousarray(truth_m).tobytes()).hexdigest(),
        "visible_sha256": hashlib.sha256(np.packbits(visible).tobytes()).hexdigest(),
        "single_camera_fraction": stats.fraction,
        "unseen_fraction": float(((counts == 0) & recorded).mean()),
        "longest_single_camera_frames": stats.longest_run_frames.tolist(),
        "visible_per_camera": visible.sum(axis=(0, 1)).tolist(),
    }


def main() -> int:
    """Write every 3D preset's fixture."""
    sys.path.insert(0, str(ROOT))
    from engine.presets3d import PRESETS_3D, preset_visibility
    from engine.spec import SceneSpec

    FIXTURES.mkdir(parents=True, exist_ok=True)
    summaries = {}
    for name in PRESETS_3D:
        truth, visible = preset_visibility(SceneSpec.model_validate({"preset": name}))
        summaries[name] = summary(truth, visible)
        if name not in COPIED_NOT:
            np.savez_compressed(
                FIXTURES / f"{name}.npz", truth_m=truth, visible=np.packbits(visible)
            )
        print(name, {k: v for k, v in summaries[name].items() if "fraction" in k})
    (FIXTURES / "summary.json").write_text(json.dumps(summaries, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
