"""Calibration files: the project's YAML, OpenCV omnidir FileStorage (YAML and XML), Kalibr camchain;
malformed files give an error naming the file and the field."""

from __future__ import annotations

import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from omniservo.paths import resolve_config
from vision.camera import CalibrationError, Mounting, UnifiedCamera, load_calibration, save_calibration

K = np.array([[408.9, -0.63, 630.3], [0.0, 410.5, 431.9], [0.0, 0.0, 1.0]])
D = np.array([[-0.0083, 0.0118, 0.0228, -0.0042]])
XI = 1.0534


def test_project_yaml_sim_cameras() -> None:
    cam = load_calibration(resolve_config("sim_paraboloid_640", "cameras"))
    assert (cam.xi, cam.fx, cam.fy, cam.skew, cam.cx, cam.cy) == (1.0, 150.0, 150.0, 0.0, 319.5, 239.5)
    assert (cam.width, cam.height, cam.r_min, cam.r_max) == (640, 480, 30.0, 238.0)
    assert cam.mounting == Mounting(yaw=0.0, height=0.5)
    assert cam.mirror is not None and cam.mirror.type == "paraboloid" and cam.mirror.a == 0.0334
    big = load_calibration(resolve_config("sim_paraboloid_1280", "cameras"))
    assert (big.fx, big.fy, big.cx, big.cy, big.width, big.height) == (300.0, 300.0, 639.5, 479.5, 1280, 960)
    assert (big.r_min, big.r_max) == (60.0, 476.0)
    # the same rays land at twice the offset from the centre (pixel centres at half-integers)
    rays = np.array([[1.0, 0.2, 0.1], [-0.3, 0.8, -0.2]])
    p1, _ = cam.project_body(rays)
    p2, _ = big.project_body(rays)
    np.testing.assert_allclose(p2 - [639.5, 479.5], 2.0 * (p1 - [319.5, 239.5]), atol=1e-9)
    # the paraboloid constructor reproduces the file (gamma = f * a)
    made = UnifiedCamera.paraboloid(0.0334, 150.0 / 0.0334, 319.5, 239.5, 640, 480, r_min=30.0, r_max=238.0)
    assert math.isclose(made.fx, cam.fx) and made.xi == cam.xi and made.mirror == cam.mirror


def test_project_yaml_round_trip(tmp_path: Path) -> None:
    cam = UnifiedCamera(
        xi=0.9,
        fx=301.0,
        fy=302.0,
        skew=0.1,
        cx=640.2,
        cy=479.8,
        k1=-0.01,
        k2=0.002,
        p1=1e-4,
        p2=-2e-4,
        width=1280,
        height=960,
        r_min=50.0,
        r_max=470.0,
        mounting=Mounting(yaw=0.1, height=0.42),
    )
    save_calibration(cam, tmp_path / "c.yaml")
    assert load_calibration(tmp_path / "c.yaml") == cam


def _write_opencv(path: Path, *, with_size: bool = True, drop: str | None = None) -> None:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if drop != "camera_matrix":
        fs.write("camera_matrix", K)
    if drop != "distortion_coefficients":
        fs.write("distortion_coefficients", D)
    if drop != "xi":
        fs.write("xi", np.array([[XI]]))
    if with_size:
        fs.write("image_width", 1280)
        fs.write("image_height", 960)
    fs.release()


@pytest.mark.parametrize("ext", ["yaml", "xml"])
def test_opencv_omnidir_filestorage(tmp_path: Path, ext: str) -> None:
    p = tmp_path / f"omni.{ext}"
    _write_opencv(p)
    cam = load_calibration(p)
    assert math.isclose(cam.xi, XI) and (cam.width, cam.height) == (1280, 960)
    np.testing.assert_allclose(cam.K, K)
    np.testing.assert_allclose(cam.distortion, D.ravel())
    q = tmp_path / f"nosize.{ext}"
    _write_opencv(q, with_size=False)
    assert (load_calibration(q).width, load_calibration(q).height) == (0, 0)


@pytest.mark.parametrize("field", ["camera_matrix", "distortion_coefficients", "xi"])
def test_opencv_missing_field_is_named(tmp_path: Path, field: str) -> None:
    p = tmp_path / "omni.yaml"
    _write_opencv(p, drop=field)
    with pytest.raises(CalibrationError, match=rf"omni\.yaml.*'{field}'"):
        load_calibration(p)


def test_opencv_malformed_matrix(tmp_path: Path) -> None:
    p = tmp_path / "bad.xml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.eye(2))
    fs.write("distortion_coefficients", D)
    fs.write("xi", np.array([[XI]]))
    fs.release()
    with pytest.raises(CalibrationError, match=r"bad\.xml.*'camera_matrix'.*9 values"):
        load_calibration(p)


