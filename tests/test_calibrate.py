"""vision.calibrate and vision.annulus as pure functions, and the fake omnicamera's checkerboard.

Corner-level tests use synthetic corners projected with this project's camera model (no rendering, so
they are fast); detection tests render boards with the fake omnicamera (640 x 480). OpenCV's real corners
(``tests/data/omnidir/``) go through the command against ``cv2.omnidir.calibrate`` by hand, in
tests/test_camera_cli.py.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from sim_hw.omnicam import OmniRenderer, calibration_boards
from sim_hw.scene import Board, Scene, SceneConfigError
from vision import calibrate as cb
from vision.annulus import Annulus, AnnulusError, find_annulus, radii_about
from vision.camera import UnifiedCamera

CAM640 = Path(__file__).resolve().parent.parent / "config" / "cameras" / "sim_paraboloid_640.yaml"
ROOM = {"x": [-3.0, 3.0], "y": [-3.0, 3.0], "height": 2.8}
BOARD = cb.BoardSpec(8, 6, 0.04)
CRIT = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-8)


@pytest.fixture(scope="module")
def renderer():
    scene = Scene.from_config({"seed": 3, "texel": 0.01, "room": ROOM})
    return OmniRenderer(str(CAM640), scene, noise_std=1.0, blur_sigma=0.5)


def best_order(corners: np.ndarray, truth: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """The detector may start the grid at any of its four corners: the ordering nearest the truth."""
    g = corners.reshape(rows, cols, 2)
    cands = [g, g[::-1], g[:, ::-1], g[::-1, ::-1]]
    return min((c.reshape(-1, 2) for c in cands), key=lambda c: float(np.nansum((c - truth) ** 2)))


# --------------------------------------------------------------------------------- synthetic corners
def synthetic_views(cam: UnifiedCamera, n: int, seed: int, noise: float = 0.05, board=BOARD):
    """``n`` views of ``board`` around ``cam`` (sphere frame), projected with ``cam`` plus Gaussian noise;
    with the true poses."""
    rng = np.random.default_rng(seed)
    obj = board.object_points()
    centre = obj.mean(axis=0)
    views, poses = [], []
    while len(views) < n:
        az = rng.uniform(0, 2 * math.pi)
        z = rng.uniform(-0.35, 0.75)  # camera z points down: z > 0 below the horizon
        d = np.array([math.sqrt(1 - z * z) * math.cos(az), math.sqrt(1 - z * z) * math.sin(az), z])
        dist = rng.uniform(0.3, 0.55)
        normal = -d + rng.normal(0, 0.35, 3)
        normal /= np.linalg.norm(normal)
        a = np.cross(normal, [0.0, 0.0, 1.0] if abs(normal[2]) < 0.9 else [1.0, 0.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(normal, a)
        spin = rng.uniform(-0.6, 0.6)
        ex, ey = math.cos(spin) * a + math.sin(spin) * b, -math.sin(spin) * a + math.cos(spin) * b
        R = np.column_stack([ex, ey, normal])
        t = dist * d - R @ centre
        X = obj @ R.T + t
        px, ok = cam.project(X)
        if not ok.all():
            continue
        views.append(cb.View(f"v{len(views)}", px + rng.normal(0, noise, px.shape), obj.copy(),
                             np.arange(board.n), "synthetic"))
        poses.append((R, t))
    return views, poses


CAM = UnifiedCamera(xi=1.0, fx=300.0, fy=300.0, cx=639.5, cy=479.5, width=1280, height=960,
                    r_min=60, r_max=476)


def test_parse_board():
    assert cb.parse_board("6x7") == (6, 7)
    assert cb.parse_board("9X6") == (9, 6)
    for bad in ("6by7", "6x", "1x7", "6x7x8", "-6x7", ""):
        with pytest.raises(ValueError, match="COLSxROWS|2..200"):
            cb.parse_board(bad)


def test_synthetic_fit_recovers_the_camera_and_its_standard_errors_are_right():
    """Eight noisy fits of fresh corners (0.1 px), xi free and the distortion held at 0: the spread of the
    principal point, the focal length and xi matches the standard errors the fit reports (within a
    factor 2), and none is biased. A Jacobian assembled in the wrong column order, or one that keeps the
    held distortion terms' columns (xi's error then comes out 1000 times too large), fails this."""
    est = []
    for seed in range(8):
        views, _ = synthetic_views(CAM, 5, seed, noise=0.1)
        cal = cb.calibrate(views, (1280, 960), reject=False, distortion="none")
        c = cal.camera
        assert cal.distortion == "none" and cal.fixed == ("k1", "k2", "p1", "p2") and not cal.models
        assert c.distortion.tolist() == [0.0, 0.0, 0.0, 0.0] and cal.std["k1"] == 0.0
        est.append((c.cx, c.cy, c.fx, c.xi, cal.std["cx"], cal.std["cy"], cal.std["fx"], cal.std["xi"]))
        assert abs(cal.rms - 0.1 * math.sqrt(2)) < 0.03  # 2-D error of 0.1 px per axis
    e = np.array(est)
    for k in range(4):
        spread = float(np.std(e[:, k], ddof=1))
        reported = float(np.mean(e[:, 4 + k]))
        assert 0.5 < spread / reported < 2.0, (k, spread, reported)
        truth = (639.5, 479.5, 300.0, 1.0)[k]
        assert abs(np.mean(e[:, k]) - truth) < 3 * spread / math.sqrt(len(e))  # no bias


@pytest.fixture(scope="module")
def wide_views():
    """Ten views of the undistorted CAM (xi = 1), 0.05 px noise, from the blind spot to the rim."""
    views, _ = synthetic_views(CAM, 10, 1, noise=0.05)
    pts = np.vstack([v.image_points for v in views])
    r = np.hypot(pts[:, 0] - 639.5, pts[:, 1] - 479.5)
    assert r.min() < 100 and r.max() > 440  # of the annulus 60 .. 476 px
    return views


def test_free_xi_is_degenerate_with_k1_and_auto_distortion_holds_it_at_zero(wide_views):
    """For xi = 1 the projection with xi + d, fx (1 + d/2), k1 = d/2 is the same to a few 1e-4 px over
    the whole annulus: with the distortion free the corners cannot fix xi, even when they reach
    from the blind spot to the rim (the full fit: a large standard error, xi and fx correlated about 1;
    its projection is still right). With distortion="auto" (the default) the distortion-free model is
    not beaten by the full one (likelihood ratio far below the 1 % level), so k1..p2 are held at 0 and
    xi is determined (standard error < 0.002) and right; the note says why, with the full model's terms
    and their standard errors."""
    cal = cb.calibrate(wide_views, (1280, 960), reject=False)
    assert [m.model for m in cal.models] == ["none", "full"]
    none, full = cal.models
    assert full.std["xi"] > 0.05 and abs(full.corr_xi_fx) > 0.99 and not full.chosen
    # the image of the sphere is right even though xi is not: every ray lands at its true distance from
    # the (fitted) principal point, within 0.2 px, from the blind spot to the rim
    c = full.camera
    a = np.linspace(0, 2 * math.pi, 90, endpoint=False)
    for r in (80.0, 200.0, 300.0, 450.0):
        px = np.column_stack([639.5 + r * np.cos(a), 479.5 + r * np.sin(a)])
        rays, _ = CAM.lift(px)
        back, _ = c.project(rays)
        assert np.max(np.abs(np.hypot(back[:, 0] - c.cx, back[:, 1] - c.cy) - r)) < 0.2
    # auto: none
    assert cal.distortion == "none" and cal.fixed == ("k1", "k2", "p1", "p2")
    assert none.chosen and none.q == 4 and none.p > cb.MODEL_ALPHA
    assert none.gain < cb.MODEL_MIN_GAIN and none.rms == pytest.approx(cal.rms)
    assert cal.std["xi"] < 0.002 and cal.std["k1"] == 0.0
    c = cal.camera
    assert abs(c.xi - 1.0) < 3 * cal.std["xi"] + 1e-4 and abs(c.fx / 300.0 - 1) < 0.001
    assert c.distortion.tolist() == [0.0, 0.0, 0.0, 0.0]
    assert cal.model_note.startswith("distortion: none: k1, k2, p1, p2 are not supported by these corners")
    assert f"k1 {full.camera.k1:.2g} ± {full.std['k1']:.2g}" in cal.model_note
    assert not any("xi is not determined" in w for w in cb.check_calibration(cal).warnings)


@pytest.mark.parametrize("truth,expected", [
    ({"p1": 0.003, "p2": -0.002}, "tangential"),  # a lens tilted against the mirror
    ({"k1": -0.03, "k2": 0.01, "p1": 0.003, "p2": -0.002}, "full"),
], ids=["tangential", "full"])
def test_auto_distortion_keeps_the_terms_the_corners_need(truth, expected):
    """Corners of a camera with lens distortion: "auto" climbs none -> tangential -> radial -> full and
    stops at the first model the full one does not beat; the terms it keeps come out right. A ladder
    that stops at "none" regardless, skips a rung, or compares the wrong sums fails one of these."""
    cam = replace(CAM, **truth)
    views, _ = synthetic_views(cam, 6, 11, noise=0.1)
    cal = cb.calibrate(views, (1280, 960), reject=False)
    order = list(cb.DISTORTION_MODELS)
    assert cal.distortion == expected
    assert [m.model for m in cal.models] == order[: order.index(expected) + 1] + (
        [] if expected == "full" else ["full"])
    assert all(not m.chosen and m.p < cb.MODEL_ALPHA for m in cal.models if m.model != expected
               and m.model != "full")
    c = cal.camera
    for k in ("k1", "k2", "p1", "p2"):
        assert getattr(c, k) == pytest.approx(truth.get(k, 0.0), abs=0.003 if k == "k1" else 5e-4), k
    assert abs(c.cx - 639.5) < 0.5 and abs(c.fx / 300.0 - 1) < 0.005
    if expected == "full":
        assert "every simpler model fits these corners significantly worse" in cal.model_note


def test_chi2_tail_and_model_arguments():
    assert cb._chi2_sf(9.2103, 2) == pytest.approx(0.01, rel=1e-4)  # the 1 % points of chi-square
    assert cb._chi2_sf(13.2767, 4) == pytest.approx(0.01, rel=1e-4)
    assert cb._chi2_sf(0.0, 4) == 1.0 and cb._chi2_sf(1e4, 2) == 0.0
    assert cb.p_text(0.8712) == "p = 0.87" and cb.p_text(1e-30) == "p < 1e-16"
    views, _ = synthetic_views(CAM, 4, 3)
    with pytest.raises(ValueError, match="distortion model 'barrel'"):
        cb.calibrate(views, (1280, 960), distortion="barrel")
    with pytest.raises(ValueError, match="with distortion="):
        cb.calibrate(views, (1280, 960), flags=cv2.omnidir.CALIB_FIX_K1)


def test_outlier_corners_and_views_are_dropped_and_said():
    views, _ = synthetic_views(CAM, 9, 2, noise=0.05)
    views[1].image_points[[3, 17, 30]] += [6.0, -4.0]  # three bad corners
    views[5].image_points += np.random.default_rng(1).normal(0, 1.5, (BOARD.n, 2))  # a badly blurred view
    rng = np.random.default_rng(0)
    views[4].image_points[:] = views[4].image_points[rng.permutation(BOARD.n)]  # a view of the wrong board
    cal = cb.calibrate(views, (1280, 960), distortion="none")
    assert cal.first_rms > 0.3 and cal.rms < 0.1  # the noise is 0.05 px a coordinate
    res = {r.name: r for r in cal.views}
    assert res["v1"].used == BOARD.n - 3 and res["v1"].dropped == "3 corner(s) dropped as outliers"
    assert res["v4"].used == 0 and res["v4"].dropped == "view dropped: left out by OpenCV's initialisation"
    assert res["v5"].used == 0 and res["v5"].dropped.startswith("view dropped: ")
    assert all(res[f"v{i}"].used == BOARD.n and not res[f"v{i}"].dropped for i in (0, 2, 3, 6, 7, 8))
    assert any(line.startswith("v1: 3 corner(s) dropped beyond") for line in cal.dropped)
    assert any(line.startswith("v5: view dropped") for line in cal.dropped)
    assert abs(cal.camera.cx - 639.5) < 0.3 and cal.corners_used == 6 * BOARD.n + BOARD.n - 3
    # without rejection, only what OpenCV itself leaves out is out (the plain fit)
    plain = cb.calibrate(views, (1280, 960), reject=False, distortion="none")
    assert plain.rms == pytest.approx(cal.first_rms, rel=1e-9)
    assert plain.dropped == ["v4: view dropped: left out by OpenCV's initialisation"]
    assert plain.corners_used == 8 * BOARD.n


def test_too_few_views_is_refused():
    views, _ = synthetic_views(CAM, 3, 3)
    with pytest.raises(cb.CalibrationFailed, match="at least 4"):
        cb.calibrate(views, (1280, 960))


def test_coverage_and_its_warning():
    counts = cb.coverage(np.array([[100.0, 0.0], [0.0, 100.0], [-55.0, 0.0], [0.0, -190.0]]), 0.0, 0.0,
                         50.0, 200.0, rings=3, sectors=4)
    assert counts.tolist() == [[0, 0, 1, 0], [1, 1, 0, 0], [0, 0, 0, 1]]
    # every view on one side of the camera: little of the annulus is covered
    views, _ = synthetic_views(CAM, 40, 4)
    one_side = [v for v in views if np.all(v.image_points[:, 0] > 700)][:6]
    assert len(one_side) >= 4
    cal = cb.calibrate(one_side, (1280, 960), flags=cv2.omnidir.CALIB_FIX_XI, distortion="none")
    ck = cb.check_calibration(cal, CAM)
    assert ck.coverage < cb.COVERAGE_WARN
    assert any("cover" in w and "%" in w for w in ck.warnings)


def test_check_lifts_every_corner_and_agrees_with_opencv():
    views, _ = synthetic_views(CAM, 8, 5)
    cal = cb.calibrate(views, (1280, 960), flags=cv2.omnidir.CALIB_FIX_XI, distortion="none")
    ck = cb.check_calibration(cal)
    assert ck.lift_failed == 0 and ck.lift_max_px < 1e-6 and ck.opencv_max_px < 1e-6
    assert not ck.at_bound
    # an annulus that excludes the outer corners: they are counted as not lifting
    small = replace(cal.camera, r_min=0.0, r_max=250.0)
    ck2 = cb.check_calibration(cal, small)
    assert ck2.lift_failed > 0 and any("do not lift" in w for w in ck2.warnings)


def test_a_parameter_at_a_bound_is_warned():
    off = UnifiedCamera(xi=1.0, fx=300.0, fy=300.0, cx=250.0, cy=479.5, width=1280, height=960)
    views, _ = synthetic_views(off, 8, 6)
    cal = cb.calibrate(views, (1280, 960), flags=cv2.omnidir.CALIB_FIX_XI, distortion="none")
    ck = cb.check_calibration(cal)
    assert ck.at_bound == ["cx/width"]
    assert any(w.startswith("cx/width = 0.19") for w in ck.warnings)


# --------------------------------------------------------------------------------------- corner files
def test_corner_file_round_trip(tmp_path):
    views, _ = synthetic_views(CAM, 4, 7)
    keep = np.ones(BOARD.n, bool)
    keep[[0, 5, 40]] = False
    ids = np.flatnonzero(keep)
    views[2] = cb.View("partial.png", views[2].image_points[ids], BOARD.object_points(ids), ids)
    f = tmp_path / "c.yaml"
    cb.write_corner_file(f, views, BOARD, (1280, 960))
    cs = cb.read_corner_file(f, BOARD)
    assert cs.kind == "omniservo" and cs.image_size == (1280, 960) and cs.board == BOARD
    assert [v.name for v in cs.views] == [v.name for v in views]
    for a, b in zip(cs.views, views, strict=True):
        np.testing.assert_allclose(a.image_points, b.image_points, atol=1e-4)
        np.testing.assert_array_equal(a.ids, b.ids)
        np.testing.assert_allclose(a.object_points, b.object_points)


@pytest.mark.parametrize("text,expected", [
    ("format: other\n", "field 'format'"),
    ("format: omniservo-corners/1\nboard: {cols: 8, rows: 6}\n", "field 'board'"),
    ("format: omniservo-corners/1\nboard: {cols: 8, rows: 6, square: 0.04}\nimage_size: [640]\nviews: []\n",
     "field 'image_size'"),
    ("format: omniservo-corners/1\nboard: {cols: 2, rows: 2, square: 0.04}\nimage_size: [640, 480]\n"
     "views: [{image: a, corners: [[1, 2], [3, 4], [5, 6]]}]\n", "views[0].corners: expected 4 corners"),
    ("format: omniservo-corners/1\nboard: {cols: 2, rows: 2, square: 0.04}\nimage_size: [640, 480]\n"
     "views: [{image: a, corners: [[1, 2, 3], [3, 4, 5], [5, 6, 7], [7, 8, 9]]}]\n",
     "views[0].corners: expected a list of [u, v]"),
    ("format: omniservo-corners/1\nboard: {cols: 2, rows: 2, square: 0.04}\nimage_size: [640, 480]\n"
     "views: [{image: a, ids: [0, 1, 2, 7], corners: [[1, 2], [3, 4], [5, 6], [7, 8]]}]\n",
     "distinct grid indices 0..3"),
    ("format: omniservo-corners/1\nboard: {cols: 2, rows: 2, square: 0.04}\nimage_size: [640, 480]\n"
     "views: [{image: a, ids: [0, 1], corners: [[1, 2], [3, 4], [5, 6], [7, 8]]}]\n", "4 corners but 2 ids"),
    ("format: omniservo-corners/1\nboard: {cols: 2, rows: 2, square: 0.04}\nimage_size: [640, 480]\n"
     "views: [{image: a, corners: [[1, .nan], [3, 4], [5, 6], [7, 8]]}]\n", "non-finite"),
    ("{{{{", "not a corner file"),
])
def test_corner_file_errors_name_the_file_and_field(tmp_path, text, expected):
    f = tmp_path / "corners.yaml"
    f.write_text(text)
    with pytest.raises(cb.CornerFileError) as exc:
        cb.read_corner_file(f)
    assert str(f) in str(exc.value) and expected in str(exc.value)


def test_opencv_corner_file_errors(tmp_path):
    fs = cv2.FileStorage(str(tmp_path / "a.xml"), cv2.FILE_STORAGE_WRITE)
    fs.startWriteStruct("objectPoints", cv2.FILE_NODE_SEQ)
    fs.write("", np.zeros((4, 3)))
    fs.endWriteStruct()
    fs.startWriteStruct("imagePoints", cv2.FILE_NODE_SEQ)
    fs.write("", np.zeros((5, 2)))
    fs.endWriteStruct()
    fs.release()
    with pytest.raises(cb.CornerFileError, match=r"a\.xml: imagePoints\[0\]: expected 4 points"):
        cb.read_corner_file(tmp_path / "a.xml")
    fs = cv2.FileStorage(str(tmp_path / "b.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("imagePoints", np.zeros((4, 2)))
    fs.release()
    with pytest.raises(cb.CornerFileError, match=r"b\.yaml: field 'objectPoints' is missing"):
        cb.read_corner_file(tmp_path / "b.yaml")


# ------------------------------------------------------------------------------------------ detection
def test_grid_problems():
    jj, ii = np.meshgrid(np.arange(8.0), np.arange(6.0))
    g = np.stack([100 + 20 * jj + 0.8 * ii**2, 100 + 20 * ii], axis=-1)  # gently curved rows
    assert cb.grid_problem(g) == ""
    swapped = g.copy()
    swapped[2, 3], swapped[2, 4] = g[2, 4].copy(), g[2, 3].copy()
    assert "folded" in cb.grid_problem(swapped) or "jump" in cb.grid_problem(swapped)
    dup = g.copy()
    dup[4, 4] = dup[4, 5] + 0.5
    assert "apart" in cb.grid_problem(dup)
    jump = g.copy()
    jump[3, 2] += [0.0, 12.0]
    assert cb.grid_problem(jump) != ""
    nan = g.copy()
    nan[0, 0] = np.nan
    assert "finite" in cb.grid_problem(nan)


def test_whole_image_detector_adds_the_accuracy_flag_only_when_exhaustive_alone_fails(monkeypatch):
    """The two stages of the whole-image search, with OpenCV's detector replaced by a stand-in: a
    consistent grid from the exhaustive search is taken as it is (one call); nothing, or a folded grid,
    makes it search again with the accuracy flag and take that answer."""
    jj, ii = np.meshgrid(np.arange(8.0), np.arange(6.0))
    good = np.stack([100 + 20 * jj, 100 + 20 * ii], axis=-1).reshape(-1, 1, 2).astype(np.float32)
    folded = good.copy()
    folded[[10, 11]] = folded[[11, 10]]
    other = good + np.float32(0.25)
    exh, both = cv2.CALIB_CB_EXHAUSTIVE, cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    img = np.zeros((240, 320), np.uint8)
    for first, second, want, flags in ((good, other, good, [exh]), (None, other, other, [exh, both]),
                                       (folded, other, other, [exh, both]), (None, None, None, [exh, both])):
        calls = []

        def fake(image, size, flags, first=first, second=second, calls=calls):
            assert size == (8, 6)
            calls.append(flags)
            c = first if flags == exh else second
            return (c is not None), c

        monkeypatch.setattr(cv2, "findChessboardCornersSB", fake)
        got = cb._find_whole(img, 8, 6)
        assert calls == flags
        if want is None:
            assert got is None
        else:
            np.testing.assert_array_equal(got, want.reshape(-1, 2))


def test_rendered_board_is_found_where_the_renderer_puts_its_corners(renderer):
    """The board the fake camera renders, found by the detector, at the corners the renderer traces
    through its mirror (independent code): 0.15 px RMS."""
    b = Board.facing(8, 6, 0.04, (0.45, 0.1, 0.45), (0.0, 0.05, 0.6), spin=0.3)
    r = renderer.for_scene(renderer.scene.with_boards([b]))
    uv, vis = r.board_corners((0.0, 0.0, 0.0), b)
    assert vis.all()
    img = r.render((0.0, 0.0, 0.0))
    d = cb.detect_board(img, BOARD, ring=(319.5, 239.5, 30.0, 238.0))
    assert d.found and d.method == "full image" and d.keep.all()
    c = best_order(d.corners, uv, 8, 6)
    assert float(np.sqrt(np.mean(np.sum((c - uv) ** 2, axis=1)))) < 0.15


def test_board_hidden_behind_an_object_and_its_back(renderer):
    """A board behind a box is neither traced (no corner visible) nor drawn (the picture is the one
    without it, pixel for pixel); a board facing away shows its plain grey back, no pattern."""
    sc = Scene.from_config({"seed": 3, "texel": 0.01, "room": ROOM,
                            "boxes": [{"x": [0.3, 0.35], "y": [-0.3, 0.3], "z": [0.0, 1.2]}]})
    b = Board.facing(8, 6, 0.04, (0.6, 0.0, 0.5), (0.0, 0.0, 0.5))
    r = renderer.for_scene(sc.with_boards([b]))
    _, vis = r.board_corners((0.0, 0.0, 0.0), b)
    assert not vis.any()  # the box stands between
    without = renderer.for_scene(sc).render((0.0, 0.0, 0.0))
    np.testing.assert_array_equal(r.render((0.0, 0.0, 0.0)), without)
    back = Board.facing(8, 6, 0.04, (-0.6, 0.0, 0.5), (-2.0, 0.0, 0.5))  # faces away from the camera
    r2 = renderer.for_scene(renderer.scene.with_boards([back]))
    _, vis2 = r2.board_corners((0.0, 0.0, 0.0), back)
    assert not vis2.any()
    img = r2.render((0.0, 0.0, 0.0))
    px, _ = r2.project_points((0.0, 0.0, 0.0), back.corners_world())
    vals = img[np.round(px[:, 1]).astype(int), np.round(px[:, 0]).astype(int)]
    assert np.all(np.abs(vals.astype(int) - back.back) <= 5)  # the plain grey back


def test_board_config(tmp_path):
    board = {"board": [6, 7], "square": 0.05, "centre": [1.0, 0.0, 0.6], "facing": [0.0, 0.0, 0.5]}
    cfg = {"seed": 1, "room": ROOM, "texture": {"kind": "flat", "value": 60}, "boards": [board]}
    sc = Scene.from_config(cfg, source="s.yaml")
    (b,) = sc.boards
    assert (b.cols, b.rows, b.square, b.margin) == (6, 7, 0.05, 0.05)
    np.testing.assert_allclose(b.corners_world().mean(axis=0), [1.0, 0.0, 0.6], atol=1e-12)
    np.testing.assert_allclose(b.R[:, 2], [-0.99503719, 0.0, -0.09950372], atol=1e-7)  # faces the point
    rpy = Scene.from_config({**cfg, "boards": [{"board": [6, 7], "square": 0.05, "centre": [1.0, 0.0, 0.2],
                                                "rpy": [0.0, 0.0, 0.0]}]})
    np.testing.assert_allclose(rpy.boards[0].R, np.eye(3))
    for patch, field in [({"board": [1, 7]}, "boards[0].board"), ({"square": -1.0}, "boards[0]"),
                         ({"rpy": [0, 0, 0]}, "exactly one of"), ({"colour": 3}, "unknown key"),
                         ({"centre": [5.0, 0.0, 0.6]}, "not inside the room")]:
        bad = {**cfg["boards"][0], **patch}
        with pytest.raises(SceneConfigError) as exc:
            Scene.from_config({**cfg, "boards": [bad]}, source="s.yaml")
        assert "s.yaml" in str(exc.value) and field in str(exc.value)


@pytest.mark.slow
def test_small_far_boards_are_found_on_a_magnified_perspective_view(renderer):
    """A board small in the mirror image (squares of about 4 px; the whole-image detector finds
    nothing, docs/benchmarks.md) is found on a perspective view about it, twice the scale, with only a
    rough camera (xi = 1, gamma from the rim, 6 % off); the corners, mapped back and refined in the
    mirror image, are within 0.2 px. (``whole_image=False``: the command's second pass, which skips the
    whole-image search that already failed.)"""
    b = Board.facing(8, 6, 0.03, (0.2, 1.05, 0.35), (0.0, 0.0, 0.5), spin=-0.2)
    r = renderer.for_scene(renderer.scene.with_boards([b]))
    uv, vis = r.board_corners((0.0, 0.0, 0.0), b)
    assert vis.all()
    img = r.render((0.0, 0.0, 0.0))
    ring = (319.5, 239.5, 30.0, 238.0)
    guess = UnifiedCamera(xi=1.0, fx=0.7 * 238.0, fy=0.7 * 238.0, cx=319.5, cy=239.5)
    d = cb.detect_board(img, BOARD, ring=ring, guess=guess, whole_image=False)
    assert d.found and d.method == "perspective view"
    c = best_order(d.corners, uv, 8, 6)
    assert float(np.sqrt(np.mean(np.sum((c - uv) ** 2, axis=1)))) < 0.2


def test_calibration_boards_are_deterministic_and_spread():
    a = [b.centre for _, b in zip(range(12), calibration_boards(12, seed=4), strict=False)]
    b = [b.centre for _, b in zip(range(12), calibration_boards(12, seed=4), strict=False)]
    assert a == b
    az = np.mod([math.atan2(c[1], c[0]) for c in a], 2 * math.pi)
    assert np.histogram(az, bins=4, range=(0, 2 * math.pi))[0].min() >= 2  # all around the camera


# -------------------------------------------------------------------------------------------- annulus
@pytest.mark.parametrize("cam", [
    {},  # the shipped 640 camera
    {"cx": 305.2, "cy": 251.8, "valid_annulus": {"r_min": 44.0, "r_max": 221.0}},  # off-centre, other radii
])
def test_find_annulus_on_rendered_frames(renderer, cam):
    """The renderer's inner and outer radii, and its centre, from one noisy frame (within 1 px)."""
    import yaml

    base = yaml.safe_load(open(CAM640))
    base.update(cam)
    r = OmniRenderer(base, renderer.scene, noise_std=2.0)
    img = r.render((0.3, -0.2, 0.7))
    a = find_annulus(img)
    ann = base["valid_annulus"]
    assert abs(a.r_inner - ann["r_min"]) < 1.0 and abs(a.r_outer - ann["r_max"]) < 1.0
    assert math.hypot(a.cx - base["cx"], a.cy - base["cy"]) < 0.5
    assert a.concentricity < 1.0 and a.inner_support > 0.5 and a.outer_support > 0.5
    assert a.r_min == pytest.approx(a.r_inner + 2.0) and a.r_max == pytest.approx(a.r_outer - 2.0)


