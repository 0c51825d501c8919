"""vision/camera.py pinned where the mutation check (benchmarks/mutation.py) found single-line changes
no other test caught: the calibration file readers (the project's YAML, Kalibr camchain, OpenCV omnidir
FileStorage) read every field with its unit and default, and refuse a bad file with an error that names
the file, the field and what was expected; ``save_calibration`` writes a file that reads back the same."""

from __future__ import annotations

import math
import tracemalloc
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml

import vision.camera as camera_module
from robot_driver.safe_yaml import MAX_BYTES
from vision.camera import (
    CalibrationError,
    Mirror,
    Mounting,
    UnifiedCamera,
    load_calibration,
    save_calibration,
)


def _refused(path: Path, camera: str | None = None) -> str:
    with pytest.raises(CalibrationError) as info:
        load_calibration(path, camera=camera)
    return str(info.value)


def _write_yaml(path: Path, d: dict) -> Path:
    path.write_text(yaml.safe_dump(d, sort_keys=False), encoding="utf-8")
    return path


# ------------------------------------------------------------------------------ the project's YAML
PROJECT: dict[str, Any] = {
    "model": "unified",
    "xi": 0.95,
    "fx": 301.5,
    "fy": 302.25,
    "skew": 0.125,
    "cx": 321.5,
    "cy": 238.75,
    "distortion": [-0.01, 0.002, 0.0003, -0.0004],
    "width": 640,
    "height": 480,
    "valid_annulus": {"r_min": 31.0, "r_max": 236.5},
    "mounting": {"yaw": -0.25, "height": 0.42},
    "mirror": {"type": "paraboloid", "a": 0.0412},
}
PROJECT_CAMERA = UnifiedCamera(xi=0.95, fx=301.5, fy=302.25, skew=0.125, cx=321.5, cy=238.75, k1=-0.01,
                               k2=0.002, p1=0.0003, p2=-0.0004, width=640, height=480, r_min=31.0,
                               r_max=236.5, mounting=Mounting(yaw=-0.25, height=0.42),
                               mirror=Mirror("paraboloid", 0.0412))


_DROP = object()  # a change that leaves the field out


def _project(**changes: Any) -> dict[str, Any]:
    """PROJECT with fields changed ("mounting.yaw": a field of a mapping)."""
    d = yaml.safe_load(yaml.safe_dump(PROJECT))
    for key, value in changes.items():
        if "." in key:
            outer, inner = key.split(".")
            if value is _DROP:
                del d[outer][inner]
            else:
                d[outer][inner] = value
        elif value is _DROP:
            del d[key]
        else:
            d[key] = value
    return d


def test_project_yaml_reads_every_field_as_written(tmp_path: Path) -> None:
    cam = load_calibration(_write_yaml(tmp_path / "cam.yaml", PROJECT))
    assert cam == PROJECT_CAMERA
    assert type(cam.width) is int and type(cam.height) is int


def test_project_yaml_optional_fields_take_their_documented_defaults(tmp_path: Path) -> None:
    d = {k: PROJECT[k] for k in ("model", "xi", "fx", "fy", "cx", "cy", "width", "height")}
    cam = load_calibration(_write_yaml(tmp_path / "min.yaml", d))
    assert (cam.skew, cam.k1, cam.k2, cam.p1, cam.p2) == (0.0, 0.0, 0.0, 0.0, 0.0)
    assert (cam.r_min, cam.r_max) == (0.0, math.inf)
    assert cam.mounting == Mounting(yaw=0.0, height=0.5) and cam.mirror is None
    # written out as null, the optional mappings mean the same
    nulls = dict(d, valid_annulus=None, mounting=None, mirror=None)
    assert load_calibration(_write_yaml(tmp_path / "nulls.yaml", nulls)) == cam
    # each key of a mapping has its own default
    part = dict(d, valid_annulus={"r_min": 12.5}, mounting={"yaw": 0.3})
    cam2 = load_calibration(_write_yaml(tmp_path / "part.yaml", part))
    assert (cam2.r_min, cam2.r_max) == (12.5, math.inf) and cam2.mounting == Mounting(yaw=0.3, height=0.5)
    part = dict(d, valid_annulus={"r_max": 200.0, "r_min": 0}, mounting={"height": 0.8})
    cam3 = load_calibration(_write_yaml(tmp_path / "part2.yaml", part))
    assert (cam3.r_min, cam3.r_max) == (0.0, 200.0) and cam3.mounting == Mounting(yaw=0.0, height=0.8)
    cam4 = load_calibration(_write_yaml(tmp_path / "nomax.yaml", dict(d, valid_annulus={"r_max": None})))
    assert cam4.r_max == math.inf


