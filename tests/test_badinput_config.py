"""Bad input to the configuration and calibration loaders: camera YAML (the project's, Kalibr, OpenCV
omnidir), base configurations, controller configurations and scenarios; and the one YAML loader they all
go through (``robot_driver.safe_yaml``), fed anchors, aliases, merge keys, deep nesting and huge files.

Each loader is fed valid files with one field deleted, replaced by a value of the wrong kind (null,
bool, text, lists, mappings, NaN, infinities, integers too large for a float) or joined by an unknown
field, and files cut short or with bytes flipped. The contract: either a result whose numbers are all
finite, or the loader's own error class with a message that names the file; never another exception,
never a hang.
"""

from __future__ import annotations

import ast
import copy
import math
import os
import re
import subprocess
import sys
import tempfile
import tracemalloc
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.config import ControllerConfigError, limits_from_base, load_controller_config
from omniservo.commands.run import LaunchError, load_launch
from omniservo.nodes import controller_node, vision_node
from robot_driver.base import BaseError
from robot_driver.mavlink import MavlinkBase
from robot_driver.models import ConfigError, load_base_config
from robot_driver.safe_yaml import MAX_BYTES, MAX_DEPTH, MAX_NODES, RefusedYAMLError, load_yaml
from sim_hw import cli as sim_cli
from sim_hw.omnicam import CameraConfigError, MirrorCamera
from sim_hw.scenario import ScenarioError, _eval_number, load_scenario
from sim_hw.scene import Scene, SceneConfigError
from sim_hw.world import WorldConfig
from vision.camera import CalibrationError, load_calibration
from vision.goal import GoalError, load_goal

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


# ------------------------------------------------- anchors, aliases, merge keys, depth and size

LAUGHS = "".join(
    [f'a: &a [{", ".join(["lol"] * 9)}]\n']
    + [f"{c}: &{c} [{', '.join(['*' + p] * 9)}]\n" for p, c in zip("abcdefgh", "bcdefghi", strict=True)]
)  # 9 levels of 9: ~3.9e8 strings once the aliases are expanded, from < 1 KiB
ALIAS = "protocol: arcos\nlimits:\n  max_v: *v\n"  # an alias to an anchor that is nowhere
ANCHOR = "protocol: arcos\nlimits: &lim\n  max_v: 0.5\n"
MERGE = "protocol: arcos\nlimits: {max_v: 0.5}\nother:\n  <<: *lim\n"
DEEP_FLOW = "[" * 500 + "]" * 500
DEEP_BLOCK = "".join(" " * i + f"k{i}:\n" for i in range(MAX_DEPTH + 1)) + " " * (MAX_DEPTH + 1) + "1\n"
MANY = "[" + "0," * MAX_NODES + "0]"  # one list and MAX_NODES + 1 numbers

#: (document, what the message must say)
BAD_DOCS = {
    "billion laughs": (LAUGHS, "line 1, column 4: field 'a': anchor '&a' refused; expected a plain value"),
    "an alias": (ALIAS, "line 3, column 10: field 'limits.max_v': alias '*v' refused; expected the value"),
    "an anchor alone": (ANCHOR, "line 2, column 9: field 'limits': anchor '&lim' refused"),
    "a merge key": (MERGE, "line 4, column 7: field 'other.<<': merge key '<<: *lim' refused; expected the "
                           "merged fields written out"),
    "deep flow lists": (DEEP_FLOW, f"line 1, column {MAX_DEPTH + 1}: field '[0][0]"),
    "deep block mappings": (DEEP_BLOCK, "field 'k0.k1.k2.k3.k4.k5.k6.k7.k8.k9.k10.k11.k12.k13.k14.k15.k16."),
    "too many values": (MANY, f"more than {MAX_NODES} values; expected at most {MAX_NODES} values"),
}
DEPTH_MSG = f"nested more than {MAX_DEPTH} deep; expected at most {MAX_DEPTH} nested mappings/lists"
HUGE_FILE = 256 * 1024 * 1024  # bytes, a sparse file: nothing is written to disk
HUGE_MSG = f"more than {MAX_BYTES} bytes; expected a YAML file of at most {MAX_BYTES} bytes"


