"""3D occluders and self-occlusion against brute-force oracles (engine/occluders.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from engine.geometry import BoolArray, FloatArray
from engine.occluders import (
    Occluders3D,
    facing_away,
    polygon_plane_error,
    single_camera_fraction,
)

SAMPLES = 2000
S = (np.arange(SAMPLES) + 0.5) / SAMPLES  # sample parameters strictly inside (0, 1)
L_SHAPE_2D = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)


def _segment_samples(points: FloatArray, cameras: FloatArray) -> FloatArray:
    """(L, C, SAMPLES, 3) points of every open segment camera -> point."""
    d = points[:, None, :] - cameras
    return cameras[None, :, None, :] + S[:, None] * d[:, :, None, :]


def _box_oracle(
    points: FloatArray, cameras: FloatArray, centre: FloatArray, size: FloatArray, yaw: float
) -> tuple[BoolArray, BoolArray]:
    """Sampled hits (a sample in the closed box) and the segments too close to call (the
    deepest sample within one sample spacing of the surface: the signed distance is
    1-Lipschitz, so beyond that the samples decide)."""
    samples = _segment_samples(points, cameras)
    local = (samples - centre) @ Rotation.from_euler("z", yaw).as_matrix()  # R^T (x - b)
    excess = np.abs(local) - size / 2
    outside = np.linalg.norm(np.maximum(excess, 0.0), axis=-1)
    sdf = outside + np.minimum(excess.max(axis=-1), 0.0)  # signed distance to the box
    spacing = np.linalg.norm(points[:, None, :] - cameras, axis=-1) / SAMPLES
    hit = (sdf <= 0).any(axis=-1)
    ambiguous = np.abs(sdf.min(axis=-1)) < 1.01 * spacing
    return hit, ambiguous


def _winding_inside(polygon: FloatArray, q: FloatArray) -> FloatArray:
    """Winding number of a 2D polygon around points q (..., 2): a different rule from the
    even-odd crossing count the engine uses (they agree for simple polygons)."""
    rel = polygon - q[..., None, :]  # (..., V, 2)
    nxt = np.roll(rel, -1, axis=-2)
    angle = np.arctan2(
        rel[..., 0] * nxt[..., 1] - rel[..., 1] * nxt[..., 0],
        (rel * nxt).sum(axis=-1),
    )
    return np.asarray(np.abs(angle.sum(axis=-1)) > np.pi)


def _edge_distance(polygon: FloatArray, q: FloatArray) -> FloatArray:
    """Distance of points q (..., 2) to the polygon's boundary."""
    a, b = polygon, np.roll(polygon, -1, axis=0)
    ab = b - a
    t = np.clip(((q[..., None, :] - a) * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    nearest = a + t[..., None] * ab
    return np.asarray(np.linalg.norm(q[..., None, :] - nearest, axis=-1).min(axis=-1))


def _polygon_oracle(
    points: FloatArray, cameras: FloatArray, vertices: FloatArray
) -> tuple[BoolArray, BoolArray]:
    """Sampled hits (the sample nearest the plane, if within half a spacing of it, projects
    inside the polygon by winding number) and the segments too close to call."""
    centroid = vertices.mean(axis=0)
    _, _, vt = np.linalg.svd(vertices - centroid)
    axes, normal = vt[:2], vt[2]
    flat = (vertices - centroid) @ axes.T
    samples = _segment_samples(points, cameras)
    height = (samples - centroid) @ normal  # (L, C, SAMPLES)
    d = points[:, None, :] - cameras
    step = np.abs(d @ normal) / SAMPLES  # plane distance change per sample
    nearest = np.argmin(np.abs(height), axis=-1)
    h = np.take_along_axis(np.abs(height), nearest[..., None], axis=-1)[..., 0]
    q = np.take_along_axis(samples, nearest[..., None, None], axis=-2)[..., 0, :]
    q2 = (q - centroid) @ axes.T
    near_plane = h <= 0.5 * step + 1e-12
    hit = near_plane & _winding_inside(flat, q2)
    length = np.linalg.norm(d, axis=-1)
    s_cross = np.where(step > 0, ((centroid - cameras) @ normal) / (d @ normal), np.nan)
    ambiguous = (
        (near_plane & (_edge_distance(flat, q2) < 1.01 * length / SAMPLES))
        | (np.abs(s_cross) < 2.0 / SAMPLES)
        | (np.abs(s_cross - 1.0) < 2.0 / SAMPLES)
        | (step < 1e-9)
    )
    return hit, ambiguous


def _random_scene(
    rng: np.random.Generator, markers: int = 40, cameras: int = 6
) -> tuple[FloatArray, FloatArray]:
    points = rng.uniform([-2, -2, 0], [2, 2, 2], size=(markers, 3))
    angle = rng.uniform(0, 2 * np.pi, cameras)
    cams = np.stack([4 * np.cos(angle), 4 * np.sin(angle), rng.uniform(0.5, 3.0, cameras)], axis=1)
    return points, cams


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_rotated_boxes_match_sampled_oracle(seed: int) -> None:
    rng = np.random.default_rng(seed)
    points, cams = _random_scene(rng)
    boxes = [
        (rng.uniform([-1, -1, 0], [1, 1, 2]), rng.uniform(0.4, 1.6, 3), rng.uniform(-3, 3))
        for _ in range(3)
    ]
    occ = Occluders3D.from_boxes_and_polygons(boxes=boxes)
    got = occ.occluded(points, cams)
    assert got.shape == (len(points), len(cams)) and got.dtype == bool
    hit = np.zeros_like(got)
    ambiguous = np.zeros_like(got)
    for centre, size, yaw in boxes:
        h, a = _box_oracle(points, cams, centre, size, yaw)
        hit |= h
        ambiguous |= a
    clear = ~ambiguous
    assert clear.mean() > 0.95
    assert 0.1 < hit[clear].mean() < 0.9  # the scene tests both outcomes
    np.testing.assert_array_equal(got[clear], hit[clear])


@pytest.mark.parametrize("seed", [4, 5])
def test_polygons_match_sampled_oracle(seed: int) -> None:
    rng = np.random.default_rng(seed)
    points, cams = _random_scene(rng, markers=60)
    polygons = []
    for _ in range(3):
        # A random 2D polygon: an L shape, or a star-shaped (often non-convex) polygon.
        if rng.random() < 0.5:
            flat = L_SHAPE_2D * rng.uniform(1.0, 1.5) - 1.2
        else:
            n = int(rng.integers(3, 8))
            angles = np.sort(rng.uniform(0, 2 * np.pi, n))
            radii = rng.uniform(0.8, 2.0, n)
            flat = np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)
        frame = Rotation.random(random_state=rng).as_matrix()
        polygons.append(
            rng.uniform([-0.5, -0.5, 0.5], [0.5, 0.5, 1.5])
            + flat[:, 0, None] * frame[0]
            + flat[:, 1, None] * frame[1]
        )
    occ = Occluders3D.from_boxes_and_polygons(polygons=polygons)
    assert occ.polygon_vertices_m.shape[1] == max(len(p) for p in polygons)
    got = occ.occluded(points, cams)
    hit = np.zeros_like(got)
    ambiguous = np.zeros_like(got)
    for vertices in polygons:
        h, a = _polygon_oracle(points, cams, vertices)
        hit |= h
        ambiguous |= a
    clear = ~ambiguous
    assert clear.mean() > 0.95
    assert 0.05 < hit[clear].mean() < 0.95
    np.testing.assert_array_equal(got[clear], hit[clear])


def test_l_shaped_panel_is_not_its_convex_hull() -> None:
    # The L in the plane z = 1; cameras straight above, points straight below.
    panel = np.column_stack([L_SHAPE_2D, np.ones(len(L_SHAPE_2D))])
    occ = Occluders3D.from_boxes_and_polygons(polygons=[panel])
    xy = np.array([[0.5, 0.5], [1.5, 0.5], [0.5, 1.5], [1.5, 1.5], [2.5, 0.5], [-0.5, 1.0]])
    points = np.column_stack([xy, np.zeros(len(xy))])
    cams = np.column_stack([xy, np.full(len(xy), 3.0)])
    got = occ.occluded(points, cams)  # (M, C): camera j above point j on the diagonal
    np.testing.assert_array_equal(np.diag(got), [True, True, True, False, False, False])


def test_edge_rules() -> None:
    box = Occluders3D.from_boxes_and_polygons(boxes=[((0, 0, 0), (2, 2, 2), 0.0)])
    cams = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, -5.0], [5.0, 0.0, 0.0]])
    points = np.array(
        [
            [0.0, 0.0, 1.0],  # on the top face
            [0.0, 0.0, 0.0],  # inside
            [0.0, 0.0, 3.0],  # above the box
        ]
    )
    got = box.occluded(points, cams)
    # On the top face: seen from above, hidden from below and from the side (through it).
    np.testing.assert_array_equal(got[0], [False, True, True])
    # Inside: hidden from everywhere.
    np.testing.assert_array_equal(got[1], [True, True, True])
    # Above: seen from above, hidden from below, and the side camera's line clears the box.
    np.testing.assert_array_equal(got[2], [False, True, False])
    # A camera on the face sees out of it; a grazing line along an edge of the closed box is
    # hidden; a line parallel to a face just outside it is not.
    assert not box.occluded(np.array([[0.0, 0.0, 4.0]]), np.array([[0.0, 0.0, 1.0]]))[0, 0]
    assert box.occluded(np.array([[5.0, 1.0, 1.0]]), np.array([[-5.0, 1.0, 1.0]]))[0, 0]
    assert not box.occluded(np.array([[5.0, 1.1, 0.0]]), np.array([[-5.0, 1.1, 0.0]]))[0, 0]

    panel = Occluders3D.from_boxes_and_polygons(
        polygons=[[(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)]]
    )
    on_panel = np.array([[0.0, 0.0, 0.0]])
    sides = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, -2.0], [3.0, 0.0, 0.0]])
    # A marker ON the panel is seen from both sides (the end never counts), and a sight line
    # in the panel's plane is not cut (no thickness).
    np.testing.assert_array_equal(panel.occluded(on_panel, sides)[0], [False, False, False])
    through = panel.occluded(np.array([[0.2, 0.1, -1.0], [1.5, 0.0, -1.0]]), sides[:1])
    np.testing.assert_array_equal(through[:, 0], [True, False])