def test_project_yaml_accepts_each_bound_itself(tmp_path: Path) -> None:
    """xi, r_min and the mounting height may be 0; the focal lengths and the mirror's a any positive
    number, however small; an image size up to 2^31 - 1, also written as a whole float."""
    d = _project(xi=0, fx=0.5, fy=0.25, width=2**31 - 1, height=480.0, valid_annulus={"r_min": 0.0},
                 mounting={"yaw": -3.0, "height": 0.0}, mirror={"type": "paraboloid", "a": 0.001})
    cam = load_calibration(_write_yaml(tmp_path / "edge.yaml", d))
    assert (cam.xi, cam.fx, cam.fy, cam.width, cam.height) == (0.0, 0.5, 0.25, 2**31 - 1, 480)
    assert type(cam.height) is int and cam.r_min == 0.0
    assert cam.mounting == Mounting(yaw=-3.0, height=0.0) and cam.mirror == Mirror("paraboloid", 0.001)
    d = _project(xi=0.5, width=0, height=0)
    cam = load_calibration(_write_yaml(tmp_path / "zero.yaml", d))
    assert (cam.xi, cam.width, cam.height) == (0.5, 0, 0)


PROJECT_ERRORS = [
    ("model_null", {"model": None}, "field 'model': expected 'unified', got None"),
    ("xi_missing", {"xi": _DROP}, "field 'xi' is missing"),
    ("xi_null", {"xi": None}, "field 'xi' is missing"),
    ("xi_negative", {"xi": -0.1}, "field 'xi': expected a number >= 0, got -0.1"),
    ("fx_zero", {"fx": 0}, "field 'fx': expected a positive number, got 0"),
    ("fx_huge_int", {"fx": 10**400}, "field 'fx': expected a finite number, got an integer of 401 digits"),
    ("fx_huge_negative_int", {"fx": -(10**400)},
     "field 'fx': expected a finite number, got an integer of 401 digits"),
    ("fy_missing", {"fy": _DROP}, "field 'fy' is missing"),
    ("fy_zero", {"fy": 0.0}, "field 'fy': expected a positive number, got 0.0"),
    ("fy_negative", {"fy": -2.0}, "field 'fy': expected a positive number, got -2.0"),
    ("skew_text", {"skew": "0.1"}, "field 'skew': expected a number, got '0.1'"),
    ("cx_missing", {"cx": _DROP}, "field 'cx' is missing"),
    ("cx_bool", {"cx": True}, "field 'cx': expected a number, got True"),
    ("cy_missing", {"cy": _DROP}, "field 'cy' is missing"),
    ("cy_infinite", {"cy": math.inf}, "field 'cy': expected a finite number, got inf"),
    ("cy_text", {"cy": "centre"}, "field 'cy': expected a number, got 'centre'"),
    ("distortion_short", {"distortion": [0.0, 0.0, 0.0]},
     "field 'distortion': expected a list [k1, k2, p1, p2], got [0.0, 0.0, 0.0]"),
    ("distortion_text", {"distortion": "0 0 0 0"},
     "field 'distortion': expected a list [k1, k2, p1, p2], got '0 0 0 0'"),
    ("distortion_item", {"distortion": [0.0, 0.0, "p1", 0.0]},
     "field 'distortion[2]': expected a number, got 'p1'"),
    ("width_missing", {"width": _DROP}, "field 'width' is missing"),
    ("width_negative", {"width": -1}, "field 'width': expected a non-negative integer (below 2^31), got -1"),
    ("width_2_31", {"width": 2**31},
     "field 'width': expected a non-negative integer (below 2^31), got an integer of 10 digits"),
    ("width_big_float", {"width": 1e10},
     "field 'width': expected a non-negative integer (below 2^31), got 10000000000.0"),
    ("width_bool", {"width": True}, "field 'width': expected a non-negative integer (below 2^31), got True"),
    ("height_missing", {"height": _DROP}, "field 'height' is missing"),
    ("height_fraction", {"height": 479.5},
     "field 'height': expected a non-negative integer (below 2^31), got 479.5"),
    ("annulus_list", {"valid_annulus": [30, 238]},
     "field 'valid_annulus': expected a mapping {r_min, r_max}, got [30, 238]"),
    ("r_min_negative", {"valid_annulus.r_min": -1.0},
     "field 'valid_annulus.r_min': expected a number >= 0, got -1.0"),
    ("r_min_text", {"valid_annulus.r_min": "30"}, "field 'valid_annulus.r_min': expected a number, got '30'"),
    ("r_max_zero", {"valid_annulus": {"r_max": 0}},
     "field 'valid_annulus.r_max': expected a positive number, got 0"),
    ("r_max_text", {"valid_annulus.r_max": "238"},
     "field 'valid_annulus.r_max': expected a number, got '238'"),
    ("r_max_equal", {"valid_annulus.r_max": 31.0},
     "field 'valid_annulus.r_max': expected > r_min (31.0), got 31.0"),
    ("mounting_list", {"mounting": [0, 1]}, "field 'mounting': expected a mapping {yaw, height}, got [0, 1]"),
    ("yaw_text", {"mounting.yaw": "north"}, "field 'mounting.yaw': expected a number, got 'north'"),
    ("height_below_floor", {"mounting.height": -0.1},
     "field 'mounting.height': expected a number >= 0, got -0.1"),
    ("height_text", {"mounting.height": "0.5 m"}, "field 'mounting.height': expected a number, got '0.5 m'"),
    ("mirror_text", {"mirror": "paraboloid"},
     "field 'mirror': expected a mapping {type, a}, got 'paraboloid'"),
    ("mirror_type_missing", {"mirror.type": _DROP}, "field 'mirror.type': expected 'paraboloid', got None"),
    ("mirror_a_missing", {"mirror.a": _DROP}, "field 'mirror.a' is missing"),
    ("mirror_a_zero", {"mirror.a": 0.0}, "field 'mirror.a': expected a positive number, got 0.0"),
    ("mirror_a_text", {"mirror.a": "33 mm"}, "field 'mirror.a': expected a number, got '33 mm'"),
]


