"""Figures of one run: the scene, trajectories, error series, occlusion chronogram, ESS.

Arrays follow ``engine.result.ARRAY_AXES`` (T frames, M markers, C cameras). Long runs are
thinned for drawing only (at most ``MAX_POINTS`` frames per line).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from engine.result import ran_particles
from engine.scene import Scene, build_scene
from engine.spec import RunSpec
from engine.summary import RunSummary
from figures.views3d import (
    box_edges_m,
    camera_view,
    frustum_corners_m,
    is_pinhole,
    polygons_m,
)

Arrays = dict[str, np.ndarray]
MAX_POINTS = 2000
REPORT_SIZE_IN = (8.0, 4.5)
UNOBSERVABLE_COLOUR = "#7b1fa2"
"""Purple: the geometric observability check (the dashboard's chronogram uses it too)."""


def _thin(frames: int) -> np.ndarray:
    step = max(1, int(np.ceil(frames / MAX_POINTS)))
    return np.arange(0, frames, step)


def _colours(markers: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if markers <= 10 else "turbo"]
    return [cmap(i % 10 if markers <= 10 else i / max(1, markers - 1)) for i in range(markers)]


def scene_figure(spec: RunSpec, arrays: Arrays, summary: RunSummary) -> Figure:
    """Cameras, obstacles, true and estimated marker paths (the thesis' fig. 4.5 / 4.10); a 3D
    scene as its three orthographic views and a 3D axes view (``scene_figure_3d``)."""
    scene = build_scene(spec.scene)
    if scene.dimension == 3:
        return scene_figure_3d(scene, arrays, summary)
    truth, estimates = arrays["truth_m"], arrays["estimates_m"]
    keep = _thin(truth.shape[0])
    figure = Figure(figsize=(7.5, 6.5))
    ax = figure.subplots()
    for start, end in scene.obstacles_m:
        ax.plot(*np.stack([start, end]).T, color="black", linewidth=3, solid_capstyle="round")
    ax.scatter(
        scene.cameras_m[:, 0],
        scene.cameras_m[:, 1],
        marker="s",
        s=60,
        color="tab:red",
        label="cameras",
        zorder=3,
    )
    for c, (x, y) in enumerate(scene.cameras_m, start=1):
        ax.annotate(f"C{c}", (x, y), textcoords="offset points", xytext=(5, 5))
    colours = _colours(truth.shape[1])
    for m in range(truth.shape[1]):
        ax.plot(
            truth[keep, m, 0],
            truth[keep, m, 1],
            color=colours[m],
            linewidth=1.2,
            label="truth" if m == 0 else None,
        )
        ax.plot(
            estimates[keep, m, 0],
            estimates[keep, m, 1],
            color=colours[m],
            linewidth=0.8,
            linestyle="--",
            label="estimate" if m == 0 else None,
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        f"Scene: {scene.cameras} cameras, {len(scene.obstacles_m)} obstacles, "
        f"{summary.method or ''}"
    )
    ax.legend(loc="upper right", fontsize="small")
    ax.grid(alpha=0.3)
    return figure


ORTHOGRAPHIC_VIEWS = (("top", 0, 1), ("front", 0, 2), ("side", 1, 2))
"""The three orthographic views of a 3D scene: name and the two world axes drawn."""
_AXIS_NAMES = ("x", "y", "z")


def scene_figure_3d(scene: Scene, arrays: Arrays, summary: RunSummary) -> Figure:
    """A 3D scene: top (x, y), front (x, z) and side (y, z) orthographic views and a 3D axes
    view, each with the cameras, their image rectangles (frusta at ``FRUSTUM_DEPTH_M``), the
    occluders (box edges, polygon outlines), true (solid) and estimated (dashed) paths."""
    truth, estimates = arrays["truth_m"], arrays["estimates_m"]
    keep = _thin(truth.shape[0])
    cameras, frusta = scene.cameras_m, frustum_corners_m(scene)
    edges, polygons = box_edges_m(scene), polygons_m(scene)
    colours = _colours(truth.shape[1])
    figure = Figure(figsize=(11.0, 9.5))
    grid = figure.add_gridspec(2, 2)
    views: list[tuple[Any, tuple[int, ...]]] = [
        (figure.add_subplot(grid[i // 2, i % 2]), (a, b))
        for i, (_, a, b) in enumerate(ORTHOGRAPHIC_VIEWS)
    ]
    views.append((figure.add_subplot(grid[1, 1], projection="3d"), (0, 1, 2)))
    for ax, dims in views:
        for edge in edges:
            ax.plot(*(edge[:, d] for d in dims), color="black", linewidth=1.0)
        for polygon in polygons:
            closed = np.vstack([polygon, polygon[:1]])
            ax.plot(*(closed[:, d] for d in dims), color="black", linewidth=2.0)
        for c, corners in enumerate(frusta):
            rectangle = np.vstack([corners, corners[:1]])
            ax.plot(*(rectangle[:, d] for d in dims), color="tab:red", linewidth=0.6)
            for corner in corners:
                ray = np.stack([cameras[c], corner])
                ax.plot(*(ray[:, d] for d in dims), color="tab:red", linewidth=0.4, alpha=0.6)
        ax.scatter(*(cameras[:, d] for d in dims), marker="s", s=40, color="tab:red",
                   label="cameras", zorder=3)
        for m in range(truth.shape[1]):
            ax.plot(*(truth[keep, m, d] for d in dims), color=colours[m], linewidth=1.2,
                    label="truth" if m == 0 else None)
            ax.plot(*(estimates[keep, m, d] for d in dims), color=colours[m], linewidth=0.8,
                    linestyle="--", label="estimate" if m == 0 else None)
        ax.set_xlabel(f"{_AXIS_NAMES[dims[0]]} (m)")
        ax.set_ylabel(f"{_AXIS_NAMES[dims[1]]} (m)")
        ax.grid(alpha=0.3)
        if len(dims) == 2:
            ax.set_aspect("equal", adjustable="datalim")
        else:
            ax.set_zlabel("z (m)")
            top = max(float(np.nanmax(cameras[:, 2])), 1.0)
            ax.set_zlim(0.0, top)
            ax.set_box_aspect((*np.ptp(cameras[:, :2], axis=0) + 1e-9, top))
    for (ax, _), (name, a, b) in zip(views, ORTHOGRAPHIC_VIEWS, strict=False):
        for c, position in enumerate(cameras, start=1):
            ax.annotate(f"C{c}", (position[a], position[b]), textcoords="offset points",
                        xytext=(4, 4), fontsize="small")
        ax.set_title(f"{name} view ({_AXIS_NAMES[a]}, {_AXIS_NAMES[b]})")
    views[0][0].set_title(
        f"Scene: {scene.cameras} cameras, {len(edges) // 12} boxes, {len(polygons)} "
        f"polygons, {summary.method or ''} -- top view (x, y)")
    views[3][0].set_title("3D view")
    views[0][0].legend(loc="upper right", fontsize="small")
    return figure


UNSEEN_GREY, OUT_OF_VIEW_GREY = "0.62", "0.82"
"""Camera views: a marker the camera did not see (occluded; out of view or behind), drawn
dashed so that it is told apart from a palette's own grey."""


def camera_figure(
    spec: RunSpec, arrays: Arrays, summary: RunSummary, camera: int, frame: int
) -> Figure:
    """What camera ``camera`` (0-based) saw at ``frame``: its image rectangle (pixels, v down as
    in the image), the measured centroids with their noise circle (3 sigma), the projections
    of the truth (circles) and of the estimate (crosses), markers the camera did not see
    greyed and dashed (occluded: grey, out of view: light grey). Raises ValueError on a
    planar scene or an index out of range."""
    scene = build_scene(spec.scene)
    if not is_pinhole(scene):
        raise ValueError("camera views need pinhole cameras (a 3D scene)")
    if not 0 <= camera < scene.cameras:
        raise ValueError(f"camera must be in 0..{scene.cameras - 1}, got {camera}")
    if not 0 <= frame < arrays["truth_m"].shape[0]:
        raise ValueError(f"frame must be in 0..{arrays['truth_m'].shape[0] - 1}, got {frame}")
    view = camera_view(scene, arrays, camera, frame)
    width, height = (float(v) for v in view["image_size_px"])
    markers = view["truth_px"].shape[0]
    colours = _colours(markers)
    figure = Figure(figsize=(8.0, 8.0 * height / width + 0.8))
    ax = figure.subplots()
    ax.add_patch(Rectangle((0, 0), width, height, fill=False, edgecolor="black", linewidth=1.5))
    for m in range(markers):
        seen, occluded = bool(view["seen"][m]), bool(view["occluded"][m])
        colour = colours[m] if seen else (UNSEEN_GREY if occluded else OUT_OF_VIEW_GREY)
        truth_px, estimate_px = view["truth_px"][m], view["estimate_px"][m]
        measured_px = view["measured_px"][m]
        if np.all(np.isfinite(truth_px)):
            ax.scatter(truth_px[0], truth_px[1], s=40, facecolors="none", edgecolors=colour,
                       linestyles="solid" if seen else "dashed",
                       label="truth projection" if m == 0 else None)
            ax.annotate(f"M{m + 1}", tuple(truth_px), textcoords="offset points", xytext=(6, 6),
                        color=colour, fontsize="small")
        if np.all(np.isfinite(estimate_px)):
            ax.scatter(estimate_px[0], estimate_px[1], s=40, marker="x", color=colour,
                       label="estimate projection" if m == 0 else None)
        if np.all(np.isfinite(measured_px)):
            ax.scatter(measured_px[0], measured_px[1], s=12, color=colour, marker="o",
                       label="measured centroid" if m == 0 else None)
            ax.add_patch(Circle(tuple(measured_px), 3 * view["noise_std_px"], fill=False,
                                edgecolor=colour, linewidth=0.5))
    ax.set_xlim(-0.05 * width, 1.05 * width)
    ax.set_ylim(1.05 * height, -0.05 * height)  # image rows grow downwards
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title(f"Camera C{camera + 1} at frame {frame}: {int(view['seen'].sum())} of "
                 f"{markers} markers seen, {int(view['occluded'].sum())} occluded (grey)")
    ax.legend(loc="lower right", fontsize="small")
    ax.grid(alpha=0.2)
    return figure


def trajectories_figure(spec: RunSpec, arrays: Arrays, summary: RunSummary) -> Figure:
    """x and y (and z in 3D) of every marker over frames, truth (solid) against estimate
    (dashed)."""
    truth, estimates = arrays["truth_m"], arrays["estimates_m"]
    keep = _thin(truth.shape[0])
    dimension = truth.shape[2]
    figure = Figure(figsize=(REPORT_SIZE_IN[0], 6.0 if dimension == 2 else 8.0))
    axes: Any = figure.subplots(dimension, 1, sharex=True)
    colours = _colours(truth.shape[1])
    for i, (ax, name) in enumerate(zip(axes, ("x", "y", "z")[:dimension], strict=True)):
        for m in range(truth.shape[1]):
            ax.plot(
                keep,
                truth[keep, m, i],
                color=colours[m],
                linewidth=1.0,
                label=f"M{m + 1}" if i == 0 and truth.shape[1] <= 12 else None,
            )
            ax.plot(keep, estimates[keep, m, i], color=colours[m], linewidth=0.8, linestyle="--")
        ax.set_ylabel(f"{name} (m)")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("frame")
    axes[0].set_title("Trajectories: truth (solid) and estimate (dashed)")
    if truth.shape[1] <= 12:
        axes[0].legend(ncol=min(8, truth.shape[1]), fontsize="small", loc="upper left")
    return figure


def _marker_series(values: np.ndarray) -> tuple[Figure, Any]:
    """A report-size figure with one line per marker of a ``(T, M)`` series (thinned)."""
    keep = _thin(values.shape[0])
    figure = Figure(figsize=REPORT_SIZE_IN)
    ax = figure.subplots()
    colours = _colours(values.shape[1])
    for m in range(values.shape[1]):
        label = f"M{m + 1}" if values.shape[1] <= 12 else None
        ax.plot(keep, values[keep, m], color=colours[m], linewidth=0.9, label=label)
    return figure, ax


def errors_figure(spec: RunSpec, arrays: Arrays, summary: RunSummary) -> Figure:
    """Per-marker Euclidean error over frames with the first radius (the thesis' 4.21-4.30)."""
    radius = float(summary.radii_mm[0])
    figure, ax = _marker_series(arrays["errors_mm"])
    ax.axhline(radius, color="black", linestyle=":", label=f"{radius:g} mm")
    ax.set_xlabel("frame")
    ax.set_ylabel("error (mm)")
    ax.set_title("Estimation error per marker")
    ax.legend(ncol=5, fontsize="small")
    ax.grid(alpha=0.3)
    return figure


def chronogram_figure(spec: RunSpec, arrays: Arrays, summary: RunSummary) -> Figure:
    """Markers x frames, shade = cameras not seeing the marker (the thesis' 4.7, 4.29), with
    both 2-camera checks marked distinctly: the frames breaking the thesis' count check (red
    triangles, top row), the frames where some marker is not observable (purple ticks, second
    row: no two seeing cameras' lines of sight cross at ``min_crossing_angle_deg``) and, with
    the ``observable`` array, each marker's unobservable stretches hatched in purple; in 3D
    the cells seen by exactly one camera (teal squares: the marker is only on a ray)."""
    not_seeing = arrays["cameras_not_seeing"].astype(float)
    cameras = arrays["visible"].shape[2]
    frames, markers = not_seeing.shape
    figure = Figure(figsize=REPORT_SIZE_IN)
    ax = figure.subplots()
    image = ax.imshow(
        not_seeing.T,
        aspect="auto",
        interpolation="nearest",
        cmap="YlOrBr",
        vmin=0,
        vmax=cameras,
        origin="lower",
        extent=(-0.5, frames - 0.5, 0.5, markers + 0.5),
    )
    broken = summary.hypothesis_violations
    if broken:
        ax.scatter(
            broken,
            np.full(len(broken), 1.085),
            transform=ax.get_xaxis_transform(),  # x in frames, y above the axes
            marker="v",
            color="tab:red",
            s=12,
            clip_on=False,
            label="count check broken: < 2 cameras see a marker",
        )
    unobservable = summary.observability_violations or []
    if unobservable:
        ax.scatter(
            unobservable,
            np.full(len(unobservable), 1.03),
            transform=ax.get_xaxis_transform(),
            marker="|",
            color=UNOBSERVABLE_COLOUR,
            s=30,
            clip_on=False,
            label="not observable: no 2 lines of sight cross at >= "
            f"{summary.min_crossing_angle_deg or 0:g} deg",
        )
    observable = arrays.get("observable")
    if observable is not None:
        labelled = False
        for m in range(markers):
            runs = _runs(~observable[:, m])
            if not runs:
                continue
            ax.broken_barh(
                [(start - 0.5, length) for start, length in runs],
                (m + 0.55, 0.9),
                facecolors="none",
                edgecolors=UNOBSERVABLE_COLOUR,
                hatch="////",
                linewidth=0.6,
                label=None if labelled else "marker not observable (hatched)",
            )
            labelled = True
    truth = arrays.get("truth_m")
    if truth is not None and truth.shape[-1] == 3:  # 3D: cells seen by exactly one camera
        frame_index, marker_index = np.nonzero(cameras - not_seeing == 1)
        if frame_index.size:
            ax.scatter(frame_index, marker_index + 1, marker="s", s=6, color=SINGLE_CAMERA_COLOUR,
                       linewidths=0, label="seen by one camera only (a ray, no triangulation)")
    ax.set_xlim(-0.5, frames - 0.5)
    ax.set_ylim(0.5, markers + 0.5)  # the check rows sit above the axes (clip_on=False)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(
            loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, fontsize="small",
            frameon=False,
        )
    colorbar = figure.colorbar(image, ax=ax)
    colorbar.set_label("cameras not seeing the marker")
    ax.set_xlabel("frame")
    ax.set_ylabel("marker")
    ax.set_title("Occlusion chronogram and the 2-camera checks", pad=30)
    return figure


SINGLE_CAMERA_COLOUR = "#00838f"
"""Teal: a 3D marker seen by exactly one camera (the dashboard's chronogram uses it too)."""


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of each stretch of True in a 1-D boolean array."""
    padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return [(int(a), int(b - a)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def ess_figure(spec: RunSpec, arrays: Arrays, summary: RunSummary) -> Figure:
    """Effective sample size per marker over frames; a method that ran no particles (the
    summary's mean_ess null: ``engine.result.ran_particles``) has none: the figure says so."""
    if not ran_particles(summary) or np.isnan(arrays["ess"]).all():
        figure = Figure(figsize=REPORT_SIZE_IN)
        ax = figure.subplots()
        ax.set_axis_off()
        ax.text(0.5, 0.5, f"no ESS: {summary.method or 'the method'} ran no particles here",
                ha="center", va="center", transform=ax.transAxes)
        ax.set_title("ESS")
        return figure
    figure, ax = _marker_series(arrays["ess"])
    ax.set_yscale("log")
    ax.set_xlabel("frame")
    ax.set_ylabel("effective sample size")
    ax.set_title(f"ESS ({summary.particles or '?'} particles)")
    ax.legend(ncol=5, fontsize="small")
    ax.grid(alpha=0.3, which="both")
    return figure


RunFigure = Callable[[RunSpec, Arrays, RunSummary], Figure]
"""A figure of a run: its spec, its arrays and its typed summary (``engine.summary``)."""

RUN_FIGURES: dict[str, RunFigure] = {
    "scene": scene_figure,
    "trajectories": trajectories_figure,
    "errors": errors_figure,
    "chronogram": chronogram_figure,
    "ess": ess_figure,
}