def test_yaw_rotates_the_box_about_z() -> None:
    # A long thin box along x, yawed 90 degrees, lies along y.
    box = Occluders3D.from_boxes_and_polygons(boxes=[((0, 0, 0), (4, 0.2, 0.2), np.pi / 2)])
    cams = np.array([[0.0, 1.5, 5.0], [1.5, 0.0, 5.0]])
    points = np.array([[0.0, 1.5, -5.0], [1.5, 0.0, -5.0]])
    np.testing.assert_array_equal(np.diag(box.occluded(points, cams)), [True, False])


def test_shapes_nan_and_empty() -> None:
    rng = np.random.default_rng(7)
    points = rng.uniform(-2, 2, size=(5, 4, 3, 3))  # (..., M, 3) with two leading axes
    points[0, 0, 0] = np.nan
    cams = np.array([[4.0, 0, 1], [0, 4.0, 1]])
    occ = Occluders3D.from_boxes_and_polygons(
        boxes=[((0, 0, 0), (1, 1, 1), 0.3)], polygons=[[(0, -1, 0), (0, 1, 0), (0, 0, 2)]]
    )
    got = occ.occluded(points, cams)
    assert got.shape == (5, 4, 3, 2)
    assert not got[0, 0, 0].any()  # NaN point: never occluded
    flat = occ.occluded(points.reshape(-1, 3, 3), cams)
    np.testing.assert_array_equal(got.reshape(-1, 3, 2), flat)
    assert not Occluders3D.empty().occluded(points, cams).any()
    assert Occluders3D.empty().occluded(points, cams).shape == (5, 4, 3, 2)