@pytest.mark.parametrize(("changes", "message"), [c[1:] for c in PROJECT_ERRORS],
                         ids=[c[0] for c in PROJECT_ERRORS])
def test_project_yaml_refuses_a_bad_field_naming_the_file_and_the_field(
        tmp_path: Path, changes: dict, message: str) -> None:
    p = _write_yaml(tmp_path / "cam.yaml", _project(**changes))
    assert _refused(p) == f"{p}: {message}"


# ---------------------------------------------------------------------------------- Kalibr camchain
CAM0 = {"camera_model": "omni", "intrinsics": [0.85, 402.5, 404.25, 630.5, 431.75],
        "distortion_model": "radtan", "distortion_coeffs": [-0.02, 0.003, 0.0004, -0.0005],
        "resolution": [1280, 960], "rostopic": "/cam0/image_raw"}
CAM1 = {"camera_model": "omni", "intrinsics": [1.1, 300.0, 301.0, 320.0, 240.0],
        "distortion_model": "radtan", "distortion_coeffs": [0.0, 0.0, 0.0, 0.0], "resolution": [640, 480]}
CAM0_CAMERA = UnifiedCamera(xi=0.85, fx=402.5, fy=404.25, cx=630.5, cy=431.75, k1=-0.02, k2=0.003,
                            p1=0.0004, p2=-0.0005, width=1280, height=960)


def _chain(**cam0_changes: Any) -> dict[str, Any]:
    cam0 = dict(CAM0)
    for key, value in cam0_changes.items():
        if value is _DROP:
            del cam0[key]
        else:
            cam0[key] = value
    # out of order, after a mapping that is not a camera (sorted before 'cam0') and a text field
    return {"board": {"target_type": "checkerboard", "rows": 6, "cols": 9}, "note": "lab rig",
            "cam1": dict(CAM1), "cam0": cam0}


def test_kalibr_reads_the_first_camera_by_name_and_skips_what_is_not_a_camera(tmp_path: Path) -> None:
    p = _write_yaml(tmp_path / "camchain.yaml", _chain())
    cam = load_calibration(p)
    assert cam == CAM0_CAMERA
    assert cam.mounting == Mounting() and (cam.r_min, cam.r_max, cam.skew) == (0.0, math.inf, 0.0)
    assert load_calibration(p, camera="cam1").xi == 1.1
    assert _refused(p, camera="note") == f"{p}: camera 'note' is missing"
    assert _refused(p, camera="board") == f"{p}: field 'board.camera_model' is missing"


def test_kalibr_single_camera_at_the_top_level(tmp_path: Path) -> None:
    p = _write_yaml(tmp_path / "cam.yaml", dict(CAM0))
    assert load_calibration(p) == CAM0_CAMERA
    bad = dict(CAM0, intrinsics=[0.85, 402.5, 404.25, "630", 431.75])
    assert _refused(_write_yaml(p, bad)) == f"{p}: field 'intrinsics[3]': expected a number, got '630'"
    bad = dict(CAM0, resolution=[1280])
    assert _refused(_write_yaml(p, bad)) == f"{p}: field 'resolution': expected [width, height], got [1280]"