def write_text(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(text, encoding="utf-8")
    return p


def write_huge(folder: Path, name: str) -> Path:
    p = folder / name
    with open(p, "wb") as f:
        f.truncate(HUGE_FILE)
    return p


@pytest.mark.parametrize("kind", sorted(BAD_DOCS))
def test_the_yaml_loader_refuses_anchors_aliases_and_absurd_documents(kind, tmp_path):
    text, expect = BAD_DOCS[kind]
    p = write_text(tmp_path, "doc.yaml", text)
    tracemalloc.start()
    try:
        with pytest.raises(RefusedYAMLError) as e:
            load_yaml(p)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    msg = str(e.value)
    assert msg.startswith(f"{p}, line "), msg
    assert expect in msg, msg
    if kind.startswith("deep"):
        assert DEPTH_MSG in msg
    assert len(msg) < 400
    assert e.value.where == str(p) and e.value.line >= 1 and e.value.column >= 1
    assert isinstance(e.value, yaml.YAMLError)  # every loader's `except yaml.YAMLError` catches it
    assert peak < 16 * len(text) + 2**20, peak  # nothing expanded: a few times the text at most


def test_the_same_text_given_directly_is_refused_and_named():
    with pytest.raises(RefusedYAMLError, match=r"^--set k1, line 1, column 1: the top level: alias '\*x'"):
        load_yaml("--set k1", text="*x")
    with pytest.raises(RefusedYAMLError, match=r"^cam\.yaml, line 2, column 4: field 'b': anchor '&y'"):
        load_yaml("cam.yaml", text=b"a: 1\nb: &y 2\n")
    with pytest.raises(RefusedYAMLError, match=f"^t: more than {MAX_BYTES} characters"):
        load_yaml("t", text="#" * (MAX_BYTES + 1))
    # deeper than libyaml's own limit (1000 flow levels): refused by the parser, still naming the file
    with pytest.raises(yaml.YAMLError, match=r'^d\.yaml, line 1, column'):
        load_yaml("d.yaml", text="[" * 100_000 + "]" * 100_000)


def test_a_huge_file_is_refused_without_reading_it(tmp_path):
    p = write_huge(tmp_path, "huge.yaml")
    tracemalloc.start()
    try:
        with pytest.raises(RefusedYAMLError, match=f"^{p}: {HUGE_MSG}"):
            load_yaml(p)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2 * MAX_BYTES, peak  # at most the limit + 1 byte was read


def test_documents_at_the_limits_load(tmp_path):
    deep = "[" * MAX_DEPTH + "1" + "]" * MAX_DEPTH
    v = load_yaml(write_text(tmp_path, "deep.yaml", deep))
    for _ in range(MAX_DEPTH):
        (v,) = v
    assert v == 1
    many = load_yaml(write_text(tmp_path, "many.yaml", "[" + "0," * (MAX_NODES - 2) + "0]"))
    assert len(many) == MAX_NODES - 1
    assert load_yaml(write_text(tmp_path, "big.yaml", "#" * (MAX_BYTES - 1) + "\n")) is None
    # '<<' merges a mapping written in place (no alias): harmless, and YAML 1.1 as before
    assert load_yaml("m.yaml", text="a: 1\n<<: {b: 2}\n") == {"a": 1, "b": 2}
    # '&', '*' and '<<' inside quoted or plain text are text
    assert load_yaml("q.yaml", text="a: '*x'\nb: \"&y\"\nc: a&b*c\nd: ['<<']\n") == {
        "a": "*x", "b": "&y", "c": "a&b*c", "d": ["<<"]}


@pytest.mark.parametrize(
    "text, expect",
    [
        ("k1: " + "9" * 5000, "Exceeds the limit (4300 digits)"),
        ("k1: !!float abc", "could not convert string to float"),
        ("when: 2001-13-01", "month must be in 1..12"),
    ],
)
def test_values_that_do_not_convert_are_yaml_errors_at_their_line(text, expect):
    with pytest.raises(yaml.YAMLError) as e:
        load_yaml("c.yaml", text=text)
    assert expect in str(e.value) and str(e.value).startswith("c.yaml, line 1, column")


@pytest.mark.parametrize(
    "text, value",
    [("2e-4", 2e-4), ("1e3", 1000.0), ("-1.5E+3", -1500.0), (".5e-2", 0.005), ("5.0e-4", 5e-4), ("12", 12),
     ("2e", "2e"), ("e5", "e5"), ("1e3x", "1e3x")],
)
def test_exponent_notation_is_a_number_as_in_yaml_1_2(text, value):
    """PyYAML (YAML 1.1) reads ``2e-4`` as text, so ``--controller-set s_tol=2e-4`` was refused as not a
    number; the project's loader reads it as YAML 1.2 does (and leaves text that is not a number alone)."""
    got = load_yaml("c.yaml", text=f"s_tol: {text}")["s_tol"]
    assert got == value and type(got) is type(value)


def test_a_command_line_override_in_exponent_notation_reaches_the_controller():
    from omniservo.nodes.controller_node import load_config

    assert load_config("robust", None, ["s_tol=2e-4", "k_t=1e1"]).s_tol == 2e-4
    assert load_config("robust", None, ["k_t=1e1"]).k_t == 10.0


def test_bytes_that_are_not_utf8_are_a_yaml_error_naming_the_position(tmp_path):
    p = tmp_path / "b.yaml"
    p.write_bytes(b"a: 1\nb: \xff\n")
    with pytest.raises(yaml.YAMLError, match=rf"^{re.escape(str(p))}, position 8: not valid text"):
        load_yaml(p)


def test_every_shipped_yaml_file_loads_as_with_the_plain_safe_loader():
    files = sorted(CONFIG.rglob("*.yaml"))
    assert len(files) >= 15
    for p in files:
        assert load_yaml(p) == yaml.safe_load(p.read_text()), p


def test_every_shipped_configuration_loads_through_its_loader(tmp_path):
    for p in sorted((CONFIG / "cameras").glob("*.yaml")):
        assert camera_ok(load_calibration(p))
        assert MirrorCamera.from_yaml(p).a > 0
    for p in sorted((CONFIG / "controller").glob("*.yaml")):
        assert controller_ok(load_controller_config(p))
    for p in sorted((CONFIG / "bases").glob("*.yaml")):
        assert base_ok(load_base_config(p))
        assert limits_from_base(p).max_v > 0
    for p in sorted((CONFIG / "scenarios").glob("*.yaml")):
        assert scenario_ok(load_scenario(p))
        assert WorldConfig.from_yaml(p, section="world") is not None
    launch = tmp_path / "config" / "launch"  # its goal folder is relative to it: ../../goals/lab
    launch.mkdir(parents=True)
    (tmp_path / "goals" / "lab").mkdir(parents=True)
    (launch / "robot.yaml").write_bytes((CONFIG / "launch" / "robot.yaml").read_bytes())
    assert load_launch(launch / "robot.yaml")["base"] == "pioneer3dx"


#: Every loader of a YAML file: (name, load(path), its error class); the goal's file is goal.yaml
YAML_LOADERS = [
    ("base", load_base_config, ConfigError),
    ("base limits (controller)", limits_from_base, ControllerConfigError),
    ("mavlink base", MavlinkBase.from_config, BaseError),
    ("controller", load_controller_config, ControllerConfigError),
    ("controller with --set", lambda p: controller_node.load_config(str(p), None, ["k1=2"]), yaml.YAMLError),
    ("camera calibration", load_calibration, CalibrationError),
    ("sim camera", MirrorCamera.from_yaml, CameraConfigError),
    ("scenario", load_scenario, ScenarioError),
    ("scene", Scene.from_yaml, SceneConfigError),
    ("world", lambda p: WorldConfig.from_yaml(p, section="world"), ValueError),
    ("sim_hw command section", lambda p: sim_cli._section(str(p), "world"), SystemExit),
    ("goal", lambda p: load_goal(p.parent), GoalError),
    ("launch", load_launch, LaunchError),
    ("vision settings", lambda p: vision_node.pipeline_settings(p, []), ValueError),
]


@pytest.mark.parametrize("kind", sorted(BAD_DOCS) + ["a huge file"])
@pytest.mark.parametrize("name, load, error", YAML_LOADERS, ids=[x[0] for x in YAML_LOADERS])
def test_every_yaml_loader_refuses_them_with_its_own_error(name, load, error, kind, tmp_path):
    fname = "goal.yaml" if name == "goal" else "bad.yaml"
    if kind == "a huge file":
        p, expect = write_huge(tmp_path, fname), HUGE_MSG
    else:
        text, expect = BAD_DOCS[kind]
        p = write_text(tmp_path, fname, text)
    tracemalloc.start()
    try:
        with pytest.raises(error) as e:
            load(p)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    msg = str(e.value)
    assert f"{p}, line " in msg or f"{p}: more than" in msg, msg  # the file, and the line if there is one
    assert expect in msg, msg
    assert peak < 2 * MAX_BYTES + 2**20, peak


def test_command_line_values_are_refused_the_same_way():
    with pytest.raises(RefusedYAMLError, match=r"^--set k1, line 1, column 1: the top level: alias '\*x'"):
        controller_node.load_config("robust", None, ["k1=*x"])
    with pytest.raises(RefusedYAMLError, match=r"^--set value, line 1, column 1: the top level: anchor '&a'"):
        vision_node.pipeline_settings(None, ["max_features=&a 3"])
    assert controller_node.load_config("robust", None, ["k1=2.5"]).k1 == 2.5


PARSING = {"safe_load", "load", "full_load", "unsafe_load", "load_all", "safe_load_all", "compose",
           "compose_all", "parse", "scan"}


def test_every_yaml_parse_goes_through_the_one_loader():
    """No module but ``robot_driver/safe_yaml.py`` calls PyYAML's parsing functions, and that module
    imports nothing of the project (the pure packages can all import it without importing the runtime)."""
    files = sorted(p for pkg in ("omniservo", "vision", "controller", "robot_driver", "sim_hw", "benchmarks")
                   for p in (ROOT / pkg).rglob("*.py"))
    assert len(files) > 30
    found = []
    for p in files:
        tree = ast.parse(p.read_text(), filename=str(p))
        for node in ast.walk(tree):
            parses = (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                      and node.value.id == "yaml" and node.attr in PARSING)
            if parses or (isinstance(node, ast.ImportFrom) and node.module == "yaml"):
                found.append(f"{p.relative_to(ROOT)}:{node.lineno}")
    assert found == []
    loader = ast.parse((ROOT / "robot_driver" / "safe_yaml.py").read_text())
    imported = {a.name.split(".")[0] for n in ast.walk(loader) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(loader) if isinstance(n, ast.ImportFrom)}
    assert imported <= {"__future__", "io", "os", "re", "stat", "typing", "yaml"}, imported


# ------------------------------------------------------------ found by the fuzzers (tests/fuzz/)

MATRIX_NO_COLS = """%YAML:1.0
---
camera_matrix: !!opencv-matrix
   rows: 3
   dt: d
   data: [ 260.5, 0.25, 320.5, 0., 259.5, 240.5, 0., 0., 1. ]
"""


@pytest.mark.parametrize(
    "text, expect",
    [
        (MATRIX_NO_COLS, "field 'camera_matrix': expected an OpenCV matrix with integer 'rows' and 'cols'"),
        (MATRIX_NO_COLS.replace("rows: 3", "rows: 3\n   c\u00f3ls: 3"), "expected an OpenCV matrix with"),
        (MATRIX_NO_COLS.replace("rows: 3", "rows: 3\n   cols: 2"),
         r"rows x cols \(3 x 2, 1 channel\(s\)\) does not match the 9 values of 'data'"),
        (MATRIX_NO_COLS.replace("rows: 3", "rows: 3\n   cols: 3").replace("0.25", "abc"),
         r"field 'camera_matrix': data\[1\] is not a number"),
    ],
)
def test_opencv_matrix_of_the_wrong_shape_is_refused_before_opencv_reads_it(text, expect, tmp_path):
    """OpenCV 5.1's ``FileNode.mat()`` writes past its buffer for a matrix without ``cols``: the heap
    is corrupted and the process aborts some loads later. The loader checks the shape first."""
    p = write_text(tmp_path, "omni.yaml", text)
    with pytest.raises(CalibrationError, match=expect):
        load_calibration(p)
    # the same file loaded many times in a real process, with glibc's heap checks on
    code = (
        "import sys\nfrom vision.camera import CalibrationError, load_calibration\n"
        "for _ in range(300):\n"
        "    try:\n        load_calibration(sys.argv[1])\n"
        "    except CalibrationError:\n        pass\n"
        "print('done')\n"
    )
    r = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "MALLOC_CHECK_": "3"})
    assert r.returncode == 0 and r.stdout.strip() == "done", (r.returncode, r.stderr[-500:])