def test_chunked_equals_unchunked(monkeypatch: pytest.MonkeyPatch) -> None:
    import engine.occluders as module

    rng = np.random.default_rng(8)
    points, cams = _random_scene(rng, markers=50)
    occ = Occluders3D.from_boxes_and_polygons(
        boxes=[((0, 0, 1), (1, 2, 1), 0.5)],
        polygons=[[(-1, -1, 0), (1, -1, 0), (1, 1, 2), (-1, 1, 2)]],
    )
    whole = occ.occluded(points, cams)
    monkeypatch.setattr(module, "_CHUNK_BYTES", 1)  # one row per chunk
    np.testing.assert_array_equal(occ.occluded(points, cams), whole)


def test_validation_and_plane_error() -> None:
    with pytest.raises(ValueError):
        Occluders3D.from_boxes_and_polygons(polygons=[[(0, 0, 0), (1, 0, 0)]])
    with pytest.raises(ValueError):
        Occluders3D(np.zeros((1, 3)), np.ones((2, 3)), np.zeros(1))
    square = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], dtype=float)
    tilted = square @ Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix().T + 1.0
    assert polygon_plane_error(tilted) < 1e-12
    # A saddle quadrilateral (+-1, +-1, +-h), z alternating: its vertices are uncorrelated, so
    # the best-fit plane is z = 0 and every vertex is h off it, wherever it is moved.
    saddle = np.array([(1, 1, 0.3), (-1, 1, -0.3), (-1, -1, 0.3), (1, -1, -0.3)])
    moved = saddle @ Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix().T + [2.0, -1.0, 0.5]
    assert polygon_plane_error(moved) == pytest.approx(0.3, rel=1e-12)