def test_kalibr_optional_fields_and_distortion_model_none(tmp_path: Path) -> None:
    no_model = _chain(distortion_model=_DROP)  # radtan is the default: its coefficients are read
    assert load_calibration(_write_yaml(tmp_path / "a.yaml", no_model)) == CAM0_CAMERA
    bare = _chain(distortion_model=_DROP, distortion_coeffs=_DROP, resolution=_DROP)
    cam = load_calibration(_write_yaml(tmp_path / "b.yaml", bare))
    assert (cam.k1, cam.k2, cam.p1, cam.p2, cam.width, cam.height) == (0.0, 0.0, 0.0, 0.0, 0, 0)
    # 'none': no distortion, whatever coefficients are left in the file
    none = _chain(distortion_model="none", distortion_coeffs=[0.5, 0.5, 0.5])
    cam = load_calibration(_write_yaml(tmp_path / "c.yaml", none))
    assert (cam.k1, cam.k2, cam.p1, cam.p2) == (0.0, 0.0, 0.0, 0.0) and cam.xi == 0.85
    zero_xi = _chain(intrinsics=[0.0, 402.5, 404.25, -1.5, -2.5])
    cam = load_calibration(_write_yaml(tmp_path / "d.yaml", zero_xi))
    assert (cam.xi, cam.cx, cam.cy) == (0.0, -1.5, -2.5)


KALIBR_ERRORS = [
    ("model_null", {"camera_model": None}, "field 'cam0.camera_model' is missing"),
    ("model_pinhole", {"camera_model": "pinhole"},
     "field 'cam0.camera_model': expected 'omni', got 'pinhole'"),
    ("intrinsics_missing", {"intrinsics": _DROP}, "field 'cam0.intrinsics' is missing"),
    ("intrinsics_short", {"intrinsics": [1.0, 2.0]},
     "field 'cam0.intrinsics': expected [xi, fu, fv, pu, pv], got [1.0, 2.0]"),
    ("xi_negative", {"intrinsics": [-0.5, 402.5, 404.25, 630.5, 431.75]},
     "field 'cam0.intrinsics[0]': expected a number >= 0, got -0.5"),
    ("xi_text", {"intrinsics": ["one", 402.5, 404.25, 630.5, 431.75]},
     "field 'cam0.intrinsics[0]': expected a number, got 'one'"),
    ("fu_zero", {"intrinsics": [0.85, 0, 404.25, 630.5, 431.75]},
     "field 'cam0.intrinsics[1]': expected a positive number, got 0"),
    ("fv_zero", {"intrinsics": [0.85, 402.5, 0.0, 630.5, 431.75]},
     "field 'cam0.intrinsics[2]': expected a positive number, got 0.0"),
    ("fv_text", {"intrinsics": [0.85, 402.5, "f", 630.5, 431.75]},
     "field 'cam0.intrinsics[2]': expected a number, got 'f'"),
    ("pu_null", {"intrinsics": [0.85, 402.5, 404.25, None, 431.75]},
     "field 'cam0.intrinsics[3]': expected a number, got None"),
    ("pv_text", {"intrinsics": [0.85, 402.5, 404.25, 630.5, "431"]},
     "field 'cam0.intrinsics[4]': expected a number, got '431'"),
    ("distortion_model", {"distortion_model": "equidistant"},
     "field 'cam0.distortion_model': expected 'radtan', got 'equidistant'"),
    ("coeffs_short", {"distortion_coeffs": [0.1]},
     "field 'cam0.distortion_coeffs': expected [k1, k2, p1, p2], got [0.1]"),
    ("coeffs_item", {"distortion_coeffs": [0.0, 0.0, "x", 0.0]},
     "field 'cam0.distortion_coeffs[2]': expected a number, got 'x'"),
    ("resolution_short", {"resolution": [1280]},
     "field 'cam0.resolution': expected [width, height], got [1280]"),
    ("resolution_number", {"resolution": 1280},
     "field 'cam0.resolution': expected [width, height], got 1280"),
    ("width_fraction", {"resolution": [1280.5, 960]},
     "field 'cam0.resolution[0]': expected a non-negative integer (below 2^31), got 1280.5"),
    ("height_negative", {"resolution": [1280, -960]},
     "field 'cam0.resolution[1]': expected a non-negative integer (below 2^31), got -960"),
]


@pytest.mark.parametrize(("changes", "message"), [c[1:] for c in KALIBR_ERRORS],
                         ids=[c[0] for c in KALIBR_ERRORS])