MAVLINK_BASE = (CONFIG / "bases" / "ardurover.yaml").read_text()


@pytest.mark.parametrize(
    "field, value, expect",
    [
        ("baud", "fast", "field 'baud' must be a positive integer (bit/s), got 'fast'"),
        ("baud", 10**400, "field 'baud' must be a positive integer (bit/s), got an integer of 1329 bits"),
        ("keepalive_period", "0.1", "field 'keepalive_period' must be a finite number > 0, got '0.1'"),
        ("link_timeout", float("nan"), "field 'link_timeout' must be a finite number > 0, got nan"),
        ("link_timeout", -1, "field 'link_timeout' must be a finite number > 0, got -1"),
        ("ack_timeout", float("inf"), "field 'ack_timeout' must be a finite number > 0, got inf"),
        ("system_id", 300, "field 'system_id' must be an integer in 0..255, got 300"),
        ("system_id", True, "field 'system_id' must be an integer in 0..255, got True"),
        ("url", 10**400, "field 'url' must be text (a link URL), got an integer of 1329 bits"),
        ("signing", 5, "field 'signing' must be a mapping (key_file, key_env), got 5"),
        ("signing", {"key_env": 7}, "field 'signing.key_env' must be text without NUL, got 7"),
        ("signing", {"key_file": "a\0b"}, "field 'signing.key_file' must be text without NUL"),
        ("limits", {"max_v": 10**400, "max_w": 1, "max_acc_v": 1, "max_acc_w": 1}, "limits needs max_v"),
        ("limits", {"max_v": float("nan"), "max_w": 1, "max_acc_v": 1, "max_acc_w": 1},
         "must be finite and > 0"),
    ],
)
def test_mavlink_base_fields_of_the_wrong_kind_are_named(field, value, expect, tmp_path):
    """Found by fuzz_config: ``baud: fast`` escaped as a bare ValueError, a text keepalive as a
    TypeError, and a NaN ``link_timeout`` was taken (a link that can never be declared lost)."""
    doc = yaml.safe_load(MAVLINK_BASE)
    doc[field] = value
    p = write_yaml(tmp_path, "rover.yaml", doc)
    with pytest.raises(BaseError) as e:
        MavlinkBase.from_config(p)
    assert str(e.value).startswith(f"{p}: ") and expect in str(e.value), str(e.value)
    assert len(str(e.value)) < 400


