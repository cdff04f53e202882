"""Camera calibrations (engine.formats.calibration): a calibration written by aniposelib reads
back into identical projections; Pose2Sim TOML and OpenCV JSON against cv2.projectPoints;
the scene's camera specs; clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from engine.formats import FormatError
from engine.formats.calibration import calibration_json, read_calibration
from engine.sensors.pinhole import PinholeCamera, look_at_rotation

cv2 = pytest.importorskip("cv2", reason="opencv-python-headless (dev dependency) is the oracle")

POSITIONS_M = np.array([[3.0, 0.5, 1.5], [-2.5, 2.5, 2.0], [0.3, -3.5, 1.0]])


def lab(seed: int = 0) -> list[dict]:
    """Three cameras around the origin (rvec, tvec in metres, mild Brown-Conrady lenses)."""
    rng = np.random.default_rng(seed)
    cameras = []
    for k, position in enumerate(POSITIONS_M):
        rotation = look_at_rotation(position, (0.0, 0.0, 0.8))
        fx = float(rng.uniform(900, 1400))
        cameras.append(
            {
                "name": f"cam{k}",
                "size": [1920, 1080],
                "matrix": [
                    [fx, 0.0, 960 + float(rng.normal(0, 5))],
                    [0.0, fx * 1.001, 540.0],
                    [0, 0, 1],
                ],
                "distortions": [
                    *rng.normal(0, 0.05, 2).tolist(),
                    *rng.normal(0, 1e-3, 2).tolist(),
                    0.01,
                ],
                "rotation": Rotation.from_matrix(rotation).as_rotvec().tolist(),
                "translation": (-rotation @ position).tolist(),
            }
        )
    return cameras


def toml_text(tables: dict[str, dict]) -> str:
    """TOML tables of numbers, strings and booleans (their JSON spelling is TOML's)."""
    return "".join(
        f"[{name}]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in table.items()) + "\n"
        for name, table in tables.items()
    )


def points_m(count: int = 50, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).normal((0.0, 0.0, 0.9), 0.4, (count, 3))


def opencv_projection(cameras: list[dict], points: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(N, C, 2) pixels by cv2.projectPoints (translation in the calibration's unit)."""
    out = []
    for camera in cameras:
        pixels, _ = cv2.projectPoints(
            points / scale,
            np.array(camera["rotation"]),
            np.array(camera["translation"]),
            np.array(camera["matrix"]),
            np.array(camera["distortions"]),
        )
        out.append(pixels[:, 0])
    return np.stack(out, axis=1)


def test_aniposelib_dump_reads_back_into_identical_projections(tmp_path):
    cameras_module = pytest.importorskip(
        "aniposelib.cameras", reason="aniposelib (installed by `make setup` without its deps)"
    )
    spec = lab()
    group = cameras_module.CameraGroup(
        [
            cameras_module.Camera(
                matrix=c["matrix"],
                dist=c["distortions"],
                size=c["size"],
                rvec=c["rotation"],
                tvec=np.array(c["translation"]) * 1000.0,  # aniposelib in the board's mm
                name=c["name"],
            )
            for c in spec
        ],
        metadata={"adjusted": False},
    )
    path = tmp_path / "calibration.toml"
    group.dump(str(path))
    calibration = read_calibration(path, unit="mm")
    assert calibration.names == ("cam0", "cam1", "cam2")
    points = points_m()
    theirs = group.project(points * 1000.0)  # (C, N, 2)
    ours = calibration.pinhole().project(points)  # (N, C, 2)
    np.testing.assert_allclose(ours, theirs.transpose(1, 0, 2), atol=1e-8, rtol=0)


POSE2SIM = """
[int_cam01_img]
name = "int_cam01_img"
size = [ 1920.0, 1080.0]
matrix = [ [ 1200.0, 0.0, 955.0], [ 0.0, 1201.0, 541.0], [ 0.0, 0.0, 1.0]]
distortions = [ -0.05, 0.01, 0.0005, -0.0002]
rotation = [ 1.2, -1.1, 1.3]
translation = [ 0.3, 0.9, 4.1]
fisheye = false

[int_cam02_img]
name = "int_cam02_img"
size = [ 1920.0, 1080.0]
matrix = [ [ 1150.0, 0.0, 962.0], [ 0.0, 1150.0, 538.0], [ 0.0, 0.0, 1.0]]
distortions = [ 0.02, -0.01, 0.0, 0.0]
rotation = [ 1.9, 0.4, -0.3]
translation = [ -0.2, 1.1, 3.7]
fisheye = false

[metadata]
adjusted = false
error = 0.0
"""


def test_pose2sim_toml_projects_as_opencv():
    calibration = read_calibration(POSE2SIM.encode())  # metres, named tables, 4 distortions
    assert calibration.names == ("int_cam01_img", "int_cam02_img")
    assert calibration.cameras[0].image_size_px == (1920, 1080)
    import tomllib

    tables = [t for k, t in tomllib.loads(POSE2SIM).items() if k != "metadata"]
    points = points_m()
    np.testing.assert_allclose(
        calibration.pinhole().project(points), opencv_projection(tables, points), atol=1e-8
    )


def test_json_round_trip_and_opencv_layouts(tmp_path):
    calibration = read_calibration(POSE2SIM.encode())
    text = calibration_json(calibration)
    (tmp_path / "cameras.json").write_text(text)
    back = read_calibration(tmp_path / "cameras.json")
    for ours, theirs in zip(back.cameras, calibration.cameras, strict=True):
        assert ours.name == theirs.name and ours.image_size_px == theirs.image_size_px
        for field in ("matrix", "distortion", "rvec", "translation_m"):
            np.testing.assert_array_equal(getattr(ours, field), getattr(theirs, field))
    document = json.loads(text)
    for camera in document:
        camera["dist_coeffs"] = [camera["dist_coeffs"]]  # OpenCV's (1, 5)
        camera["tvec"] = [v * 1000 for v in camera["tvec"]]
    nested = read_calibration(json.dumps({"cameras": document}).encode(), unit="mm")
    np.testing.assert_allclose(
        nested.pinhole().project(points_m()), calibration.pinhole().project(points_m()), atol=1e-8
    )


def test_a_calibration_defines_the_scene_cameras():
    spec = lab(seed=4)
    spec[1]["rotation"] = (  # the same rotation with an angle above pi
        np.array(spec[1]["rotation"]) * (1 - 2 * np.pi / np.linalg.norm(spec[1]["rotation"]))
    ).tolist()
    document = [
        {
            "name": c["name"],
            "image_size": c["size"],
            "camera_matrix": c["matrix"],
            "dist_coeffs": c["distortions"],
            "rvec": c["rotation"],
            "tvec": c["translation"],
        }
        for c in spec
    ]
    calibration = read_calibration(json.dumps(document).encode())
    specs = calibration.camera_specs(noise_std_px=0.2)
    assert [s.kind for s in specs] == ["pinhole"] * 3
    sensor = PinholeCamera.from_specs(specs, None)
    points = points_m()
    np.testing.assert_allclose(sensor.project(points), opencv_projection(spec, points), atol=1e-8)
    np.testing.assert_allclose(sensor.positions_m, POSITIONS_M, atol=1e-12)
    assert np.all(sensor.noise_std_px == 0.2)


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"fisheye": True}, "fisheye"),
        ({"matrix": [[1000.0, 2.0, 960.0], [0.0, 1000.0, 540.0], [0, 0, 1]]}, "skew"),
        ({"matrix": [[1000.0, 960.0], [0.0, 1000.0]]}, "3 x 3"),
        ({"distortions": [0.1, 0, 0, 0, 0, 0.2, 0, 0]}, "beyond k3"),
        ({"size": [1920.5, 1080]}, "whole numbers"),
        ({"rotation": [1.0, 2.0]}, "3 numbers"),
        ({"translation": ["a", 0, 0]}, "not numbers"),
    ],
)
def test_unusable_cameras_are_named(change, words):
    tables = {f"cam_{k}": c for k, c in enumerate(lab())}
    tables["cam_1"] = {**tables["cam_1"], **change}
    with pytest.raises(FormatError, match=words) as error:
        read_calibration(toml_text(tables).encode(), format="toml")
    assert "cam_1" in str(error.value) and "cam1" in str(error.value)


def test_file_level_errors(tmp_path):
    with pytest.raises(FormatError, match="not JSON"):
        read_calibration(b"[{]", format="json")
    with pytest.raises(FormatError, match="not TOML"):
        read_calibration(b"[cam_0\nname=", format="toml")
    with pytest.raises(FormatError, match="no camera table"):
        read_calibration(b"[metadata]\nadjusted = false\n")
    with pytest.raises(FormatError, match="missing"):
        read_calibration(b'[cam_0]\nname = "a"\n')
    twice = [{"name": "a", "image_size": [10, 10], "camera_matrix": np.eye(3).tolist(),
              "dist_coeffs": [], "rvec": [0, 0, 0], "tvec": [0, 0, 1]}] * 2  # fmt: skip
    with pytest.raises(FormatError, match="unique"):
        read_calibration(json.dumps(twice).encode())
    with pytest.raises(FormatError, match="cannot read"):
        read_calibration(tmp_path / "absent.toml")
    with pytest.raises(ValueError, match="unit"):
        read_calibration(b"[]", unit="inch")  # type: ignore[arg-type]
