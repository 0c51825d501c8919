"""Bad input to the configuration and calibration loaders: camera YAML (the project's, Kalibr, OpenCV
omnidir), base configurations, controller configurations and scenarios.

Each loader is fed valid files with one field deleted, replaced by a value of the wrong kind (null,
bool, text, lists, mappings, NaN, infinities, integers too large for a float) or joined by an unknown
field, and files cut short or with bytes flipped. The contract: either a result whose numbers are all
finite, or the loader's own error class with a message that names the file; never another exception,
never a hang.
"""

from __future__ import annotations

import copy
import math
import tempfile
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.config import ControllerConfigError, load_controller_config
from robot_driver.models import ConfigError, load_base_config
from sim_hw.scenario import ScenarioError, _eval_number, load_scenario
from vision.camera import CalibrationError, load_calibration

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "config"

HUGE = 10**400  # a YAML integer no float can hold

#: Values of every YAML kind, including the ones numeric code trips over.
VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.sampled_from([HUGE, -HUGE, 2**64, -(2**63), 0, -1]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.lists(st.one_of(st.integers(-5, 5), st.floats(allow_nan=True, allow_infinity=True)), max_size=6),
    st.dictionaries(st.text(max_size=6), st.integers(-5, 5), max_size=3),
)


def key_paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (mapping keys and list indices) into a parsed YAML document."""
    out = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out.append(prefix + (k,))
            out += key_paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out.append(prefix + (i,))
            out += key_paths(v, prefix + (i,))
    return out


@st.composite
def mutated(draw, doc: Any) -> Any:
    """``doc`` with one field deleted, replaced, or an unknown field added next to it."""
    doc = copy.deepcopy(doc)
    paths = key_paths(doc)
    path = draw(st.sampled_from(paths))
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    last = path[-1]
    how = draw(st.sampled_from(["delete", "replace", "replace", "add"]))
    if how == "delete":
        del parent[last]
    elif how == "replace":
        parent[last] = draw(VALUES)
    elif isinstance(parent, dict):
        parent[draw(st.text(min_size=1, max_size=8))] = draw(VALUES)
    else:
        parent.append(draw(VALUES))
    return doc


@st.composite
def damaged_bytes(draw, text: str) -> bytes:
    """The file's bytes cut at any point, or with a few bytes replaced by anything."""
    raw = bytearray(text.encode())
    if draw(st.booleans()):
        return bytes(raw[: draw(st.integers(0, len(raw)))])
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(raw) - 1))
        raw[i] = draw(st.integers(0, 255))
    return bytes(raw)


def check(load, path: Path, errors: tuple[type[BaseException], ...]):
    """``load(path)``: a result, or one of ``errors`` whose message names the file (None then)."""
    try:
        return load(path)
    except errors as e:
        msg = str(e)
        assert path.name in msg, f"error does not name the file: {msg!r}"
        assert len(msg) < 4000
        return None


def write_yaml(folder: Path, name: str, doc: Any) -> Path:
    p = folder / name
    p.write_text(yaml.safe_dump(doc, sort_keys=False, allow_unicode=True), encoding="utf-8")
    return p


def all_finite(*values: float) -> bool:
    return all(math.isfinite(float(v)) for v in values)


# ----------------------------------------------------------------------------------------- cameras