@pytest.mark.parametrize("name, load, error", YAML_LOADERS, ids=[x[0] for x in YAML_LOADERS])
def test_mapping_keys_that_are_not_text_are_refused_at_their_line(name, load, error, tmp_path):
    """Found by fuzz_config: a launch file ``?`` (a null key) escaped as a TypeError from listing the
    unknown fields; the scenario, world, scene and fault parsers did the same with keys of two kinds."""
    p = write_text(tmp_path, "goal.yaml" if name == "goal" else "bad.yaml", "zz: 1\n~: 2\n")
    with pytest.raises(error) as e:
        load(p)
    msg = str(e.value)
    assert "mapping key '~' is null; expected a text key" in msg and f"{p}, line 2, column 1" in msg, msg


@pytest.mark.parametrize(
    "text, expect",
    [("1: a", "mapping key '1' is an integer"), ("yes: a", "mapping key 'yes' is a boolean"),
     ("a:\n  2001-01-01: d", "mapping key '2001-01-01' is a date"), ("? [1]\n: 2", "mapping key is a list"),
     ("a: {b: 1, <<: {1.5: 2}}", "mapping key '1.5' is a number"), ("!!set {1, 2}", "mapping key '1'")],
)
def test_the_yaml_loader_wants_text_keys(text, expect):
    with pytest.raises(yaml.YAMLError, match=re.escape(expect) + ".*expected a text key"):
        load_yaml("k.yaml", text=text)
    ok = load_yaml("k.yaml", text="'1': a\nb: {'yes': 1}\n<<: {c: 2}\n")
    assert ok == {"1": "a", "b": {"yes": 1}, "c": 2}