def test_kalibr_refuses_a_bad_field_naming_the_file_and_the_camera_s_field(
        tmp_path: Path, changes: dict, message: str) -> None:
    p = _write_yaml(tmp_path / "camchain.yaml", _chain(**changes))
    assert _refused(p) == f"{p}: {message}"


# ------------------------------------------------------------------------------ OpenCV FileStorage
def _matrix(rows: Any = 3, cols: Any = 3, data: Any = (400.0, 0.5, 320.0, 0.0, 410.0, 240.0, 0.0, 0.0, 1.0),
            dt: Any = "d") -> str:
    """An ``!!opencv-matrix`` node of OpenCV's YAML; a part given as None is left out."""
    if isinstance(dt, str) and dt[:1].isdigit():
        dt = f'"{dt}"'  # as OpenCV writes it (unquoted, its parser takes "3d" for a number)
    parts = [("rows", rows), ("cols", cols), ("dt", dt),
             ("data", None if data is None else "[ " + ", ".join(map(str, data)) + " ]")]
    return "!!opencv-matrix\n" + "".join(f"   {k}: {v}\n" for k, v in parts if v is not None)


def _write_opencv(path: Path, **nodes: Any) -> Path:
    """OpenCV's YAML: ``camera_matrix``, ``distortion_coefficients`` and ``xi`` unless given (None: left
    out), then any other node."""
    base = {"camera_matrix": _matrix(),
            "distortion_coefficients": _matrix(1, 4, (-0.1, 0.01, 0.001, -0.002)),
            "xi": _matrix(1, 1, (1.2,))}
    base.update(nodes)
    text = "%YAML:1.0\n---\n" + "".join(f"{k}: {v}\n" for k, v in base.items() if v is not None)
    path.write_text(text, encoding="utf-8")
    return path


OPENCV_CAMERA = UnifiedCamera(xi=1.2, fx=400.0, fy=410.0, skew=0.5, cx=320.0, cy=240.0, k1=-0.1, k2=0.01,
                              p1=0.001, p2=-0.002)


def test_opencv_yaml_reads_every_value(tmp_path: Path) -> None:
    p = _write_opencv(tmp_path / "omni.yaml", image_width=640, image_height=480)
    assert load_calibration(p) == replace(OPENCV_CAMERA, width=640, height=480)
    # blank lines before the header: still OpenCV's format
    p.write_text("\n\n  " + p.read_text(encoding="utf-8"), encoding="utf-8")
    assert load_calibration(p) == replace(OPENCV_CAMERA, width=640, height=480)


def test_opencv_short_names_bare_numbers_and_other_matrix_shapes(tmp_path: Path) -> None:
    """``K``, ``D`` and ``Xi`` as OpenCV's samples name them; xi as a bare number (float or int); the
    camera matrix as 1 x 9, 9 x 1 or 3 x 1 of three channels, the coefficients as 4 x 1."""
    data = (400.0, 0.5, 320.0, 0.0, 410.0, 240.0, 0.0, 0.0, 1.0)
    p = _write_opencv(tmp_path / "short.yaml", camera_matrix=None, distortion_coefficients=None, xi=None,
                      K=_matrix(1, 9, data), D=_matrix(4, 1, (-0.1, 0.01, 0.001, -0.002)), Xi=1.2)
    assert load_calibration(p) == OPENCV_CAMERA
    p = _write_opencv(tmp_path / "int.yaml", camera_matrix=_matrix(9, 1, data), xi=1)
    cam = load_calibration(p)
    assert cam.xi == 1.0 and np.array_equal(cam.K, np.reshape(data, (3, 3)))
    p = _write_opencv(tmp_path / "vec.yaml", camera_matrix=_matrix(3, 1, data, dt="3d"))
    assert np.array_equal(load_calibration(p).K, np.reshape(data, (3, 3)))
    # the long name wins over the short one
    p = _write_opencv(tmp_path / "both.yaml", K=_matrix(data=(1.0, 0.0, 2.0, 0.0, 1.0, 3.0, 0.0, 0.0, 1.0)))
    assert load_calibration(p).fx == 400.0


def test_opencv_accepts_each_bound_itself(tmp_path: Path) -> None:
    small = _matrix(data=(0.5, 0.0, 1.0, 0.0, 0.25, 2.0, 0, 0, 1))
    p = _write_opencv(tmp_path / "b.yaml", camera_matrix=small, xi=0.0, image_width=0, image_height=2**31 - 1)
    cam = load_calibration(p)
    assert (cam.fx, cam.fy, cam.xi, cam.width, cam.height) == (0.5, 0.25, 0.0, 0, 2**31 - 1)
    p = _write_opencv(tmp_path / "c.yaml", xi=0.5)
    assert load_calibration(p).xi == 0.5