KALIBR = {
    "cam0": {
        "camera_model": "omni",
        "intrinsics": [1.0534, 408.9, 410.5, 630.3, 431.9],
        "distortion_model": "radtan",
        "distortion_coeffs": [-0.0083, 0.0118, 0.0228, -0.0042],
        "resolution": [1280, 960],
        "rostopic": "/cam0/image_raw",
    },
    "cam1": {
        "camera_model": "omni",
        "intrinsics": [0.9, 300.0, 300.0, 320.0, 240.0],
        "distortion_model": "radtan",
        "distortion_coeffs": [0.0, 0.0, 0.0, 0.0],
        "resolution": [640, 480],
        "T_cn_cnm1": np.eye(4).tolist(),
    },
}


def test_kalibr_camchain(tmp_path: Path) -> None:
    p = tmp_path / "camchain.yaml"
    p.write_text(yaml.safe_dump(KALIBR))
    cam = load_calibration(p)
    assert (cam.xi, cam.fx, cam.fy, cam.cx, cam.cy) == (1.0534, 408.9, 410.5, 630.3, 431.9)
    assert (cam.k1, cam.k2, cam.p1, cam.p2) == (-0.0083, 0.0118, 0.0228, -0.0042)
    assert (cam.width, cam.height, cam.skew) == (1280, 960, 0.0)
    cam1 = load_calibration(p, camera="cam1")
    assert (cam1.xi, cam1.width) == (0.9, 640)
    with pytest.raises(CalibrationError, match="'cam7' is missing"):
        load_calibration(p, camera="cam7")


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda c: c.pop("intrinsics"), "cam0.intrinsics"),
        (lambda c: c.__setitem__("intrinsics", [1.0, 2.0]), "cam0.intrinsics"),
        (lambda c: c.__setitem__("camera_model", "pinhole"), "cam0.camera_model"),
        (lambda c: c.__setitem__("distortion_model", "equidistant"), "cam0.distortion_model"),
        (lambda c: c.__setitem__("distortion_coeffs", [0.1]), "cam0.distortion_coeffs"),
        (lambda c: c.__setitem__("resolution", ["a", 3]), "cam0.resolution[0]"),
        (lambda c: c["intrinsics"].__setitem__(1, -5.0), "cam0.intrinsics[1]"),
    ],
)
def test_kalibr_malformed(tmp_path: Path, edit, field: str) -> None:
    d = yaml.safe_load(yaml.safe_dump(KALIBR))
    edit(d["cam0"])
    p = tmp_path / "camchain.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(CalibrationError, match=r"camchain\.yaml: field '" + re.escape(field) + "'"):
        load_calibration(p)


GOOD = Path(__file__).resolve().parent.parent / "config" / "cameras" / "sim_paraboloid_640.yaml"


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d.pop("fx"), "fx"),
        (lambda d: d.__setitem__("fy", "150 px"), "fy"),
        (lambda d: d.__setitem__("fx", -1.0), "fx"),
        (lambda d: d.__setitem__("xi", float("nan")), "xi"),
        (lambda d: d.__setitem__("model", "pinhole"), "model"),
        (lambda d: d.__setitem__("distortion", [0.0, 0.0]), "distortion"),
        (lambda d: d.__setitem__("width", 640.5), "width"),
        (lambda d: d["valid_annulus"].__setitem__("r_max", 10.0), "valid_annulus.r_max"),
        (lambda d: d.__setitem__("mounting", [0, 1]), "mounting"),
        (lambda d: d.__setitem__("mounting", 0), "mounting"),  # falsy, still not a mapping
        (lambda d: d.__setitem__("mounting", False), "mounting"),
        (lambda d: d.__setitem__("valid_annulus", []), "valid_annulus"),
        (lambda d: d["mounting"].__setitem__("yaw", None), "mounting.yaw"),
        (lambda d: d["mirror"].__setitem__("type", "hyperboloid"), "mirror.type"),
    ],
)
def test_project_yaml_malformed(tmp_path: Path, edit, field: str) -> None:
    d = yaml.safe_load(GOOD.read_text())
    edit(d)
    p = tmp_path / "cam.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(CalibrationError, match=rf"cam\.yaml: field '{field}'"):
        load_calibration(p)


def test_an_unparsable_opencv_file_says_opencv_s_reason_and_line(tmp_path: Path) -> None:
    p = tmp_path / "omni.yml"
    p.write_text("%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: [\n")
    with pytest.raises(CalibrationError) as err:
        load_calibration(p)
    msg = str(err.value)
    assert msg.startswith(f"{p}: not a readable OpenCV FileStorage file: ")
    assert "omni.yml(5)" in msg and "returned a result with an exception set" not in msg
    assert "\n" not in msg  # one line


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="no such calibration file"):
        load_calibration(tmp_path / "nope.yaml")
    p = tmp_path / "junk.yaml"
    p.write_text("just: [a, list\n")
    with pytest.raises(CalibrationError, match=r"junk\.yaml: not valid YAML"):
        load_calibration(p)
    p.write_text("- 1\n- 2\n")
    with pytest.raises(CalibrationError, match="mapping at the top level"):
        load_calibration(p)
    p.write_text("foo: 1\n")
    with pytest.raises(CalibrationError, match="unknown calibration format"):
        load_calibration(p)
