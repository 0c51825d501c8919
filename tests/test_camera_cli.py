"""``omniservo camera calibrate / mask / check`` through the command, on frames of the fake omnicamera,
OpenCV's real omnidir corners, video files, image folders and a stand-in V4L2 device.

The rendered calibration set (8 views of an 8 x 6 board, 640 x 480, sensor noise and blur) is rendered
and calibrated once per session; tests that need no detection read the corners that run wrote. Bad input
runs in-process through ``omniservo.cli.main``; one test runs the installed command in its own process.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from omniservo.cli import main
from vision.camera import load_calibration

ROOT = Path(__file__).resolve().parent.parent
CAM640 = ROOT / "config" / "cameras" / "sim_paraboloid_640.yaml"
ROOM = {"x": [-3.0, 3.0], "y": [-3.0, 3.0], "height": 2.8}
CRIT = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-8)


def run(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def one_line_error(err: str, command: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.startswith(f"omniservo camera {command}: error:")]
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture(scope="session")
def scene():
    from sim_hw.scene import Scene

    return Scene.from_config({"seed": 3, "texel": 0.01, "room": ROOM})


N_VIEWS = 8


@pytest.fixture(scope="session")
def board_pictures(tmp_path_factory, scene):
    """8 rendered views of one 8 x 6 board (0.04 m squares) around the 640 x 480 paraboloid camera
    (xi = 1, gamma 150 px, no lens distortion), rendered once per session."""
    from sim_hw.omnicam import OmniRenderer, render_calibration_views

    d = tmp_path_factory.mktemp("boards")
    r = OmniRenderer(str(CAM640), scene, noise_std=1.0, blur_sigma=0.5)
    for i, (_, img, _) in enumerate(render_calibration_views(r, N_VIEWS, seed=0)):
        cv2.imwrite(str(d / f"board_{i:02d}.png"), img)
    return d


@pytest.fixture(scope="session")
def small_pictures(tmp_path_factory, scene):
    """320 x 240 pictures (a quarter of the pixels; detection that finds nothing costs the most): of
    the room without a board, and with an 8 x 6 board."""
    from sim_hw.omnicam import OmniRenderer, render_calibration_views

    d = tmp_path_factory.mktemp("small")
    cam = yaml.safe_load(CAM640.read_text())
    cam.update(width=320, height=240, fx=75.0, fy=75.0, cx=159.5, cy=119.5,
               valid_annulus={"r_min": 15.0, "r_max": 119.0})
    r = OmniRenderer(cam, scene, noise_std=1.0)
    (d / "room").mkdir()
    (d / "boards").mkdir()
    cv2.imwrite(str(d / "room" / "room_0.png"), r.render((0.0, 0.1, 0.0)))
    for i, (_, img, _) in enumerate(render_calibration_views(r, 1, seed=1, distance=(0.25, 0.3))):
        cv2.imwrite(str(d / "boards" / f"board_{i}.png"), img)
    return d


@pytest.fixture(scope="session")
def calibrated(tmp_path_factory, board_pictures):
    """``camera calibrate FOLDER --board 8x6 --square 0.04 --out cam.yaml --json``, once: (the folder of
    its outputs, its JSON)."""
    import contextlib
    import io

    d = board_pictures
    out = tmp_path_factory.mktemp("calib")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["camera", "calibrate", str(d), "--board", "8x6", "--square", "0.04", "--out",
                     str(out / "cam.yaml"), "--json"])
    assert code == 0
    return out, json.loads(buf.getvalue())


def calibrate_json(argv, capsys) -> dict:
    code, out, err = run(["camera", "calibrate", *argv, "--json"], capsys)
    assert code == 0, err
    return json.loads(out)


def true_projection_error(cam) -> float:
    """Largest distance (px) between where the renderer's camera and ``cam`` put the rays of the
    annulus (a grid of radii and azimuths over the valid annulus)."""
    truth = replace(load_calibration(CAM640), r_min=0.0, r_max=math.inf)
    free = replace(cam, r_min=0.0, r_max=math.inf, width=0, height=0)
    a = np.linspace(0, 2 * math.pi, 72, endpoint=False)
    worst = 0.0
    for r in np.linspace(32, 236, 12):
        px = np.column_stack([319.5 + r * np.cos(a), 239.5 + r * np.sin(a)])
        rays, _ = truth.lift(px)
        back, ok = free.project(rays)
        assert ok.all()
        worst = max(worst, float(np.max(np.linalg.norm(back - px, axis=1))))
    return worst


# -------------------------------------------------------------------------------------------- calibrate
@pytest.mark.slow
def test_calibrate_recovers_the_renderer_camera(calibrated):
    """The issue's test, through the command with its defaults (xi free, --distortion auto): every board
    found, RMS <= 0.2 px, the principal point within 0.5 px, gamma (fx, fy) within 0.5 %, xi within
    0.01, and every ray of the annulus within 0.5 px of where the renderer's camera puts it. The
    renderer's lens has no distortion: the full model does not fit the corners significantly better,
    so k1..p2 are held at 0 (with them free, xi trades off against gamma and k1 and is not determined;
    see test_calibrate_distortion_full_shows_xi_undetermined)."""
    folder, j = calibrated
    n = N_VIEWS
    assert j["images"]["given"] == n and j["images"]["found"] == n and j["images"]["used"] == n
    assert not j["images"]["not_found"] and not j["images"]["rejected"]
    assert j["rms_px"] <= 0.2 and j["corners"]["used"] >= n * 44
    c = j["camera"]
    assert math.hypot(c["cx"] - 319.5, c["cy"] - 239.5) < 0.5
    assert abs(c["fx"] / 150.0 - 1) < 0.005 and abs(c["fy"] / 150.0 - 1) < 0.005
    assert abs(c["xi"] - 1.0) < 0.01 and j["std_errors"]["xi"] < 0.01 and not j["xi_fixed"]
    assert c["distortion"] == [0.0, 0.0, 0.0, 0.0] and j["fixed"] == ["k1", "k2", "p1", "p2"]
    dist = j["distortion"]
    assert dist["model"] == "none" and dist["chosen_by"] == "auto"
    assert [(m["model"], m["chosen"]) for m in dist["comparison"]] == [("none", True), ("full", False)]
    assert dist["comparison"][0]["p"] > 0.01 and dist["comparison"][1]["xi_std"] > 0.05
    assert dist["note"].startswith("distortion: none: k1, k2, p1, p2 are not supported by these corners")
    assert not any("xi is not determined" in w for w in j["warnings"])
    cam = load_calibration(folder / "cam.yaml")
    assert true_projection_error(cam) < 0.5
    # the valid annulus came from the pictures: the renderer's 30 .. 238 px less the 2 px margins
    pp = j["annulus"]["about_principal_point"]
    assert abs(pp["r_min"] - 32.0) < 2.0 and abs(pp["r_max"] - 236.0) < 2.0
    assert j["checks"]["lift_failed"] == 0 and j["checks"]["lift_reproject_max_px"] < 1e-6
    assert j["checks"]["opencv_vs_omniservo_max_px"] < 1e-6
    assert j["checks"]["coverage"] >= 0.5 and not any("cover" in w for w in j["warnings"])
    assert sorted(Path(f).name for f in j["written"]) == ["cam.corners.yaml", "cam.omnidir.yaml", "cam.yaml"]
    info = yaml.safe_load((folder / "cam.yaml").read_text())["calibration"]
    assert info["distortion"] == "none" and info["distortion_chosen_by"] == "auto"


def test_calibrate_distortion_full_shows_xi_undetermined(calibrated, capsys, tmp_path):
    """--distortion full (OpenCV's default model) on the same corners: xi is free in name only (standard
    error > 0.05, correlation with fx about 1) and the run says so and what to do; the projection is
    still within 0.5 px everywhere."""
    folder, _ = calibrated
    j = calibrate_json(["--corners", str(folder / "cam.corners.yaml"), "--distortion", "full", "--out",
                        str(tmp_path / "full.yaml")], capsys)
    assert j["distortion"] == {"model": "full", "chosen_by": "--distortion", "note": None, "comparison": []}
    assert j["fixed"] == [] and j["std_errors"]["xi"] > 0.05 and j["corr_xi_fx"] > 0.99
    assert any("xi is not determined" in w and "--distortion none" in w for w in j["warnings"])
    assert true_projection_error(load_calibration(tmp_path / "full.yaml")) < 0.5


@pytest.mark.parametrize("model,free", [("none", []), ("tangential", ["p1", "p2"]), ("radial", ["k1", "k2"])],
                         ids=["none", "tangential", "radial"])
def test_calibrate_parabolic_with_each_distortion_model(calibrated, capsys, model, free):
    """--parabolic (xi = 1 fixed, the renderer's mirror) with each --distortion model: gamma within
    0.5 %, the principal point within 0.5 px, RMS <= 0.2 px; the terms the model holds are exactly 0
    and listed as fixed, the ones it frees are fitted (near 0: the renderer's lens has none)."""
    calibrated, _ = calibrated
    j = calibrate_json(["--corners", str(calibrated / "cam.corners.yaml"), "--parabolic", "--distortion",
                        model], capsys)
    c = j["camera"]
    terms = dict(zip(("k1", "k2", "p1", "p2"), c["distortion"], strict=True))
    assert c["xi"] == 1.0 and j["xi_fixed"] and j["fixed"] == ["xi"] + [k for k in terms if k not in free]
    assert all(v == 0.0 for k, v in terms.items() if k not in free)
    assert all(0 < abs(terms[k]) < 0.01 for k in free)
    assert j["distortion"] == {"model": model, "chosen_by": "--distortion", "note": None, "comparison": []}
    assert abs(c["fx"] / 150.0 - 1) < 0.005 and abs(c["fy"] / 150.0 - 1) < 0.005
    assert math.hypot(c["cx"] - 319.5, c["cy"] - 239.5) < 0.5 and j["rms_px"] <= 0.2
    assert not any("xi is not determined" in w for w in j["warnings"])


def test_calibrate_outputs_load(calibrated):
    calibrated, j = calibrated
    cam = load_calibration(calibrated / "cam.yaml")
    omni = load_calibration(calibrated / "cam.omnidir.yaml")  # OpenCV FileStorage
    for k in ("xi", "fx", "fy", "skew", "cx", "cy", "k1", "k2", "p1", "p2"):
        assert getattr(omni, k) == pytest.approx(getattr(cam, k), rel=1e-12, abs=1e-12)
    assert [cam.xi, cam.fx, cam.fy, cam.skew, cam.cx, cam.cy, *cam.distortion] == pytest.approx(
        [j["camera"][k] for k in ("xi", "fx", "fy", "skew", "cx", "cy")] + j["camera"]["distortion"])
    assert (cam.width, cam.height) == (640, 480) and 30 < cam.r_min < 35 and 233 < cam.r_max < 238
    info = yaml.safe_load((calibrated / "cam.yaml").read_text())["calibration"]
    assert info["views"] == N_VIEWS and info["board"] == {"cols": 8, "rows": 6, "square": 0.04}


def test_calibrate_text_and_pictures_from_the_corner_file(calibrated, board_pictures, tmp_path, capsys):
    """The corners written next to the calibration, with the pictures found through their relative
    names, and the defaults: the same fit and the same annulus as the run on the pictures; the text
    tables (views, parameters, the distortion models compared) and the pictures."""
    folder, first = calibrated
    pics = tmp_path / "pics"
    code, out, err = run(["camera", "calibrate", "--corners", str(folder / "cam.corners.yaml"), "--board",
                          "8x6", "--square", "0.04", "--show", str(pics)], capsys)
    assert code == 0, err
    lines = [" ".join(ln.split()) for ln in out.splitlines()]
    for text in ("board_00.png", "RMS", "parameter", "std error", "horizon radius", "annulus:", "coverage",
                 f"pictures: {N_VIEWS + 1}", "distortion: none: k1, k2, p1, p2 are not supported"):
        assert text in out, text
    assert "k1 0 fixed" in lines and "p2 0 fixed" in lines
    assert any(ln.startswith("none - ") and ln.endswith("<- chosen") for ln in lines)
    assert any(ln.startswith("full k1, k2, p1, p2 ") for ln in lines)
    xi_line = next(ln.split() for ln in lines if ln.startswith("xi "))
    c = first["camera"]
    assert float(xi_line[1]) == pytest.approx(c["xi"], abs=1e-5)  # the same fit
    cx_line = next(ln.split() for ln in lines if ln.startswith("cx "))
    assert float(cx_line[1]) == pytest.approx(c["cx"], abs=1e-3)
    pp = first["annulus"]["about_principal_point"]
    assert f"r_min {pp['r_min']:.1f}, r_max {pp['r_max']:.1f} px" in out  # the same annulus
    files = sorted(p.name for p in pics.iterdir())
    assert "coverage.png" in files and len(files) == N_VIEWS + 1
    src = cv2.cvtColor(cv2.imread(str(board_pictures / "board_03.png"), cv2.IMREAD_GRAYSCALE),
                       cv2.COLOR_GRAY2BGR)
    pic = cv2.imread(str(pics / "003_board_03.png"))
    assert pic.shape == src.shape
    green = (pic[:, :, 1] > 200) & (pic[:, :, 0] < 60) & (pic[:, :, 2] < 60)  # detected corners
    red = (pic[:, :, 2] > 200) & (pic[:, :, 0] < 60) & (pic[:, :, 1] < 60)  # re-projected corners
    assert green.sum() > 200 and red.sum() > 100
    cov = cv2.imread(str(pics / "coverage.png"))
    reddish = (cov[:, :, 2].astype(int) - cov[:, :, 1]) > 60  # cells without a corner
    assert 1000 < reddish.sum() < 0.7 * cov.shape[0] * cov.shape[1]


def opencv_by_hand(data_dir):
    """cv2.omnidir.calibrate on OpenCV's real corners, as its sample runs it (flags 0)."""
    fs = cv2.FileStorage(str(data_dir / "omnidir" / "omni_calib_data.xml"), cv2.FILE_STORAGE_READ)

    def views(key, dim):
        node = fs.getNode(key)
        return [np.ascontiguousarray(node.at(i).mat(), dtype=np.float64).reshape(-1, 1, dim)
                for i in range(node.size())]

    obj, img = views("objectPoints", 3), views("imagePoints", 2)
    fs.release()
    return cv2.omnidir.calibrate(obj, img, (1280, 960), None, None, None, 0, CRIT)


@pytest.mark.slow
def test_opencv_real_corners_through_the_corner_file_path(data_dir, capsys, tmp_path):
    """OpenCV's real omnidir corners (a real catadioptric camera; its lens has strong tangential
    distortion) through the corner-file path. --no-reject with the default --distortion auto: every
    simpler model fits significantly worse, so all four terms stay free and the fit is OpenCV's own
    (flags 0), every parameter of it. (The outlier rounds on these corners: docs/benchmarks.md; on
    corners with known outliers: tests/test_calibrate.py.)"""
    f = str(data_dir / "omnidir" / "omni_calib_data.xml")
    rms, K, xi, D, _, _, idx = opencv_by_hand(data_dir)
    plain = calibrate_json(["--corners", f, "--no-reject", "--board", "6x9", "--square", "0.2", "--out",
                            str(tmp_path / "real.yaml")], capsys)
    assert plain["rms_px"] == pytest.approx(rms, rel=0.01) and plain["fits_after_first"] == 0
    c = plain["camera"]
    np.testing.assert_allclose([c["fx"], c["fy"], c["skew"], c["cx"], c["cy"]],
                               [K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]], rtol=1e-6, atol=1e-6)
    assert c["xi"] == pytest.approx(float(xi.ravel()[0]), rel=1e-6)
    np.testing.assert_allclose(c["distortion"], D.ravel(), rtol=1e-5, atol=1e-9)
    assert plain["images"]["used"] == len(np.ravel(idx)) == 15 and plain["corners"]["used"] == 15 * 54
    assert not plain["dropped"]
    dist = plain["distortion"]
    assert dist["model"] == "full" and [m["model"] for m in dist["comparison"]] == [
        "none", "tangential", "radial", "full"]
    assert all(m["p"] < 1e-6 and m["rms_gain_of_full"] > 0.03 for m in dist["comparison"][:3])
    assert dist["note"].startswith("distortion: full (k1, k2, p1, p2 free): every simpler model")
    assert plain["annulus"] is None and any("camera mask" in w for w in plain["warnings"])
    # no pictures, no grid ids: the camera files are written, the corner file is not
    assert sorted(Path(p).name for p in plain["written"]) == ["real.omnidir.yaml", "real.yaml"]
    assert load_calibration(tmp_path / "real.yaml").fx == pytest.approx(c["fx"])


# ---------------------------------------------------------------------------------- calibrate: bad input
def bad_calibrate(argv, capsys, tmp_path) -> str:
    out = tmp_path / "out"
    out.mkdir(exist_ok=True)
    code, so, err = run(["camera", "calibrate", *argv, "--out", str(out / "cam.yaml"), "--show",
                         str(tmp_path / "pics")], capsys)
    assert code == 2, err
    assert not any(out.iterdir()) and not (tmp_path / "pics").exists()  # nothing written
    return one_line_error(err, "calibrate")


def test_bad_input_empty_folder(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    msg = bad_calibrate([str(tmp_path / "empty"), "--board", "8x6", "--square", "0.04"], capsys, tmp_path)
    assert "empty: no images in this folder" in msg


def test_bad_input_files_that_are_not_images(tmp_path, capsys):
    (tmp_path / "notes.png").write_text("not a picture")
    msg = bad_calibrate([str(tmp_path / "notes.png"), "--board", "8x6", "--square", "0.04"], capsys, tmp_path)
    assert "notes.png: not a readable image" in msg
    msg = bad_calibrate([str(tmp_path / "missing.png"), "--board", "8x6", "--square", "0.04"], capsys,
                        tmp_path)
    assert "missing.png: no such file or folder" in msg


def test_bad_input_pictures_of_different_sizes(tmp_path, capsys):
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((48, 64), np.uint8))
    cv2.imwrite(str(tmp_path / "b.png"), np.zeros((60, 80), np.uint8))
    msg = bad_calibrate([str(tmp_path / "a.png"), str(tmp_path / "b.png"), "--board", "8x6", "--square",
                         "0.04"], capsys, tmp_path)
    assert "b.png: 80x60 px; expected 64x48" in msg


@pytest.mark.slow
def test_bad_input_board_in_no_picture_or_too_few(small_pictures, tmp_path, capsys):
    """A picture without the board (the room; or a --board that is not the board's: the same search,
    and the same message, which says to check --board): the whole picture and then perspective views
    about board-like places are searched, nothing is found, nothing is written. One picture with the
    board: fewer than the minimum."""
    msg = bad_calibrate([str(small_pictures / "room" / "room_0.png"), "--board", "9x7", "--square", "0.04"],
                        capsys, tmp_path)
    assert "a 9x7 board was found in none of the 1 picture(s): check --board" in msg
    assert "a board of 7 x 8 squares is 6x7" in msg
    one = [str(p) for p in sorted((small_pictures / "boards").iterdir())]
    msg = bad_calibrate([*one, "--board", "8x6", "--square", "0.04"], capsys, tmp_path)
    assert "found in 1 of 1 picture(s); at least 4 are needed" in msg


def test_bad_input_wrong_board_and_square(small_pictures, tmp_path, capsys):
    files = [str(p) for p in sorted((small_pictures / "boards").iterdir())][:1]
    for board, square, expected in (("8by6", "0.04", "--board '8by6': expected COLSxROWS"),
                                    ("1x6", "0.04", "--board '1x6': expected 2..200"),
                                    ("8x6", "-1", "--square '-1': expected the side of one square"),
                                    ("8x6", "abc", "--square 'abc'")):
        msg = bad_calibrate([*files, "--board", board, "--square", square], capsys, tmp_path)
        assert expected in msg
    msg = bad_calibrate(files, capsys, tmp_path)
    assert "--board COLSxROWS is required" in msg


def test_bad_input_corner_files(data_dir, calibrated, tmp_path, capsys):
    calibrated, _ = calibrated
    f = tmp_path / "c.yaml"
    head = "format: omniservo-corners/1\nimage_size: [640, 480]\n"
    f.write_text(head + "board: {cols: 2, rows: 2, square: 0.04}\n"
                 "views:\n  - image: a.png\n    corners: [[1, 2, 3], [3, 4, 5], [5, 6, 7], [7, 8, 9]]\n")
    msg = bad_calibrate(["--corners", str(f)], capsys, tmp_path)
    assert str(f) in msg
    assert "views[0].corners: expected a list of [u, v] (2 numbers each), got shape (4, 3)" in msg
    f.write_text(head + "board: {cols: 3, rows: 2, square: 0.04}\n"
                 "views:\n  - image: a.png\n    corners: [[1, 2], [3, 4], [5, 6], [7, 8]]\n")
    msg = bad_calibrate(["--corners", str(f)], capsys, tmp_path)
    assert "expected 6 corners (3 x 2, row by row) or 'ids', got 4" in msg
    xml = str(data_dir / "omnidir" / "omni_calib_data.xml")
    assert "--board 6x7 means 42" in bad_calibrate(["--corners", xml, "--board", "6x7"], capsys, tmp_path)
    assert "the file's squares are 0.2" in bad_calibrate(["--corners", xml, "--board", "6x9", "--square",
                                                          "0.04"], capsys, tmp_path)
    assert "--square says 0.05" in bad_calibrate(["--corners", xml, "--square", "0.05"], capsys, tmp_path)
    msg = bad_calibrate(["--corners", str(calibrated / "cam.corners.yaml"), "--board", "6x7"], capsys,
                        tmp_path)
    assert "the file's board is 8x6; --board says 6x7" in msg
    msg = bad_calibrate(["--corners", xml, str(calibrated / "cam.yaml")], capsys, tmp_path)
    assert "either IMAGES or --corners" in msg
    msg = bad_calibrate(["--corners", str(tmp_path / "nope.yaml")], capsys, tmp_path)
    assert "nope.yaml: no such corner file" in msg


def test_bad_output_folder_is_refused_before_any_work(board_pictures, tmp_path, capsys):
    d = board_pictures
    code, _, err = run(["camera", "calibrate", str(d), "--board", "8x6", "--square", "0.04", "--out",
                        str(tmp_path / "no" / "cam.yaml")], capsys)
    assert code == 2 and "the folder" in one_line_error(err, "calibrate") and "does not exist" in err
    assert "[  1/" not in err  # refused before detection
    with pytest.raises(SystemExit) as exc:  # argparse's own error
        main(["camera", "calibrate", str(d), "--board", "8x6", "--square", "0.04", "--distortion", "barrel"])
    assert exc.value.code == 2 and "--distortion: invalid choice: 'barrel'" in capsys.readouterr().err


def test_the_installed_command_in_its_own_process(tmp_path):
    """``omniservo camera calibrate`` as a user runs it (its own process, the console entry point): bad
    input exits with status 2, one line on stderr naming the folder, nothing on stdout, nothing
    written."""
    (tmp_path / "empty").mkdir()
    out = tmp_path / "out"
    out.mkdir()
    p = subprocess.run([sys.executable, "-m", "omniservo", "camera", "calibrate", str(tmp_path / "empty"),
                        "--board", "8x6", "--square", "0.04", "--out", str(out / "cam.yaml")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.strip().splitlines() == [
        f"omniservo camera calibrate: error: {tmp_path / 'empty'}: no images in this folder (expected "
        + p.stderr.split("(expected ", 1)[1].strip()]
    assert not any(out.iterdir())


# ------------------------------------------------------------------------------------------------- mask
@pytest.fixture(scope="session")
def mask_frames(tmp_path_factory, scene):
    """One frame of the shipped 640 camera and one of an off-centre camera with other radii."""
    from sim_hw.omnicam import OmniRenderer

    d = tmp_path_factory.mktemp("mask")
    base = yaml.safe_load(CAM640.read_text())
    other = {**base, "cx": 305.2, "cy": 251.8, "valid_annulus": {"r_min": 44.0, "r_max": 221.0}}
    out = {}
    for name, cam in (("shipped", base), ("offcentre", other)):
        img = OmniRenderer(cam, scene, noise_std=2.0, blur_sigma=0.6).render((0.4, -0.3, 1.0))
        cv2.imwrite(str(d / f"{name}.png"), img)
        (d / f"{name}.yaml").write_text(yaml.safe_dump(cam, sort_keys=False))
        out[name] = (d / f"{name}.png", d / f"{name}.yaml", cam)
    return out


@pytest.mark.parametrize("name", ["shipped", "offcentre"])
def test_mask_recovers_the_renderers_radii(mask_frames, name, capsys):
    png, _, cam = mask_frames[name]
    code, out, err = run(["camera", "mask", str(png), "--json"], capsys)
    assert code == 0, err
    j = json.loads(out)
    ann = cam["valid_annulus"]
    assert abs(j["r_inner"] - ann["r_min"]) < 2.0 and abs(j["r_outer"] - ann["r_max"]) < 2.0
    assert math.hypot(j["cx"] - cam["cx"], j["cy"] - cam["cy"]) < 1.0
    assert j["written"] == []


def test_mask_with_calibration_writes_the_radii(mask_frames, tmp_path, capsys):
    png, cam_yaml, cam = mask_frames["offcentre"]
    calib = tmp_path / "cam.yaml"
    shutil.copy(cam_yaml, calib)
    new = tmp_path / "new.yaml"
    code, out, err = run(["camera", "mask", str(png), "--calib", str(calib), "--out", str(new), "--show",
                          str(tmp_path / "mask.png"), "--margin", "3"], capsys)
    assert code == 0, err
    for text in ("ring centre", "blind spot", "mirror rim", "principal point", "wrote"):
        assert text in out
    m = load_calibration(new)
    assert abs(m.r_min - (44.0 + 3.0)) < 2.0 and abs(m.r_max - (221.0 - 3.0)) < 2.0
    assert (m.cx, m.fx, m.mounting.height, m.mirror.a) == (305.2, 150.0, 0.5, 0.0334)  # the rest is kept
    pic = cv2.imread(str(tmp_path / "mask.png"))
    assert pic is not None and pic.shape == (480, 640, 3)
    assert np.count_nonzero((pic[:, :, 1] > 200) & (pic[:, :, 0] < 80) & (pic[:, :, 2] < 80)) > 500  # circles
    # in place, the project YAML: only the annulus changes
    code, out, err = run(["camera", "mask", str(png), "--calib", str(calib), "--out", str(calib), "--json"],
                         capsys)
    assert code == 0, err
    j = json.loads(out)
    assert j["centre_offset_px"] < 1.0 and j["written"] == [str(calib)]
    before, after = yaml.safe_load(cam_yaml.read_text()), yaml.safe_load(calib.read_text())
    assert after["valid_annulus"]["r_min"] == pytest.approx(j["about_principal_point"]["r_min"], abs=1e-3)
    assert {k: v for k, v in after.items() if k != "valid_annulus"} == \
        {k: v for k, v in before.items() if k != "valid_annulus"}
    # the margin moves the radii by itself
    code, out, _ = run(["camera", "mask", str(png), "--json", "--margin", "0"], capsys)
    j0 = json.loads(out)
    assert j0["r_min"] == pytest.approx(j0["r_inner"]) and j0["r_max"] == pytest.approx(j0["r_outer"])


def test_mask_bad_input(mask_frames, tmp_path, capsys):
    png, cam_yaml, _ = mask_frames["shipped"]
    for argv, expected in (
        ([str(png), "--out", str(tmp_path / "x.yaml")], "--out needs --calib"),
        ([str(tmp_path / "none.png")], "none.png: no such file"),
        ([str(png), "--calib", str(tmp_path / "nocal.yaml")], "nocal.yaml: no such file"),
        ([str(png), "--margin", "-1"], "--margin -1.0: expected 0..50 px"),
    ):
        code, _, err = run(["camera", "mask", *argv], capsys)
        assert code == 2 and expected in one_line_error(err, "mask"), err
    black = tmp_path / "black.png"
    cv2.imwrite(str(black), np.zeros((480, 640), np.uint8))
    code, _, err = run(["camera", "mask", str(black)], capsys)
    assert code == 2 and "no contrast" in one_line_error(err, "mask")
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((240, 320), np.uint8))
    code, _, err = run(["camera", "mask", str(small), "--calib", str(cam_yaml)], capsys)
    assert code == 2 and "320x240 px; the calibration" in one_line_error(err, "mask")
    # an OpenCV calibration is not overwritten with the project's YAML
    omni = tmp_path / "omni.yaml"
    fs = cv2.FileStorage(str(omni), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.array([[150.0, 0, 319.5], [0, 150.0, 239.5], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.zeros((1, 4)))
    fs.write("xi", 1.0)
    fs.release()
    before = omni.read_bytes()
    code, _, err = run(["camera", "mask", str(png), "--calib", str(omni), "--out", str(omni)], capsys)
    assert code == 2 and "OpenCV omnidir file" in one_line_error(err, "mask")
    assert omni.read_bytes() == before
    # ... but may be written elsewhere as one
    code, _, err = run(["camera", "mask", str(png), "--calib", str(omni), "--out", str(tmp_path / "p.yaml")],
                       capsys)
    assert code == 0, err
    assert load_calibration(tmp_path / "p.yaml").r_min > 30


# ------------------------------------------------------------------------------------------------ check
def check_json(argv, capsys) -> dict:
    code, out, err = run(["camera", "check", *argv, "--json"], capsys)
    assert code == 0, err
    return json.loads(out)


@pytest.fixture(scope="session")
def frames(scene):
    from sim_hw.omnicam import OmniRenderer

    r = OmniRenderer(str(CAM640), scene, noise_std=1.5)
    return [r.render((0.02 * i, 0.0, 0.1 * i), frame_index=i) for i in range(16)]


def test_check_on_a_folder(frames, tmp_path, capsys):
    """A folder named by ns stamps at 20 fps with one frame missing and one repeated: the rate, the gap,
    the repeat; the calibration's annulus and horizon drawn on the saved frame."""
    d = tmp_path / "frames"
    d.mkdir()
    t0 = 1_700_000_000_000_000_000
    k = 0
    for i, img in enumerate(frames):
        if i == 6:
            continue  # a dropped frame: a 100 ms gap
        cv2.imwrite(str(d / f"{t0 + i * 50_000_000}.png"), frames[i - 1] if i == 11 else img)
        k += 1
    save = tmp_path / "check.png"
    j = check_json(["--source", str(d), "--calib", str(CAM640), "--save", str(save)], capsys)
    assert j["frames"] == k == 15 and j["kind"] == "file/folder"
    assert j["resolutions"] == [{"width": 640, "height": 480, "channels": 1, "frames": 15}]
    t = j["timing"]
    assert t["interval_median_ms"] == pytest.approx(50.0)
    assert t["gaps"] == 1 and t["frames_missing_in_gaps"] == 1
    assert t["fps"] == pytest.approx(14 / 0.75) and t["stamps"] == "the file names (ns)"
    assert j["frames_repeated"] == 1 and any("repeated" in w for w in j["warnings"])
    assert j["horizon_radius_px"] == pytest.approx(150.0, abs=0.01)
    assert j["annulus"]["r_min"] == 30.0 and j["device"] is None
    pic = cv2.imread(str(save))
    yellow = (pic[:, :, 1] > 200) & (pic[:, :, 2] > 200) & (pic[:, :, 0] < 80)
    assert yellow.sum() > 500  # the horizon circle (2 pi 150 px long)
    # without a calibration the annulus is found in the frame, and the horizon cannot be drawn
    j = check_json(["--source", str(d), "--save", str(save)], capsys)
    assert j["annulus"]["from"] == "found in the saved frame" and abs(j["annulus"]["r_min"] - 32.0) < 2.0
    assert j["horizon_radius_px"] is None and any("horizon is not drawn" in w for w in j["warnings"])


def test_check_on_a_video_file(frames, tmp_path, capsys, monkeypatch):
    video = tmp_path / "cam.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (640, 480))
    assert w.isOpened()
    for img in frames:
        w.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    w.release()
    monkeypatch.chdir(tmp_path)  # the default --save goes into the current folder
    code, out, err = run(["camera", "check", "--source", str(video), "--calib", "sim_paraboloid_640"], capsys)
    assert code == 0, err
    flat = " ".join(out.split())
    for text in ("16 frames", "640x480, 3 channel(s)", "25.00 fps", "the video's time stamps", "gaps 0",
                 "not reported (not a device)", "horizon radius 150.0 px", "saved camera_check.png"):
        assert text in flat, text
    assert (tmp_path / "camera_check.png").is_file()
    j = check_json(["--source", str(video), "--seconds", "0.5", "--save", str(tmp_path / "c.png")], capsys)
    assert j["frames"] == 13  # 0, 40, ..., 480 ms
    assert j["timing"]["fps"] == pytest.approx(25.0, rel=1e-3) and j["timing"]["jitter_std_ms"] < 0.1


class FakeDevice:
    """Stands in for a V4L2 camera in cv2.VideoCapture: frames paced at about 30 fps, and the controls a
    UVC camera reports."""

    def __init__(self, frames, *args):
        import time

        self.frames, self.i, self.time = frames, 0, time
        self.props = {cv2.CAP_PROP_FRAME_WIDTH: 640.0, cv2.CAP_PROP_FRAME_HEIGHT: 480.0,
                      cv2.CAP_PROP_FPS: 30.0, cv2.CAP_PROP_FOURCC: float(cv2.VideoWriter_fourcc(*"YUYV")),
                      cv2.CAP_PROP_EXPOSURE: 156.0, cv2.CAP_PROP_AUTO_EXPOSURE: 1.0, cv2.CAP_PROP_GAIN: 32.0,
                      cv2.CAP_PROP_BRIGHTNESS: -1.0}

    def isOpened(self):  # noqa: N802 (OpenCV's name)
        return True

    def set(self, prop, value):
        self.props[prop] = float(value)
        return True

    def get(self, prop):
        return self.props.get(prop, -1.0)

    def read(self):
        self.time.sleep(1 / 30)
        img = cv2.cvtColor(self.frames[self.i % len(self.frames)], cv2.COLOR_GRAY2BGR)
        self.i += 1
        return True, img

    def release(self):
        pass


def test_check_on_a_device_reports_its_controls(frames, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cv2, "VideoCapture", lambda *a: FakeDevice(frames, *a))
    j = check_json(["--source", "/dev/video0", "--seconds", "0.4", "--calib", str(CAM640), "--save",
                    str(tmp_path / "dev.png")], capsys)
    assert j["kind"] == "device" and j["frames"] >= 3
    assert j["timing"]["stamps"] == "arrival times" and j["timing"]["fps"] > 0
    dev = j["device"]["start"]
    assert dev["exposure"] == 156.0 and dev["gain"] == 32.0 and dev["auto_exposure"] == 1.0
    assert dev["fourcc"] == "YUYV" and dev["fps"] == 30.0 and dev["brightness"] is None  # not reported
    assert j["resolutions"][0]["width"] == 640 and (tmp_path / "dev.png").is_file()
    code, out, err = run(["camera", "check", "--source", "/dev/video0", "--seconds", "0.2", "--save",
                          str(tmp_path / "dev.png")], capsys)
    assert code == 0, err
    lines = {" ".join(ln.split()) for ln in out.splitlines()}
    assert {"exposure 156.0", "gain 32.0", "pixel format YUYV", "auto exposure 1.0"} <= lines


def test_check_bad_input(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    for argv, expected in (
        (["--source", str(tmp_path / "nothing")], "no such file, folder or camera"),
        (["--source", str(tmp_path / "empty")], "no images"),
        (["--source", str(tmp_path), "--seconds", "-1"], "--seconds -1.0: expected 0 < S <= 3600"),
        (["--source", str(tmp_path), "--save", str(tmp_path / "no" / "x.png")], "does not exist"),
        (["--source", str(tmp_path), "--calib", str(tmp_path / "nocal.yaml")], "nocal.yaml: no such file"),
    ):
        code, _, err = run(["camera", "check", *argv], capsys)
        assert code == 2 and expected in one_line_error(err, "check"), err