CAMERA_YAML = (CONFIG / "cameras" / "sim_paraboloid_640.yaml").read_text()
CAMERA_DOC = yaml.safe_load(CAMERA_YAML)
KALIBR_DOC = {
    "cam0": {
        "camera_model": "omni",
        "intrinsics": [0.9, 260.0, 258.0, 320.5, 240.5],
        "distortion_model": "radtan",
        "distortion_coeffs": [-0.1, 0.02, 0.001, -0.0005],
        "resolution": [640, 480],
        "rostopic": "/cam0/image_raw",
    }
}
OPENCV_YAML = """%YAML:1.0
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
CAM_ERRORS = (CalibrationError,)


def camera_ok(cam) -> bool:
    return (
        all_finite(cam.xi, cam.fx, cam.fy, cam.skew, cam.cx, cam.cy, cam.k1, cam.k2, cam.p1, cam.p2,
                   cam.r_min)
        and cam.fx > 0 and cam.fy > 0 and cam.xi >= 0
        and isinstance(cam.width, int) and isinstance(cam.height, int) and cam.width >= 0 and cam.height >= 0
        and 0 <= cam.r_min < cam.r_max
        and all_finite(cam.mounting.yaw, cam.mounting.height)
    )


def test_the_valid_camera_files_load():
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        assert camera_ok(load_calibration(write_yaml(d, "a.yaml", CAMERA_DOC)))
        assert load_calibration(write_yaml(d, "k.yaml", KALIBR_DOC)).fx == 260.0
        (d / "o.yaml").write_text(OPENCV_YAML)
        assert load_calibration(d / "o.yaml").skew == 0.25


@pytest.mark.parametrize(
    "field, value, expect",
    [
        ("fx", HUGE, "'fx': expected a finite number"),
        ("width", float("inf"), "'width': expected a non-negative integer"),
        ("width", float("nan"), "'width': expected a non-negative integer"),
        ("height", HUGE, "'height': expected a non-negative integer"),
        ("xi", -HUGE, "'xi': expected a finite number"),
    ],
)
def test_camera_numbers_no_float_can_hold_are_named(field, value, expect):
    doc = {**CAMERA_DOC, field: value}
    with tempfile.TemporaryDirectory() as d:
        p = write_yaml(Path(d), "cam.yaml", doc)
        with pytest.raises(CalibrationError, match=expect) as e:
            load_calibration(p)
        assert "cam.yaml" in str(e.value)


@settings(max_examples=60)
@given(st.data())
def test_project_camera_yaml_mutations(data):
    doc = data.draw(mutated(CAMERA_DOC))
    with tempfile.TemporaryDirectory() as d:
        cam = check(load_calibration, write_yaml(Path(d), "cam.yaml", doc), CAM_ERRORS)
    assert cam is None or camera_ok(cam)


@settings(max_examples=50)
@given(st.data())
def test_kalibr_camchain_mutations(data):
    doc = data.draw(mutated(KALIBR_DOC))
    with tempfile.TemporaryDirectory() as d:
        cam = check(load_calibration, write_yaml(Path(d), "camchain.yaml", doc), CAM_ERRORS)
    assert cam is None or camera_ok(cam)


OPENCV_TOKENS = ["nan", "inf", "-inf", "1e400", "-1", "0", "abc", "", "[", "]", "{", "'x'", "!!opencv-matrix"]


@settings(max_examples=60)
@given(st.data())
def test_opencv_omnidir_file_mutations(data):
    tokens = OPENCV_YAML.split(" ")
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(tokens) - 1))
        tokens[i] = data.draw(st.sampled_from(OPENCV_TOKENS))
    text = " ".join(tokens)
    if data.draw(st.booleans()):
        text = text[: data.draw(st.integers(0, len(text)))]
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "omni.yaml"
        p.write_text(text)
        cam = check(load_calibration, p, CAM_ERRORS)
    assert cam is None or camera_ok(cam)


@settings(max_examples=50)
@given(st.data())
def test_camera_files_cut_short_or_with_flipped_bytes(data):
    src = data.draw(st.sampled_from([CAMERA_YAML, yaml.safe_dump(KALIBR_DOC), OPENCV_YAML]))
    raw = data.draw(damaged_bytes(src))
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "cam.yaml"
        p.write_bytes(raw)
        cam = check(load_calibration, p, CAM_ERRORS)
    assert cam is None or camera_ok(cam)


def test_camera_path_that_is_a_folder_or_missing(tmp_path):
    for p in (tmp_path, tmp_path / "nope.yaml"):
        with pytest.raises(CalibrationError, match="no such calibration file"):
            load_calibration(p)


# ------------------------------------------------------------------------------------------- bases

BASE_FILES = {p.name: p.read_text() for p in sorted((CONFIG / "bases").glob("*.yaml"))}
BASE_ERRORS = (ConfigError,)


def base_ok(cfg) -> bool:
    lim = cfg.limits
    ok = all_finite(lim.max_v, lim.max_w, lim.max_acc_v, lim.max_acc_w) and min(
        lim.max_v, lim.max_w, lim.max_acc_v, lim.max_acc_w) > 0
    if cfg.arcos is not None:
        a = cfg.arcos
        ok = ok and all_finite(a.dist_conv_factor, a.vel_conv_factor, a.angle_conv_factor, a.diff_conv_factor,
                               a.absolute_max_v, a.absolute_max_w, a.keepalive, a.sip_timeout)
        ok = ok and 0 < a.keepalive <= 1.5 and a.sip_timeout > 0
    return ok


def test_every_shipped_base_config_loads():
    for name in BASE_FILES:
        assert base_ok(load_base_config(CONFIG / "bases" / name))


def test_base_limit_no_float_can_hold_is_named(tmp_path):
    doc = yaml.safe_load(BASE_FILES["pioneer3dx.yaml"])
    doc["limits"]["max_v"] = HUGE
    p = write_yaml(tmp_path, "big.yaml", doc)
    with pytest.raises(ConfigError, match=r"big\.yaml: limits: field 'max_v' must be a finite number"):
        load_base_config(p)


@settings(max_examples=60)
@given(st.data())
def test_base_config_mutations(data):
    name = data.draw(st.sampled_from(sorted(BASE_FILES)))
    doc = data.draw(mutated(yaml.safe_load(BASE_FILES[name])))
    with tempfile.TemporaryDirectory() as d:
        cfg = check(load_base_config, write_yaml(Path(d), name, doc), BASE_ERRORS)
    assert cfg is None or base_ok(cfg)


@settings(max_examples=40)
@given(st.data())
def test_base_config_files_cut_short_or_with_flipped_bytes(data):
    name = data.draw(st.sampled_from(sorted(BASE_FILES)))
    raw = data.draw(damaged_bytes(BASE_FILES[name]))
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / name
        p.write_bytes(raw)
        cfg = check(load_base_config, p, BASE_ERRORS)
    assert cfg is None or base_ok(cfg)


# -------------------------------------------------------------------------------------- controller

CONTROLLER_FILES = {p.name: p.read_text() for p in sorted((CONFIG / "controller").glob("*.yaml"))}
CONTROLLER_ERRORS = (ControllerConfigError,)


def controller_ok(cfg) -> bool:
    d = cfg.to_dict()
    lim = d.pop("limits")
    nums = [v for k, v in d.items() if k != "mode"]
    ok = all(isinstance(v, int) or (isinstance(v, float) and math.isfinite(v)) for v in nums)
    if lim is not None:
        ok = ok and math.isfinite(lim["max_v"]) and math.isfinite(lim["max_w"])
        ok = ok and lim["max_v"] > 0 and lim["max_w"] > 0
        ok = ok and all(v >= 0 for v in lim.values())  # accelerations > 0, command quanta >= 0
    return ok and cfg.beta < cfg.gamma and cfg.beta % 2 == 1 and cfg.gamma % 2 == 1


@settings(max_examples=60)
@given(st.data())
def test_controller_config_mutations(data):
    name = data.draw(st.sampled_from(sorted(CONTROLLER_FILES)))
    doc = data.draw(mutated(yaml.safe_load(CONTROLLER_FILES[name])))
    with tempfile.TemporaryDirectory() as d:
        cfg = check(load_controller_config, write_yaml(Path(d), name, doc), CONTROLLER_ERRORS)
    assert cfg is None or controller_ok(cfg)


@settings(max_examples=40)
@given(st.data())
def test_controller_config_files_cut_short_or_with_flipped_bytes(data):
    name = data.draw(st.sampled_from(sorted(CONTROLLER_FILES)))
    raw = data.draw(damaged_bytes(CONTROLLER_FILES[name]))
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / name
        p.write_bytes(raw)
        cfg = check(load_controller_config, p, CONTROLLER_ERRORS)
    assert cfg is None or controller_ok(cfg)


def test_controller_gain_no_float_can_hold_is_named(tmp_path):
    p = write_yaml(tmp_path, "big.yaml", {"mode": "robust", "k1": HUGE})
    with pytest.raises(ControllerConfigError, match=r"big\.yaml: field 'k1' must be"):
        load_controller_config(p)


# ---------------------------------------------------------------------------------------- scenarios

SCENARIO_FILES = {p.name: p.read_text() for p in sorted((CONFIG / "scenarios").glob("*.yaml"))}
SCENARIO_ERRORS = (ScenarioError,)


def scenario_ok(sc) -> bool:
    return all_finite(*sc.start) and 0 < sc.frame_rate <= 1000


def load_scenario_here(path: Path):
    # a scenario names its camera; the fuzzed copy lives elsewhere, so only the fields are checked here
    return load_scenario(path)


@settings(max_examples=30)
@given(st.data())
def test_scenario_mutations(data):
    name = data.draw(st.sampled_from(sorted(SCENARIO_FILES)))
    doc = data.draw(mutated(yaml.safe_load(SCENARIO_FILES[name])))
    with tempfile.TemporaryDirectory() as d:
        sc = check(load_scenario_here, write_yaml(Path(d), name, doc), SCENARIO_ERRORS)
    assert sc is None or scenario_ok(sc)


@settings(max_examples=30)
@given(st.data())
def test_scenario_files_cut_short_or_with_flipped_bytes(data):
    name = data.draw(st.sampled_from(sorted(SCENARIO_FILES)))
    raw = data.draw(damaged_bytes(SCENARIO_FILES[name]))
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / name
        p.write_bytes(raw)
        sc = check(load_scenario_here, p, SCENARIO_ERRORS)
    assert sc is None or scenario_ok(sc)


@pytest.mark.parametrize(
    "expr",
    ["9" * 400, "-" * 100_000 + "1", "(" * 300 + "1" + ")" * 300,
     "1e308*10", "pi**2", "__import__('os')", "sqrt(-1)", "1/0", HUGE, -HUGE],
)
def test_scenario_expressions_that_are_too_big_deep_or_not_arithmetic(expr):
    with pytest.raises(ScenarioError, match=r"s\.yaml: start\[0\]: expected a") as e:
        _eval_number(expr, "s.yaml", "start[0]")
    assert len(str(e.value)) < 400  # the message quotes the value, shortened


@given(st.text(max_size=60))
def test_scenario_expression_any_text(text):
    try:
        v = _eval_number(text, "s.yaml", "w")
    except ScenarioError as e:
        assert "s.yaml: w:" in str(e)
    else:
        assert math.isfinite(v)