def test_opencv_plain_yaml_without_the_header_is_read_by_opencv(tmp_path: Path) -> None:
    """A plain YAML mapping with ``camera_matrix`` (no ``%YAML:1.0`` header, no tags), as some tools
    write it."""
    p = tmp_path / "plain.yaml"
    p.write_text("camera_matrix: {rows: 3, cols: 3, dt: d,\n"
                 "                data: [400., 0.5, 320., 0., 410., 240., 0., 0., 1.]}\n"
                 "distortion_coefficients:\n  rows: 1\n  cols: 4\n  dt: d\n"
                 "  data: [-0.1, 0.01, 0.001, -0.002]\n"
                 "xi: 1.2\nimage_width: 640\nimage_height: 480\n", encoding="utf-8")
    assert load_calibration(p) == replace(OPENCV_CAMERA, width=640, height=480)


def test_opencv_channel_count_of_the_dt_shapes_the_values(tmp_path: Path) -> None:
    """``dt`` is a channel count (any number of digits) and one type letter; anything else counts one
    value per element (the values are read as numbers whatever their stated type)."""
    p = _write_opencv(tmp_path / "ch.yaml", xi=_matrix(1, 1, [1.0] * 12, dt="12d"))
    assert _refused(p) == f"{p}: field 'xi': expected 1 values (1), got shape (1, 12)"
    data = (400.0, 0.5, 320.0, 0.0, 410.0, 240.0, 0.0, 0.0, 1.0)
    for dt in ("2if", "3", "dd"):
        p = _write_opencv(tmp_path / "dt.yaml", camera_matrix=_matrix(3, 3, data, dt=dt))
        assert np.array_equal(load_calibration(p).K, np.reshape(data, (3, 3))), dt


def test_opencv_a_dt_that_is_not_utf8_is_named(tmp_path: Path) -> None:
    p = _write_opencv(tmp_path / "omni.yaml", camera_matrix=_matrix(dt='"DT"'))
    p.write_bytes(p.read_bytes().replace(b'"DT"', b'"\xe9"'))  # a Latin-1 e, one byte
    assert _refused(p) == f"{p}: field 'camera_matrix': 'dt' is not UTF-8 text"


def _opencv_refusal(tmp_path: Path, **nodes: Any) -> str:
    p = _write_opencv(tmp_path / "omni.yaml", **nodes)
    text = _refused(p)
    assert text.startswith(f"{p}: "), text
    return text[len(f"{p}: "):]