def test_find_annulus_refuses_images_without_a_ring():
    with pytest.raises(AnnulusError, match="no contrast"):
        find_annulus(np.zeros((240, 320), np.uint8))
    with pytest.raises(AnnulusError, match="no contrast"):
        find_annulus(np.full((240, 320), 128, np.uint8))
    disc = np.zeros((240, 320), np.uint8)
    cv2.circle(disc, (160, 120), 100, 200, -1)  # a bright disc: a rim but no blind spot
    with pytest.raises(AnnulusError, match="no central blind spot"):
        find_annulus(disc)
    ring = np.full((240, 320), 200, np.uint8)
    cv2.circle(ring, (160, 120), 60, 0, -1)  # a blind spot, but the ring fills the picture: no rim
    with pytest.raises(AnnulusError, match="no mirror rim"):
        find_annulus(ring)


def test_radii_about_another_centre():
    a = Annulus(cx=100.0, cy=100.0, r_inner=20.0, r_outer=90.0, inner_centre=(100, 100),
                outer_centre=(100, 100), inner_rms=0.1, outer_rms=0.1, inner_support=1, outer_support=1,
                margin=2.0)
    assert radii_about(a, 103.0, 104.0) == pytest.approx((27.0, 83.0))
    with pytest.raises(AnnulusError, match="no annulus about it"):
        radii_about(a, 140.0, 100.0)

