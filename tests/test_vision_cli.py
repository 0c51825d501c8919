"""``omniservo vision estimate`` and ``omniservo goal capture/show`` on rendered images and real files."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest
import yaml

from omniservo.cli import main
from vision.goal import GoalError, load_goal, save_goal

CURRENT = (1.1, 0.9, 0.4)  # m, m, rad (world frame = goal frame)


def wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


def true_y(x, y, th):
    y2 = math.atan2(x, y)
    return wrap(y2 + th - math.pi / 2), y2


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    from omniservo.paths import resolve_config
    from sim_hw.omnicam import OmniRenderer
    from sim_hw.scenario import load_scenario

    d = tmp_path_factory.mktemp("pair")
    cam = resolve_config("sim_paraboloid_640", "cameras")
    r = OmniRenderer(str(cam), load_scenario("paper_section6").scene(), noise_std=2.0)
    cv2.imwrite(str(d / "goal.png"), r.render((0.0, 0.0, math.pi / 2)))
    cv2.imwrite(str(d / "current.png"), r.render(CURRENT, frame_index=1))
    c = yaml.safe_load(cam.read_text())
    # the same camera as an OpenCV omnidir FileStorage and as a Kalibr camchain
    fs = cv2.FileStorage(str(d / "omnidir.xml"), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.array([[c["fx"], c["skew"], c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1.0]]))
    fs.write("distortion_coefficients", np.array([c["distortion"]], np.float64))
    fs.write("xi", float(c["xi"]))
    fs.write("image_width", int(c["width"]))
    fs.write("image_height", int(c["height"]))
    fs.release()
    kalibr = {"cam0": {"camera_model": "omni", "intrinsics": [c["xi"], c["fx"], c["fy"], c["cx"], c["cy"]],
                       "distortion_model": "radtan", "distortion_coeffs": list(c["distortion"]),
                       "resolution": [c["width"], c["height"]]}}
    (d / "camchain.yaml").write_text(yaml.safe_dump(kalibr))
    return d, cam


def run(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_estimate_json(images, capsys):
    d, cam = images
    code, out, err = run(["vision", "estimate", "--calib", str(cam), "--goal", str(d / "goal.png"),
                          "--current", str(d / "current.png"), "--json"], capsys)
    assert code == 0, err
    j = json.loads(out)
    keys = ("R", "t", "heading_change_rad", "y1", "y2", "e_goal", "e_current", "s_mean", "inliers", "quality")
    assert all(k in j for k in keys)
    y1, y2 = true_y(*CURRENT)
    assert j["quality"] == "good" and j["inliers"] >= 50
    assert abs(wrap(j["y1"] - y1)) < math.radians(1) and abs(wrap(j["y2"] - y2)) < math.radians(1)
    assert abs(wrap(j["heading_change_rad"] - (CURRENT[2] - math.pi / 2))) < math.radians(0.5)
    assert np.asarray(j["R"]).shape == (3, 3) and len(j["t"]) == 3


def test_estimate_text_and_picture(images, capsys, tmp_path):
    d, cam = images
    out_png = tmp_path / "matches.png"
    code, out, err = run(["vision", "estimate", "--calib", str(cam), "--goal", str(d / "goal.png"),
                          "--current", str(d / "current.png"), "--show", str(out_png)], capsys)
    assert code == 0, err
    assert "y1, y2" in out and "quality         good" in out and "s_mean" in out
    pic = cv2.imread(str(out_png))
    assert pic is not None and pic.shape == (480, 640, 3)
    # something was drawn over the goal image
    goal = cv2.cvtColor(cv2.imread(str(d / "goal.png"), cv2.IMREAD_GRAYSCALE), cv2.COLOR_GRAY2BGR)
    assert np.count_nonzero(np.any(pic != goal, axis=2)) > 2000


@pytest.mark.parametrize("calib", ["omnidir.xml", "camchain.yaml"])
def test_estimate_with_opencv_and_kalibr_calibrations(images, capsys, calib):
    d, cam = images
    code, out, err = run(["vision", "estimate", "--calib", str(d / calib), "--goal", str(d / "goal.png"),
                          "--current", str(d / "current.png"), "--json"], capsys)
    assert code == 0, err
    j = json.loads(out)
    y1, y2 = true_y(*CURRENT)
    assert abs(wrap(j["y1"] - y1)) < math.radians(1) and abs(wrap(j["y2"] - y2)) < math.radians(1)


def test_one_line_errors(images, capsys, tmp_path):
    d, cam = images
    bad_img = tmp_path / "bad.png"
    bad_img.write_text("not an image")
    bad_cal = tmp_path / "bad.yaml"
    bad_cal.write_text("model: unified\nxi: one\n")
    cases = [
        (["--calib", str(cam), "--goal", str(d / "goal.png"), "--current", str(tmp_path / "nope.png")],
         "nope.png: no such file"),
        (["--calib", str(cam), "--goal", str(d / "goal.png"), "--current", str(bad_img)],
         "bad.png: not a readable image"),
        (["--calib", str(tmp_path / "missing.yaml"), "--goal", str(d / "goal.png"), "--current",
          str(d / "current.png")], "missing.yaml"),
        (["--calib", str(bad_cal), "--goal", str(d / "goal.png"), "--current", str(d / "current.png")],
         "bad.yaml"),
        (["--goal", str(d / "goal.png"), "--current", str(d / "current.png")], "--calib is required"),
    ]
    for args, expect in cases:
        code, out, err = run(["vision", "estimate", *args], capsys)
        assert code == 1, (args, out)
        assert err.count("\n") == 1 and err.startswith("omniservo vision estimate: error: "), err
        assert expect in err, err


def test_goal_capture_from_the_simulator_show_and_use(images, capsys, tmp_path):
    d, cam = images
    goal_dir = tmp_path / "goal"
    code, out, err = run(["goal", "capture", "--camera", "sim_paraboloid_640", "--out", str(goal_dir),
                          "--source", "sim:paper_section6"], capsys)
    assert code == 0, err
    assert "goal saved to" in out
    rec = load_goal(goal_dir)
    assert rec.pose == pytest.approx((0.0, 0.0, math.pi / 2))
    assert rec.image.shape == (480, 640) and rec.camera.fx == 150.0 and rec.camera.r_max == 238.0
    # again without --force: refused, one line
    code, out, err = run(["goal", "capture", "--camera", "sim_paraboloid_640", "--out", str(goal_dir),
                          "--source", "sim:paper_section6"], capsys)
    assert code == 1 and "already saved" in err and err.count("\n") == 1
    code, out, err = run(["goal", "show", str(goal_dir)], capsys)
    assert code == 0, err
    assert "features in the valid annulus" in out
    assert cv2.imread(str(goal_dir / "features.png")) is not None
    # the goal folder carries its calibration: --calib may be left out
    code, out, err = run(["vision", "estimate", "--goal", str(goal_dir), "--current", str(d / "current.png"),
                          "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["quality"] == "good"


def test_goal_capture_from_an_image_file_and_a_folder(images, capsys, tmp_path):
    d, cam = images
    code, out, err = run(["goal", "capture", "--camera", str(cam), "--out", str(tmp_path / "g1"),
                          "--source", str(d / "goal.png")], capsys)
    assert code == 0, err
    np.testing.assert_array_equal(load_goal(tmp_path / "g1").image, cv2.imread(str(d / "goal.png"), -1))
    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), np.zeros((480, 640), np.uint8))
    cv2.imwrite(str(folder / "b.png"), cv2.imread(str(d / "current.png"), -1))
    code, out, err = run(["goal", "capture", "--camera", str(cam), "--out", str(tmp_path / "g2"),
                          "--source", str(folder)], capsys)
    assert code == 0, err
    assert load_goal(tmp_path / "g2").image.mean() > 10  # the last image of the folder
    code, out, err = run(["goal", "capture", "--camera", str(cam), "--out", str(tmp_path / "g3"),
                          "--source", str(tmp_path / "none.png")], capsys)
    assert code == 1 and "none.png" in err and err.count("\n") == 1
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((240, 320), np.uint8))
    code, out, err = run(["goal", "capture", "--camera", str(cam), "--out", str(tmp_path / "g4"),
                          "--source", str(small)], capsys)
    assert code == 1 and "320x240" in err


def test_goal_folder_errors(images, tmp_path):
    d, cam = images
    from vision.camera import load_calibration

    camera = load_calibration(cam)
    with pytest.raises(GoalError, match="no such goal folder"):
        load_goal(tmp_path / "none")
    (tmp_path / "empty").mkdir()
    with pytest.raises(GoalError, match="goal.yaml: missing"):
        load_goal(tmp_path / "empty")
    g = save_goal(tmp_path / "g", cv2.imread(str(d / "goal.png"), -1), camera, stamp_ns=5)
    assert load_goal(g).stamp_ns == 5 and load_goal(g).pose is None
    meta = yaml.safe_load((g / "goal.yaml").read_text())
    (g / "goal.yaml").write_text(yaml.safe_dump({**meta, "format": "other/9"}))
    with pytest.raises(GoalError, match="field 'format'"):
        load_goal(g)
    (g / "goal.yaml").write_text(yaml.safe_dump({**meta, "stamp_ns": "yesterday"}))
    with pytest.raises(GoalError, match="field 'stamp_ns'"):
        load_goal(g)
    (g / "goal.yaml").write_text(yaml.safe_dump(meta))
    cv2.imwrite(str(g / "image.png"), np.zeros((10, 10), np.uint8))
    with pytest.raises(GoalError, match="image is 10x10"):
        load_goal(g)
    with pytest.raises(GoalError, match="goal image is 10x10"):
        save_goal(tmp_path / "h", np.zeros((10, 10), np.uint8), camera)


def test_commands_are_registered_and_run_as_a_process():
    out = subprocess.run([sys.executable, "-m", "omniservo", "vision", "estimate", "--help"],
                         capture_output=True, text=True, check=True).stdout
    assert "--calib" in out and "--show" in out and "--json" in out
    out = subprocess.run([sys.executable, "-m", "omniservo", "goal", "capture", "--help"],
                         capture_output=True, text=True, check=True).stdout
    assert "sim:SCENARIO" in out