SHAPE_TEXT = "expected an OpenCV matrix with integer 'rows' and 'cols', a 'dt' and a 'data' list"
OPENCV_ERRORS = [
    ("k_sequence", {"camera_matrix": "[ 400., 0., 320., 0., 410., 240., 0., 0., 1. ]"},
     "field 'camera_matrix': expected an OpenCV matrix (rows, cols, dt, data)"),
    ("k_no_rows", {"camera_matrix": _matrix(rows=None)}, f"field 'camera_matrix': {SHAPE_TEXT}"),
    ("k_no_cols", {"camera_matrix": _matrix(cols=None)}, f"field 'camera_matrix': {SHAPE_TEXT}"),
    ("k_no_dt", {"camera_matrix": _matrix(dt=None)}, f"field 'camera_matrix': {SHAPE_TEXT}"),
    ("k_no_data", {"camera_matrix": _matrix(data=None)}, f"field 'camera_matrix': {SHAPE_TEXT}"),
    ("k_rows_text", {"camera_matrix": _matrix(rows='"3"')}, f"field 'camera_matrix': {SHAPE_TEXT}"),
    ("k_data_map", {"camera_matrix": _matrix(data=None) + "   data: { a: 1 }\n"},
     f"field 'camera_matrix': {SHAPE_TEXT}"),
    ("k_count", {"camera_matrix": _matrix(data=(1.0,) * 8)},
     "field 'camera_matrix': rows x cols (3 x 3, 1 channel(s)) does not match the 8 values of 'data'"),
    ("k_rows_negative", {"camera_matrix": _matrix(rows=-1, cols=0, data=())},
     "field 'camera_matrix': rows x cols (-1 x 0, 1 channel(s)) does not match the 0 values of 'data'"),
    ("k_cols_negative", {"camera_matrix": _matrix(rows=0, cols=-1, data=())},
     "field 'camera_matrix': rows x cols (0 x -1, 1 channel(s)) does not match the 0 values of 'data'"),
    ("k_both_negative", {"camera_matrix": _matrix(rows=-3, cols=-3)},
     "field 'camera_matrix': rows x cols (-3 x -3, 1 channel(s)) does not match the 9 values of 'data'"),
    ("k_empty", {"camera_matrix": _matrix(rows=0, cols=0, data=())},
     "field 'camera_matrix': expected 9 values (3x3), got shape (0, 0)"),
    ("k_bare_number", {"camera_matrix": 400.0},
     "field 'camera_matrix': expected 9 values (3x3), got shape (1, 1)"),
    ("k_text_value", {"camera_matrix": _matrix(data=(400.0, 0.0, "cx", 0.0, 410.0, 240.0, 0.0, 0.0, 1.0))},
     "field 'camera_matrix': data[2] is not a number"),
    ("k_nan", {"camera_matrix": _matrix(data=(".nan", 0.0, 320.0, 0.0, 410.0, 240.0, 0.0, 0.0, 1.0))},
     "field 'camera_matrix': non-finite values"),
    ("k_fx_zero", {"camera_matrix": _matrix(data=(0.0, 0.0, 320.0, 0.0, 410.0, 240.0, 0.0, 0.0, 1.0))},
     "field 'camera_matrix': expected positive fx, fy, got 0.0, 410.0"),
    ("k_fy_zero", {"camera_matrix": _matrix(data=(400.0, 0.0, 320.0, 0.0, 0.0, 240.0, 0.0, 0.0, 1.0))},
     "field 'camera_matrix': expected positive fx, fy, got 400.0, 0.0"),
    ("k_fy_negative", {"camera_matrix": _matrix(data=(400.0, 7.0, 320.0, 5.0, -410.0, 240.0, 0.0, 6.0, 1.0))},
     "field 'camera_matrix': expected positive fx, fy, got 400.0, -410.0"),
    ("k_short_name_count", {"camera_matrix": None, "K": _matrix(2, 2, (1.0, 0.0, 0.0, 1.0))},
     "field 'K': expected 9 values (3x3), got shape (2, 2)"),
    ("d_short", {"distortion_coefficients": _matrix(1, 5, (0.0,) * 5)},
     "field 'distortion_coefficients': expected 4 values (4), got shape (1, 5)"),
    ("d_infinite", {"distortion_coefficients": _matrix(1, 4, (0.0, ".Inf", 0.0, 0.0))},
     "field 'distortion_coefficients': non-finite values"),
    ("xi_missing", {"xi": None}, "field 'xi' is missing"),
    ("xi_negative", {"xi": -0.1}, "field 'xi': expected >= 0, got -0.1"),
    ("width_text", {"image_width": '"640"'}, "field 'image_width': expected an integer"),
    ("width_negative", {"image_width": -640},
     "field 'image_width': expected a non-negative integer (below 2^31), got -640.0"),
    ("height_fraction", {"image_width": 640, "image_height": 479.5},
     "field 'image_height': expected a non-negative integer (below 2^31), got 479.5"),
]


@pytest.mark.parametrize(("nodes", "message"), [c[1:] for c in OPENCV_ERRORS],
                         ids=[c[0] for c in OPENCV_ERRORS])
def test_opencv_refuses_a_bad_node_naming_the_file_and_the_field(
        tmp_path: Path, nodes: dict, message: str) -> None:
    assert _opencv_refusal(tmp_path, **nodes) == message