def test_opencv_matrix_type_that_is_not_utf8_is_named(tmp_path):
    """Found by fuzz_calibration: OpenCV hands back a ``dt`` of non-UTF-8 bytes as a UnicodeDecodeError."""
    p = tmp_path / "omni.yaml"
    p.write_bytes(MATRIX_NO_COLS.replace("rows: 3", "rows: 3\n   cols: 3").replace("dt: d", "dt: \xff\xff d")
                  .encode("latin-1"))
    expect = f"^{re.escape(str(p))}: field 'camera_matrix': 'dt' is not UTF-8"
    with pytest.raises(CalibrationError, match=expect):
        load_calibration(p)


def test_a_field_given_twice_is_refused_at_its_second_line(tmp_path):
    """YAML keeps the last of two equal keys without a word: a limit or a host given twice is a mistake
    the loader names (file, line, column, the field), in one line."""
    p = tmp_path / "base.yaml"
    p.write_text("limits:\n  max_v: 0.5\n  max_w: 1.0\n  max_v: 5.0\n")
    with pytest.raises(yaml.YAMLError) as e:
        load_yaml(p)
    assert str(e.value) == (f"{p}, line 4, column 3: field 'max_v' given twice (first at line 2); expected "
                            "each field once")
    with pytest.raises(yaml.YAMLError, match="'a' given twice"):
        load_yaml("flow", text="{a: 1, b: 2, a: 3}")
    assert load_yaml("ok", text="a: {x: 1}\nb: {x: 2}\n") == {"a": {"x": 1}, "b": {"x": 2}}  # per mapping
