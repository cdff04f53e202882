"""C3D in and out (engine.formats.c3d): the real files of ../shared/realdata, a round trip read
back through ezc3d and through the independent pure-Python ``c3d`` reader, corrupt files."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

from engine.formats import FormatError, MarkerRecording, markers_bytes, read_markers, write_markers
from engine.formats.c3d import read_c3d, write_c3d
from engine.recordings import load_marker_csv
from tests.conftest import SHARED

c3d_package = pytest.importorskip("c3d", reason="the c3d package (dev dependency) is the oracle")


@pytest.fixture(scope="module")
def realdata() -> Path:
    folder = SHARED / "realdata"
    if not (folder / "Eb015pi.c3d").is_file():
        pytest.skip(f"the real captures are not at {folder} (../shared/realdata)")
    return folder


def synthetic(
    frames: int = 120, markers: int = 7, seed: int = 3, first_frame: int = 11
) -> MarkerRecording:
    """Random trajectories with gaps, some filled samples with a std, labels with spaces."""
    rng = np.random.default_rng(seed)
    positions = rng.normal(0.0, 0.8, (frames, markers, 3))
    missing = rng.random((frames, markers)) < 0.1
    missing[:, 0] = False  # one complete marker
    missing[20:45, 1] = True  # one long gap
    positions[missing] = np.nan
    filled = ~missing & (rng.random((frames, markers)) < 0.15)
    std = np.where(filled, rng.uniform(1e-4, 2e-2, (frames, markers)), np.nan)
    std[~missing & ~filled & (rng.random((frames, markers)) < 0.05)] = 1e-3  # measured + std
    return MarkerRecording(
        labels=tuple(f"M {k}" for k in range(markers)),
        rate_hz=120.0,
        positions_m=positions,
        first_frame=first_frame,
        filled=filled,
        std_m=std,
    )


def read_with_c3d_package(path: Path) -> tuple[list[str], float, int, np.ndarray, object]:
    """Labels, rate, first frame and (T, M, 5) points (x, y, z, residual, cameras) via ``c3d``."""
    with warnings.catch_warnings(), path.open("rb") as handle:
        warnings.simplefilter("ignore")  # "No analog data found in file."
        reader = c3d_package.Reader(handle)
        frames = np.stack([points for _, points, _ in reader.read_frames()])
        return (
            [label.strip() for label in reader.point_labels],
            float(reader.point_rate),
            int(reader.first_frame),
            frames,
            reader,
        )


def test_eb015pi_reads_as_its_csv(realdata):
    recording = read_markers(realdata / "Eb015pi.c3d")
    reference = load_marker_csv(realdata / "Eb015pi_markers.csv")
    assert recording.labels == tuple(reference.marker_names)
    assert (recording.frames, recording.markers, recording.rate_hz) == (450, 26, 50.0)
    assert recording.first_frame == 1
    assert np.array_equal(recording.missing, np.isnan(reference.positions_mm[..., 0]))
    measured = ~recording.missing
    error_mm = recording.positions_m[measured] * 1000 - reference.positions_mm[measured]
    assert np.abs(error_mm).max() < 1e-3
    assert float(recording.missing.mean()) == pytest.approx(0.0193, abs=5e-4)
    assert max(g.length for g in recording.gaps()) == 47  # the README's longest gap
    assert len({g.marker for g in recording.gaps()}) == 10


def test_qualisys_and_bts_files(realdata):
    qualisys = read_markers(realdata / "Qualisys.c3d")
    assert (qualisys.markers, qualisys.frames, qualisys.rate_hz) == (55, 340, 200.0)
    assert not qualisys.missing.any() and qualisys.gaps() == []
    assert qualisys.first_frame == 705
    bts = read_markers(realdata / "BTS.c3d")
    assert (bts.markers, bts.frames, bts.rate_hz) == (22, 675, 100.0)
    assert float(bts.missing.mean()) == pytest.approx(0.516, abs=1e-3)
    assert int(bts.missing.sum()) == 7661
    assert max(g.length for g in bts.gaps()) == 401
    assert bts.missing_fraction.shape == (22,)
    # The c3d package agrees on the invalid samples (negative residual) and the coordinates.
    labels, rate, first, points, _ = read_with_c3d_package(realdata / "BTS.c3d")
    assert tuple(labels) == bts.labels and rate == 100.0 and first == 1
    assert np.array_equal(points[..., 3] < 0, bts.missing)
    measured = ~bts.missing
    assert np.allclose(points[..., :3][measured] / 1000, bts.positions_m[measured], atol=1e-9)


def test_reading_bytes_is_reading_the_path(realdata):
    path = realdata / "Eb015pi.c3d"
    from_bytes = read_markers(path.read_bytes())
    from_path = read_c3d(path)
    assert from_bytes.labels == from_path.labels
    assert np.array_equal(from_bytes.positions_m, from_path.positions_m, equal_nan=True)


def test_round_trip_through_ezc3d_and_the_c3d_package(tmp_path):
    recording = synthetic()
    path = tmp_path / "repaired.c3d"
    write_markers(recording, path)
    back = read_markers(path)
    assert back.labels == recording.labels
    assert back.rate_hz == recording.rate_hz and back.first_frame == recording.first_frame
    assert np.array_equal(back.missing, recording.missing)
    f32 = recording.positions_m * 1000  # the file holds float32 millimetres
    np.testing.assert_allclose(back.positions_m * 1000, f32.astype(np.float32), rtol=1e-12)
    assert np.array_equal(back.filled, recording.filled)
    assert np.array_equal(np.isnan(back.std_m), np.isnan(recording.std_m))
    assert np.allclose(back.std_m, recording.std_m, rtol=1e-6, atol=0, equal_nan=True)

    labels, rate, first, points, reader = read_with_c3d_package(path)
    assert tuple(labels) == recording.labels and rate == 120.0 and first == 11
    residual = points[..., 3]
    assert np.array_equal(residual < 0, recording.missing)  # invalid: residual -1
    assert np.array_equal(residual == 0, recording.filled)  # computed: residual 0
    assert (residual[~recording.missing & ~recording.filled] > 0).all()  # measured
    measured = ~recording.missing
    assert np.array_equal(points[..., :3][measured], f32.astype(np.float32)[measured])
    runs = reader.get("MOCAP_PF:FILLED").float_array  # (G, 3) as c3d orders dimensions
    mask = np.zeros_like(recording.filled)
    for marker, start, length in runs.reshape(-1, 3).astype(int):
        mask[start - first : start - first + length, marker - 1] = True
    assert np.array_equal(mask, recording.filled)


def test_long_run_lists_continue_in_numbered_parameters(tmp_path):
    frames, markers = 700, 30
    rng = np.random.default_rng(5)
    positions = rng.normal(size=(frames, markers, 3))
    filled = (np.arange(frames) // 30 % 2 == 1)[:, None] & np.ones(markers, dtype=bool)
    filled[600:] = False  # 10 runs of 30 per marker: 300 runs (> 255), 9000 stds (> 8000)
    std = np.where(filled, rng.uniform(0, 0.01, (frames, markers)), np.nan)
    recording = MarkerRecording(
        tuple(f"m{k}" for k in range(markers)), 50.0, positions, filled=filled, std_m=std
    )
    path = tmp_path / "many.c3d"
    write_c3d(recording, path)
    back = read_c3d(path)
    assert np.array_equal(back.filled, filled)
    assert np.allclose(back.std_m, std, rtol=1e-6, equal_nan=True)
    _, _, _, _, reader = read_with_c3d_package(path)
    assert reader.get("MOCAP_PF:FILLED2") is not None and reader.get("MOCAP_PF:STD_MM2") is not None


def test_a_repair_too_large_for_c3d_parameters_is_refused(tmp_path):
    frames, markers = 1000, 30
    positions = np.zeros((frames, markers, 3)) + 1.0
    std = np.full((frames, markers), 1e-3)
    std[::2] = np.nan  # 15,000 runs of one sample
    recording = MarkerRecording(tuple(f"m{k}" for k in range(markers)), 50.0, positions, std_m=std)
    with pytest.raises(ValueError, match="CSV"):
        write_c3d(recording, tmp_path / "big.c3d")


def test_other_suffix_and_bytes(tmp_path):
    recording = dataclasses.replace(synthetic(), filled=None, std_m=None)
    write_markers(recording, tmp_path / "out.bin", format="c3d")
    write_markers(recording, tmp_path / "upper.C3D")
    assert not (tmp_path / "out.bin.c3d").exists() and not (tmp_path / "upper.C3D.c3d").exists()
    assert read_markers(tmp_path / "upper.C3D").labels == recording.labels
    back = read_markers(tmp_path / "out.bin")  # found by content
    assert back.filled is None and back.std_m is None
    assert read_markers(markers_bytes(recording, "c3d")).labels == recording.labels


@pytest.mark.timeout(30)
def test_corrupt_files_are_format_errors(realdata, tmp_path):
    data = (realdata / "Eb015pi.c3d").read_bytes()
    parameter_cut = data[:700]  # inside the parameter section (ezc3d alone would loop here)
    data_cut = data[: len(data) // 2]
    garbage = bytes([2, 0x50]) + bytes(range(256)) * 8
    cases = {
        "parameter_cut": (parameter_cut, "truncated"),
        "data_cut": (data_cut, "truncated"),
        "garbage": (garbage, None),
        "short": (data[:100], "header"),
    }
    for name, (content, words) in cases.items():
        with pytest.raises(FormatError, match=words) as error:
            read_markers(content, format="c3d")
        assert error.value.source == "<bytes>", name
        path = tmp_path / f"{name}.c3d"
        path.write_bytes(content)
        with pytest.raises(FormatError) as error:
            read_markers(path)
        assert str(path) in str(error.value)
    with pytest.raises(FormatError, match="not a C3D"):
        read_c3d(b"frame,time_s\n" * 100)
    with pytest.raises(FormatError, match="cannot read"):
        read_c3d(tmp_path / "absent.c3d")


# Byte changes (offset, value) inside Eb015pi's parameter section on which ezc3d 1.7 crashes
# (segmentation fault) or loops: the parameter walk refuses the first three, the last one
# crashes ezc3d in the child process that reads the file.
EZC3D_CRASHES = [
    [(3124, 137), (2496, 210), (945, 196), (2115, 135), (3375, 3)],  # segfault
    [(1802, 228), (2636, 66), (1072, 229), (2920, 63), (2397, 61)],  # endless loop
    [(2200, 197), (1430, 168), (920, 241), (3521, 67), (2628, 4)],  # segfault
    [(2628, 37)],  # ANALOG:SCALE renamed: a valid section, ezc3d segfaults (isolated: an error)
]


@pytest.mark.timeout(30)
@pytest.mark.parametrize("changes", EZC3D_CRASHES)
def test_corrupt_parameters_never_reach_ezc3d(realdata, changes):
    data = bytearray((realdata / "Eb015pi.c3d").read_bytes())
    for offset, value in changes:
        data[offset] = value
    with pytest.raises(FormatError, match=r"parameter|crashed"):
        read_markers(bytes(data), format="c3d")


def test_a_bad_repair_group_names_the_file(tmp_path):
    import ezc3d

    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = ["a", "b"]
    c3d["data"]["points"] = np.ones((4, 2, 10))
    c3d.add_parameter("MOCAP_PF", "FILLED", np.array([[3.0], [1.0], [4.0]]))  # marker 3 of 2
    path = tmp_path / "bad_group.c3d"
    c3d.write(str(path))
    with pytest.raises(FormatError, match="MOCAP_PF group: FILLED run") as error:
        read_c3d(path)
    assert error.value.source == str(path)


def test_more_than_255_labels_continue_in_labels2(tmp_path):
    markers = 300
    positions = np.random.default_rng(0).normal(size=(5, markers, 3))
    recording = MarkerRecording(tuple(f"marker_{k}" for k in range(markers)), 100.0, positions)
    path = tmp_path / "many_labels.c3d"
    write_markers(recording, path)
    assert read_markers(path).labels == recording.labels
    labels, _, _, points, reader = read_with_c3d_package(path)
    second = [label.strip() for label in reader.get("POINT:LABELS2").string_array]
    assert labels + second == list(recording.labels) and points.shape[1] == markers
