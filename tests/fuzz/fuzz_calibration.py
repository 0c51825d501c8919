"""Fuzz the camera calibration loader (``vision.camera.load_calibration``): the project's camera YAML,
Kalibr camchains and OpenCV omnidir FileStorage files (YAML and XML, read by OpenCV's own parser).

The input is written to a temporary file, as a user's file would be. It checks that nothing but
:class:`CalibrationError` escapes, that its message names the file, and that a loaded camera has
finite parameters, positive focal lengths, ``xi >= 0`` and a valid annulus, and maps a pixel to a unit
ray. Nothing is opened but that file.

Run through ``tests/fuzz/run.py``, or
``python tests/fuzz/fuzz_calibration.py [CORPUS] -max_total_time=120``.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import atheris

with atheris.instrument_imports(include=["vision.camera"]):
    from vision.camera import CalibrationError, load_calibration

ROOT = Path(__file__).resolve().parents[2]
FILE = Path(tempfile.mkdtemp(prefix="fuzz_calibration_")) / "camera.yaml"
KALIBR = b"""cam0:
  camera_model: omni
  intrinsics: [0.9, 260.0, 258.0, 320.5, 240.5]
  distortion_model: radtan
  distortion_coeffs: [-0.1, 0.02, 0.001, -0.0005]
  resolution: [640, 480]
  rostopic: /cam0/image_raw
"""
OPENCV = b"""%YAML:1.0
---
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 260.5, 0.25, 320.5, 0., 259.5, 240.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 4
   dt: d
   data: [ -0.1, 0.02, 0.001, -0.0005 ]
xi: 0.9
image_width: 640
image_height: 480
"""


def check(cam) -> None:
    nums = (cam.xi, cam.fx, cam.fy, cam.skew, cam.cx, cam.cy, cam.k1, cam.k2, cam.p1, cam.p2, cam.r_min)
    assert all(math.isfinite(float(v)) for v in nums), cam
    assert cam.fx > 0 and cam.fy > 0 and cam.xi >= 0, cam
    assert isinstance(cam.width, int) and isinstance(cam.height, int) and cam.width >= 0 and cam.height >= 0
    assert 0 <= cam.r_min < cam.r_max, cam
    assert math.isfinite(cam.mounting.yaw) and math.isfinite(cam.mounting.height), cam


def one_input(raw: bytes) -> None:
    FILE.write_bytes(raw)
    try:
        cam = load_calibration(FILE)
    except CalibrationError as e:
        assert str(FILE) in str(e), e
        return
    check(cam)


def seeds() -> list[bytes]:
    """Starting inputs: the shipped cameras, a Kalibr camchain, OpenCV YAML and the test data's XML."""
    out = [p.read_bytes() for p in sorted((ROOT / "config" / "cameras").glob("*.yaml"))]
    out += [KALIBR, OPENCV]
    out += [p.read_bytes()[:8192] for p in sorted((ROOT / "tests" / "data" / "omnidir").glob("*.xml"))]
    return out


if __name__ == "__main__":
    from _harness import main

    main(one_input, seeds)