def test_opencv_files_opencv_cannot_parse_are_named(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    p = tmp_path / "broken.yaml"
    p.write_text("%YAML:1.0\n---\ncamera_matrix: [1, 2\n", encoding="utf-8")
    assert _refused(p).startswith(f"{p}: not a readable OpenCV FileStorage file: ")
    # XML without its declaration: OpenCV does not take it for XML, but it is not YAML either
    p = tmp_path / "bare.xml"
    p.write_text("<opencv_storage>\n<xi>1.</xi>\n</opencv_storage>\n", encoding="utf-8")
    assert _refused(p).startswith(f"{p}: not a readable OpenCV FileStorage file: ")
    p = tmp_path / "list.yaml"
    p.write_text("%YAML:1.0\n---\n- 1\n- 2\n", encoding="utf-8")
    assert _refused(p).startswith(f"{p}: not an OpenCV omnidir calibration: ")

    class NotOpened:  # what OpenCV returns for a file it could not open without raising
        def __init__(self, *args: Any) -> None:
            pass

        def isOpened(self) -> bool:  # noqa: N802 (OpenCV's name)
            return False

        def release(self) -> None:
            pass

    p = _write_opencv(tmp_path / "omni.yaml")
    monkeypatch.setattr(cv2, "FileStorage", NotOpened)
    assert _refused(p) == f"{p}: not a readable OpenCV FileStorage file"


def test_real_corner_data_is_not_a_calibration(data_dir: Path) -> None:
    """OpenCV's own omnidir sample data (corners, not a calibration) is refused by its missing field."""
    p = data_dir / "omnidir" / "omni_calib_data.xml"
    assert _refused(p) == f"{p}: field 'camera_matrix' is missing"


# ---------------------------------------------------------------------------- files, any format
def test_files_that_are_not_calibrations_are_refused_by_name(tmp_path: Path) -> None:
    assert _refused(tmp_path) == f"{tmp_path}: no such calibration file"
    p = tmp_path / "list.yaml"
    p.write_text("- 1\n- 2\n", encoding="utf-8")
    assert _refused(p) == f"{p}: expected a YAML mapping at the top level, got list"
    unknown = (f"{p}: unknown calibration format: expected field 'model' (project YAML), 'camera_model' "
               "(Kalibr camchain) or 'camera_matrix' (OpenCV omnidir)")
    p.write_text("cam0: {intrinsics: [1, 2, 3, 4, 5]}\nnote: camera_model\n", encoding="utf-8")
    assert _refused(p) == unknown
    p.write_text("model_name: unified\n", encoding="utf-8")
    assert _refused(p) == unknown


def test_bytes_that_are_not_utf8_are_refused_naming_the_file(tmp_path: Path) -> None:
    p = tmp_path / "latin1.yaml"
    p.write_bytes(b"model: unified\nxi: 1.0\n# cam\xe9ra\n")
    assert _refused(p) == (f"{p}: not valid YAML: {p}, position 29: not valid text "
                           "(invalid trailing UTF-8 octet)")


def test_a_yaml_error_names_the_file_and_line(tmp_path: Path) -> None:
    p = tmp_path / "junk.yaml"
    p.write_text("model: unified\nxi: [1.0\n", encoding="utf-8")
    text = _refused(p)
    assert text.startswith(f"{p}: not valid YAML: ") and f"{p}, line " in text[len(f"{p}: not valid YAML: "):]


def test_a_file_that_cannot_be_read_is_named(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    p = _write_yaml(tmp_path / "cam.yaml", PROJECT)

    def no_read(*args: Any, **kwargs: Any) -> Any:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(camera_module, "open", no_read, raising=False)
    assert _refused(p) == f"{p}: cannot read: [Errno 13] Permission denied"


def test_a_file_over_the_size_limit_is_refused_at_the_limit(tmp_path: Path) -> None:
    """The limit is the YAML loader's: a file of exactly MAX_BYTES is read, one byte more is refused
    (here the bytes past the fields are a comment, so a reader that stopped early would accept it)."""
    head = yaml.safe_dump(PROJECT, sort_keys=False).encode() + b"#"
    p = tmp_path / "big.yaml"
    p.write_bytes(head + b"x" * (MAX_BYTES - len(head)))
    assert load_calibration(p) == PROJECT_CAMERA
    p.write_bytes(head + b"x" * (MAX_BYTES + 1 - len(head)))
    assert _refused(p).startswith(f"{p}: not valid YAML: {p}: more than {MAX_BYTES} bytes")


def test_a_huge_file_is_refused_without_reading_it_all(tmp_path: Path) -> None:
    """A calibration path that names a disk image or a log: read no further than the limit."""
    p = tmp_path / "huge.yaml"
    with open(p, "wb") as f:
        f.truncate(16 * MAX_BYTES)  # sparse: no disk space
    tracemalloc.start()
    try:
        text = _refused(p)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert text.startswith(f"{p}: not valid YAML: {p}: more than {MAX_BYTES} bytes")
    assert peak < 6 * MAX_BYTES


# ------------------------------------------------------------------------------------------- saving
def test_save_writes_the_documented_layout_in_order_and_reads_back(tmp_path: Path) -> None:
    p = tmp_path / "out.yaml"
    save_calibration(PROJECT_CAMERA, p)
    text = p.read_text(encoding="utf-8")
    assert yaml.safe_load(text) == PROJECT
    keys = [line.split(":")[0] for line in text.splitlines() if not line.startswith((" ", "-"))]
    assert keys == list(PROJECT)  # model first, as in config/cameras/*.yaml
    assert load_calibration(p) == PROJECT_CAMERA
    # no outer bound is written as null (YAML's .inf would not read back), no mirror as no field
    open_cam = UnifiedCamera(xi=1.0, fx=150.0, fy=150.0, cx=319.5, cy=239.5, width=640, height=480)
    save_calibration(open_cam, p)
    d = yaml.safe_load(p.read_text(encoding="utf-8"))
    assert d["valid_annulus"] == {"r_min": 0.0, "r_max": None} and "mirror" not in d
    assert load_calibration(p) == open_cam
