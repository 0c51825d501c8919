"""Bad goal folders: a damaged ``goal.yaml``, a missing, foreign, truncated or oversized image, a damaged
``camera.yaml``, file names that point out of the folder. Contract: a :class:`vision.goal.GoalError`
naming the file (and the field), or a goal whose image matches its calibration; never another
exception, never a decoded image larger than the calibration says."""

from __future__ import annotations

import shutil
import struct
import tempfile
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from test_badinput_config import VALUES, damaged_bytes, mutated

from vision.camera import UnifiedCamera
from vision.goal import GoalError, load_goal, save_goal

CAMERA = UnifiedCamera(xi=1.0, fx=20.0, fy=20.0, cx=31.5, cy=23.5, width=64, height=48, r_min=3.0, r_max=23.0)


def make_goal(folder: Path) -> Path:
    rng = np.random.default_rng(1)
    img = rng.integers(0, 255, size=(48, 64), dtype=np.uint8)
    return save_goal(folder, img, CAMERA, stamp_ns=1_700_000_000_000_000_000, source="test",
                     pose=(0.0, 0.0, 1.5707963))


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    return make_goal(tmp_path_factory.mktemp("goal") / "g")


def copy_goal(template: Path, into: Path) -> Path:
    g = into / "g"
    shutil.copytree(template, g)
    return g


def check(folder: Path):
    try:
        rec = load_goal(folder)
    except GoalError as e:
        msg = str(e)
        assert str(folder) in msg or folder.name in msg, msg
        return None
    assert rec.image.dtype == np.uint8
    h, w = rec.image.shape[:2]
    assert (w, h) == (int(rec.camera.width), int(rec.camera.height)) or not rec.camera.width
    assert isinstance(rec.stamp_ns, int)
    return rec


def png_header_only(w: int, h: int, rows: int = 4) -> bytes:
    """A small PNG whose header promises ``w`` x ``h`` (a decompression bomb when w x h is large)."""

    def chunk(t: bytes, d: bytes) -> bytes:
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"\x00" * (w + 1) * rows, 9)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def test_the_template_loads(template):
    rec = check(template)
    assert rec is not None and rec.pose is not None and rec.source == "test"


@settings(max_examples=60)
@given(st.data())
def test_goal_yaml_mutations(template, data):
    meta = yaml.safe_load((template / "goal.yaml").read_text())
    doc = data.draw(mutated(meta))
    with tempfile.TemporaryDirectory() as d:
        g = copy_goal(template, Path(d))
        (g / "goal.yaml").write_text(yaml.safe_dump(doc))
        check(g)


@settings(max_examples=60)
@given(st.data())
def test_goal_and_camera_yaml_bytes_damaged(template, data):
    which = data.draw(st.sampled_from(["goal.yaml", "camera.yaml"]))
    with tempfile.TemporaryDirectory() as d:
        g = copy_goal(template, Path(d))
        (g / which).write_bytes(data.draw(damaged_bytes((g / which).read_text())))
        check(g)


@settings(max_examples=60)
@given(st.data())
def test_image_bytes_truncated_or_flipped(template, data):
    raw = bytearray((template / "image.png").read_bytes())
    if data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(0, len(raw)))]
    else:
        for _ in range(data.draw(st.integers(1, 6))):
            raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    with tempfile.TemporaryDirectory() as d:
        g = copy_goal(template, Path(d))
        (g / "image.png").write_bytes(bytes(raw))
        check(g)


@pytest.mark.parametrize("name", ["../image.png", "/etc/hostname", "..", "sub/image.png", 12, ["x"], ""])
def test_file_names_must_stay_inside_the_folder(template, tmp_path, name):
    g = copy_goal(template, tmp_path)
    shutil.copy(g / "image.png", tmp_path / "image.png")  # a valid image right outside the folder
    meta = yaml.safe_load((g / "goal.yaml").read_text())
    (g / "goal.yaml").write_text(yaml.safe_dump({**meta, "image": name}))
    with pytest.raises(GoalError, match=r"goal\.yaml: field 'image': expected a file name inside"):
        load_goal(g)


@pytest.mark.parametrize("w, h", [(64, 4800), (30000, 30000), (1 << 20, 1 << 20)])
def test_an_image_header_promising_another_size_is_refused_before_decoding(template, tmp_path, w, h):
    g = copy_goal(template, tmp_path)
    (g / "image.png").write_bytes(png_header_only(w, h))
    with pytest.raises(GoalError, match=rf"image is {w}x{h} but the calibration is 64x48"):
        load_goal(g)


def test_an_unsized_calibration_still_caps_the_decoded_size(template, tmp_path):
    g = copy_goal(template, tmp_path)
    cam = yaml.safe_load((g / "camera.yaml").read_text())
    (g / "camera.yaml").write_text(yaml.safe_dump({**cam, "width": 0, "height": 0}))
    (g / "image.png").write_bytes(png_header_only(20000, 20000))
    with pytest.raises(GoalError, match="more than"):
        load_goal(g)


@pytest.mark.parametrize(
    "content",
    [b"", b"not an image", cv2.imencode(".png", np.zeros((48, 64), np.uint16))[1].tobytes(),
     cv2.imencode(".png", np.zeros((10, 10), np.uint8))[1].tobytes()],
    ids=["empty", "text", "16-bit", "other-size"],
)
def test_wrong_images(template, tmp_path, content):
    g = copy_goal(template, tmp_path)
    (g / "image.png").write_bytes(content)
    with pytest.raises(GoalError, match=r"image\.png"):
        load_goal(g)


@settings(max_examples=40)
@given(VALUES)
def test_pose_of_any_kind(value):
    with tempfile.TemporaryDirectory() as d:
        g = make_goal(Path(d) / "g")
        meta = yaml.safe_load((g / "goal.yaml").read_text())
        meta["pose"] = {"x": value, "y": 0.0, "theta": 0.0}
        (g / "goal.yaml").write_text(yaml.safe_dump(meta))
        rec = check(g)
        assert rec is None or all(np.isfinite(rec.pose))