def test_facing_away_hand_case() -> None:
    point = np.zeros((1, 3))
    normal = np.array([[0.0, 0.0, 2.0]])  # not unit: normalised
    cams = np.array(
        [[0, 0, 5.0], [5, 0, 5.0], [5, 0, 0.1], [5, 0, -0.1], [0, 0, -5.0], [0, 0, 0.0]]
    )
    got = facing_away(point, normal, cams, 60.0)
    # Angles 0, 45, ~88.9, ~91.1, 180 degrees; a camera at the point: no direction.
    np.testing.assert_array_equal(got[0], [False, False, True, True, True, False])
    np.testing.assert_array_equal(facing_away(point, normal, cams, 90.0)[0], [0, 0, 0, 1, 1, 0])
    assert not facing_away(point, np.full((1, 3), np.nan), cams, 10.0).any()
    assert not facing_away(point, np.zeros((1, 3)), cams, 10.0).any()


def test_facing_away_random_oracle() -> None:
    rng = np.random.default_rng(9)
    points = rng.normal(size=(7, 5, 3))
    normals = rng.normal(size=(7, 5, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    cams = rng.normal(scale=4.0, size=(6, 3))
    got = facing_away(points, normals, cams, 75.0)
    assert got.shape == (7, 5, 6)
    expected = np.zeros((7, 5, 6), dtype=bool)
    for t in range(7):
        for m in range(5):
            for c in range(6):
                to_cam = cams[c] - points[t, m]
                cosine = normals[t, m] @ to_cam / np.linalg.norm(to_cam)
                expected[t, m, c] = np.degrees(np.arccos(cosine)) > 75.0
    np.testing.assert_array_equal(got, expected)
    assert 0.1 < expected.mean() < 0.9


def test_single_camera_fraction() -> None:
    rng = np.random.default_rng(10)
    visible = rng.random((50, 4, 3)) < 0.4
    stats = single_camera_fraction(visible)
    single = visible.sum(axis=-1) == 1
    assert stats.fraction == pytest.approx(single.sum() / single.size)
    for m in range(4):
        longest, run = 0, 0
        for flag in single[:, m]:
            run = run + 1 if flag else 0
            longest = max(longest, run)
        assert stats.longest_run_frames[m] == longest
    # A run touching both ends, and a marker never seen alone.
    visible = np.zeros((6, 2, 2), dtype=bool)
    visible[:, 0, 0] = True
    visible[:, 1] = True
    stats = single_camera_fraction(visible)
    assert stats.fraction == pytest.approx(0.5)
    np.testing.assert_array_equal(stats.longest_run_frames, [6, 0])
