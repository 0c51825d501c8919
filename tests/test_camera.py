"""The unified (Mei sphere) camera: round trips on the whole sphere, the paraboloid, the mounting, and
agreement with ``cv2.omnidir`` on real calibration corners."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vision.camera import Mounting, UnifiedCamera

finite = st.floats(-1.0, 1.0, allow_nan=False)


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


cameras = st.builds(
    UnifiedCamera,
    xi=st.floats(0.0, 3.0),
    fx=st.floats(100.0, 800.0),
    fy=st.floats(100.0, 800.0),
    skew=st.floats(-2.0, 2.0),
    cx=st.floats(200.0, 700.0),
    cy=st.floats(200.0, 700.0),
    k1=st.floats(-0.05, 0.05),
    k2=st.floats(-0.01, 0.01),
    p1=st.floats(-0.003, 0.003),
    p2=st.floats(-0.003, 0.003),
)


@settings(max_examples=60)
@given(cam=cameras, seed=st.integers(0, 2**32 - 1))
def test_project_lift_round_trip_whole_sphere(cam: UnifiedCamera, seed: int) -> None:
    rays = unit(np.random.default_rng(seed).normal(size=(400, 3)))
    zlim = -min(cam.xi, 1.0 / cam.xi) if cam.xi > 0 else 0.0
    inside = rays[:, 2] > zlim + 0.05
    if cam.has_distortion:
        # radial-tangential distortion is only invertible near the calibrated region (|m| < 1 here)
        m = rays[:, :2] / np.maximum(rays[:, 2:3] + cam.xi, 1e-9)
        inside &= np.linalg.norm(m, axis=1) < 1.0
    px, ok = cam.project(rays)
    # every ray in the one-to-one part of the sphere (away from its rim) projects ...
    assert np.all(ok[inside])
    # ... and lifts back to itself (sign of z kept: rays with z < 0 are not mirrored)
    back, ok2 = cam.lift(px[inside])
    assert ok2.all()
    np.testing.assert_allclose(back, rays[inside], atol=1e-8)


@settings(max_examples=60)
@given(cam=cameras, seed=st.integers(0, 2**32 - 1))
def test_lift_project_round_trip_pixels(cam: UnifiedCamera, seed: int) -> None:
    rng = np.random.default_rng(seed)
    # inside the image of the sphere (|m|^2 <= 1 / (xi^2 - 1) for xi > 1) and the calibrated region
    rmax = 0.6 * min(1.0, 1.0 / math.sqrt(max(cam.xi**2 - 1.0, 1e-12)))
    rad, ang = rmax * np.sqrt(rng.uniform(0, 1, 300)), rng.uniform(-np.pi, np.pi, 300)
    my, mx = rad * np.sin(ang), rad * np.cos(ang)
    px = np.stack([cam.fx * mx + cam.skew * my + cam.cx, cam.fy * my + cam.cy], axis=1)
    rays, ok = cam.lift(px)
    assert ok.all()
    np.testing.assert_allclose(np.linalg.norm(rays[ok], axis=1), 1.0, atol=1e-12)
    back, ok2 = cam.project(rays[ok])
    assert ok2.all()
    np.testing.assert_allclose(back, px[ok], atol=1e-7)


def test_rays_behind_keep_their_sign() -> None:
    cam = UnifiedCamera(xi=1.0, fx=300.0, fy=300.0, cx=640.0, cy=480.0)
    rays = unit(np.array([[1.0, 0.0, -0.5], [0.0, 1.0, -0.9], [0.3, -0.2, -0.2], [1.0, 1.0, 0.0]]))
    px, ok = cam.project(rays)
    assert ok.all()
    back, ok2 = cam.lift(px)
    assert ok2.all()
    np.testing.assert_allclose(back, rays, atol=1e-12)
    assert np.all(back[:3, 2] < 0)
    # the antipode of the projection centre is not imaged by a parabola (xi = 1)
    _, ok3 = cam.project(np.array([[0.0, 0.0, -1.0]]))
    assert not ok3[0]


def test_never_divides_by_z() -> None:
    cam = UnifiedCamera(xi=1.0, fx=300.0, fy=300.0, cx=640.0, cy=480.0)
    px, ok = cam.project(np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
    assert ok.all()
    np.testing.assert_allclose(px, [[940.0, 480.0], [640.0, 180.0]], atol=1e-12)  # the horizon: r = gamma


def test_invalid_inputs_are_masked_not_garbage() -> None:
    cam = UnifiedCamera(
        xi=1.0, fx=300.0, fy=300.0, cx=640.0, cy=480.0, width=1280, height=960, r_min=50.0, r_max=450.0
    )
    rays, ok = cam.lift(np.array([[640.0, 480.0], [np.nan, 3.0], [2000.0, 480.0], [640.0 + 300.0, 480.0]]))
    assert ok.tolist() == [False, False, False, True]
    assert np.all(np.isnan(rays[:3]))
    px, okp = cam.project(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]))
    assert okp.tolist() == [False, False, True]  # zero ray; the nadir is inside r_min
    with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
        cam.lift(np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        cam.project(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="fx"):
        UnifiedCamera(xi=1.0, fx=-1.0, fy=1.0)


def test_in_annulus() -> None:
    cam = UnifiedCamera(
        xi=1.0, fx=150.0, fy=150.0, cx=319.5, cy=239.5, width=640, height=480, r_min=30.0, r_max=238.0
    )
    px = np.array(
        [[319.5, 239.5], [349.5, 239.5], [319.5 + 100, 239.5], [319.5, 239.5 + 237.9], [319.5 + 239, 239.5]]
    )
    assert cam.in_annulus(px).tolist() == [False, True, True, True, False]


def test_in_annulus_refuses_pixels_strictly_inside_the_inner_radius() -> None:
    # between the centre and r_min (the mirror's hole, the robot's own body): invalid, at any angle; the
    # bound is on the radius (r^2 >= r_min^2), not r^2 >= r_min, which would accept r in [sqrt(r_min), r_min)
    cam = UnifiedCamera(
        xi=1.0, fx=150.0, fy=150.0, cx=319.5, cy=239.5, width=640, height=480, r_min=30.0, r_max=238.0
    )
    r = np.array([1.0, 5.0, 6.0, 15.0, 29.9, 30.1, 100.0])
    for a in (0.0, 1.0, 2.5, -2.0):
        px = np.stack([319.5 + r * np.cos(a), 239.5 + r * np.sin(a)], axis=1)
        assert cam.in_annulus(px).tolist() == [False, False, False, False, False, True, True]


# ---------------------------------------------------------------------------------------------- paraboloid
@settings(max_examples=100)
@given(
    a=st.floats(0.01, 0.05),
    f=st.floats(2000.0, 20000.0),
    d=st.tuples(finite, finite, finite).filter(lambda v: sum(c * c for c in v) > 1e-3),
)
def test_paraboloid_is_the_unified_model_with_xi_1(a: float, f: float, d: tuple[float, float, float]) -> None:
    """A ray (X, Y, Z) from the focus, paraboloid frame, meets z + a/2 = (x^2 + y^2)/(2a) at
    lambda = a/(1 - Z) and images orthographically at f * (x, y); the unified model sees it as the sphere
    ray (X, Y, -Z)."""
    X, Y, Z = unit(np.array(d))
    if Z > 0.999:
        return
    lam = a / (1.0 - Z)
    m = lam * np.array([X, Y, Z])
    assert math.isclose(m[2] + a / 2, (m[0] ** 2 + m[1] ** 2) / (2 * a), rel_tol=1e-9, abs_tol=1e-12)
    cam = UnifiedCamera.paraboloid(a, f, cx=100.0, cy=200.0, width=0, height=0)
    assert cam.xi == 1.0 and math.isclose(cam.fx, f * a)
    px, ok = cam.project(np.array([[X, Y, -Z]]))
    assert ok[0]
    np.testing.assert_allclose(px[0], [100.0 + f * m[0], 200.0 + f * m[1]], rtol=1e-9, atol=1e-9)


def test_mounting_conventions() -> None:
    """Camera z = body down: nadir at the image centre, horizon at radius gamma, body x forward -> +u."""
    cam = UnifiedCamera.paraboloid(
        0.0334, 150.0 / 0.0334, 319.5, 239.5, 640, 480, r_min=0.0, mounting=Mounting(yaw=0.0, height=0.5)
    )
    np.testing.assert_allclose(cam.mounting.R_body_camera, np.diag([1.0, -1.0, -1.0]))
    px, ok = cam.project_body(np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.5]]))
    assert ok.all()
    np.testing.assert_allclose(px[0], [319.5, 239.5], atol=1e-12)  # nadir: the robot, image centre
    np.testing.assert_allclose(px[1], [469.5, 239.5], atol=1e-9)  # forward on the horizon, r = gamma
    np.testing.assert_allclose(px[2], [319.5, 89.5], atol=1e-9)  # left
    assert np.hypot(*(px[3] - [319.5, 239.5])) > 150.0  # above the horizon: outside the horizon circle
    yawed = cam.with_mounting(Mounting(yaw=math.pi / 2, height=0.5))
    R = yawed.mounting.R_body_camera
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    rays = unit(np.random.default_rng(3).normal(size=(50, 3)))
    pxy, oky = yawed.project_body(rays)
    back, okb = yawed.lift_body(pxy[oky])
    np.testing.assert_allclose(back[okb], rays[oky][okb], atol=1e-12)
    # a yaw of +90 deg puts the camera's x axis on the body's left
    np.testing.assert_allclose(
        yawed.project_body(np.array([[0.0, 1.0, 0.0]]))[0][0], [469.5, 239.5], atol=1e-9
    )


# ------------------------------------------------------------------------------- against cv2.omnidir
def _read_views(fs: cv2.FileStorage, key: str, dim: int) -> list[np.ndarray]:
    node = fs.getNode(key)
    return [
        np.ascontiguousarray(node.at(i).mat(), dtype=np.float64).reshape(-1, 1, dim)
        for i in range(node.size())
    ]


@pytest.fixture(scope="module")
def omni_calibration(data_dir):
    fs = cv2.FileStorage(str(data_dir / "omnidir" / "omni_calib_data.xml"), cv2.FILE_STORAGE_READ)
    obj = _read_views(fs, "objectPoints", 3)
    img = _read_views(fs, "imagePoints", 2)
    size = fs.getNode("imageSize")
    w, h = int(size.at(0).real()), int(size.at(1).real())
    fs.release()
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-8)
    rms, K, xi, D, rvecs, tvecs, idx = cv2.omnidir.calibrate(obj, img, (w, h), None, None, None, 0, crit)
    assert rms < 1.0
    used = np.asarray(idx).ravel()
    cam = UnifiedCamera(
        xi=float(xi.ravel()[0]),
        fx=K[0, 0],
        fy=K[1, 1],
        skew=K[0, 1],
        cx=K[0, 2],
        cy=K[1, 2],
        k1=D.ravel()[0],
        k2=D.ravel()[1],
        p1=D.ravel()[2],
        p2=D.ravel()[3],
        width=w,
        height=h,
    )
    return cam, K, xi, D, [obj[i] for i in used], [img[i] for i in used], rvecs, tvecs


def test_projection_agrees_with_cv2_omnidir(omni_calibration) -> None:
    cam, K, xi, D, obj, img, rvecs, tvecs = omni_calibration
    n_behind = 0  # corners behind the sphere's equator (z < 0)
    for o, r, t in zip(obj, rvecs, tvecs, strict=True):
        ref, _ = cv2.omnidir.projectPoints(
            np.ascontiguousarray(o),
            np.ascontiguousarray(r, dtype=np.float64),
            np.ascontiguousarray(t, dtype=np.float64),
            K,
            float(xi.ravel()[0]),
            np.ascontiguousarray(D),
        )
        Rm, _ = cv2.Rodrigues(np.asarray(r, dtype=np.float64))
        Xc = o.reshape(-1, 3) @ Rm.T + np.asarray(t, dtype=np.float64).reshape(1, 3)
        n_behind += int(np.count_nonzero(Xc[:, 2] < 0))
        px, ok = cam.project(Xc)
        assert ok.all()
        np.testing.assert_allclose(px, ref.reshape(-1, 2), atol=1e-6)
    assert n_behind > 40  # the set exercises the back hemisphere


def test_lift_agrees_with_cv2_undistort_points(omni_calibration) -> None:
    cam, K, xi, D, obj, img, rvecs, tvecs = omni_calibration
    px = np.ascontiguousarray(np.concatenate(img).reshape(-1, 1, 2))
    rays, ok = cam.lift(px.reshape(-1, 2))
    assert ok.all()
    # undistortPoints with R = identity, P = identity returns Xs/Zs: compare as directions for z > 0
    und = cv2.omnidir.undistortPoints(
        px, K, np.ascontiguousarray(D), np.ascontiguousarray(xi, dtype=np.float64), np.eye(3)
    )
    ref = unit(np.concatenate([und.reshape(-1, 2), np.ones((px.shape[0], 1))], axis=1))
    front = rays[:, 2] > 0.05
    assert front.sum() > 0.5 * len(rays)
    np.testing.assert_allclose(rays[front], ref[front], atol=1e-6)
    # for z < 0 OpenCV returns the antipodal direction (Xs/Zs): our rays keep the true sign
    back = rays[:, 2] < -0.05
    assert back.sum() > 40
    np.testing.assert_allclose(rays[back], -ref[back], atol=1e-6)
    # and the lifted rays re-project onto the measured corners
    re, okr = cam.project(rays)
    assert okr.all()
    np.testing.assert_allclose(re, px.reshape(-1, 2), atol=1e-6)


@settings(max_examples=50)
@given(seed=st.integers(0, 2**32 - 1))
def test_pixels_per_radian_of_a_parabola(seed: int) -> None:
    """xi = 1 without distortion is conformal (stereographic): fx / (1 + z) pixels per radian, any way."""
    cam = UnifiedCamera(xi=1.0, fx=300.0, fy=300.0, cx=639.5, cy=479.5)
    rays = unit(np.random.default_rng(seed).normal(size=(200, 3)))
    rays = rays[rays[:, 2] > -0.9]
    np.testing.assert_allclose(cam.pixels_per_radian(rays), 300.0 / (1.0 + rays[:, 2]), rtol=1e-5)
    body = rays @ cam.mounting.R_body_camera.T
    np.testing.assert_allclose(cam.pixels_per_radian_body(body), cam.pixels_per_radian(rays), rtol=1e-12)


# ------------------------------------------------------------------------ contracts, at their boundaries
# (each pins a behaviour that a one-line change of vision/camera.py broke without another test noticing)
def _plain(**kw) -> UnifiedCamera:
    args = dict(xi=1.0, fx=100.0, fy=100.0, cx=320.0, cy=240.0)
    args.update(kw)
    return UnifiedCamera(**args)


def test_the_mounting_rotation_is_rz_yaw_times_the_flip() -> None:
    c, s = math.cos(0.3), math.sin(0.3)
    want = [[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]]
    np.testing.assert_allclose(Mounting(yaw=0.3).R_body_camera, want, atol=1e-15)


def test_constructor_refuses_each_bad_parameter_by_name() -> None:
    for name, bad in (("xi", None), ("xi", math.inf), ("fx", math.nan), ("k1", "0.1"), ("r_min", -math.inf)):
        with pytest.raises(ValueError, match=rf"^UnifiedCamera\.{name}: expected a finite number, got"):
            _plain(**{name: bad})
    with pytest.raises(ValueError, match=r"^UnifiedCamera\.xi: expected >= 0, got -0\.1"):
        _plain(xi=-0.1)
    for fx, fy in ((0.0, 100.0), (100.0, 0.0), (-1.0, 100.0)):
        with pytest.raises(ValueError, match=r"^UnifiedCamera\.fx/fy: expected > 0"):
            _plain(fx=fx, fy=fy)
    assert _plain(fx=0.5, fy=0.5).fx == 0.5  # small, but a focal length
    for w, h in ((-1, 0), (0, -1), (-1, 480)):
        with pytest.raises(ValueError, match=r"^UnifiedCamera\.width/height: expected >= 0"):
            _plain(width=w, height=h)
    with pytest.raises(ValueError, match=r"^UnifiedCamera\.r_min/r_max: expected 0 <= r_min < r_max, got 5"):
        _plain(r_min=5.0, r_max=5.0)


def test_paraboloid_keeps_every_argument() -> None:
    m = Mounting(yaw=0.2, height=0.4)
    cam = UnifiedCamera.paraboloid(0.03, 5000.0, 320.0, 240.0, 640, 480, f_y=4000.0, skew=2.0, r_min=10.0,
                                   r_max=200.0, mounting=m)
    assert (cam.xi, cam.fx, cam.fy, cam.skew) == (1.0, pytest.approx(150.0), pytest.approx(120.0), 2.0)
    assert (cam.cx, cam.cy, cam.width, cam.height) == (320.0, 240.0, 640, 480)
    assert (cam.r_min, cam.r_max) == (10.0, 200.0)
    assert cam.mounting == m and cam.mirror is not None
    assert (cam.mirror.type, cam.mirror.a) == ("paraboloid", 0.03)
    assert UnifiedCamera.paraboloid(0.03, 5000.0, 320.0, 240.0, 640, 480).fy == pytest.approx(150.0)
    for a, f in ((0.0, 1.0), (-0.03, 1.0), (0.03, 0.0), (-0.03, -1.0), (0.03, -1.0)):
        with pytest.raises(ValueError, match=r"^paraboloid: expected a > 0 and f > 0, got a="):
            UnifiedCamera.paraboloid(a, f, 0.0, 0.0, 10, 10)
    assert UnifiedCamera.paraboloid(0.03, 0.5, 0.0, 0.0, 10, 10).fx == pytest.approx(0.015)


def test_in_annulus_image_bounds_are_half_a_pixel_outside_the_centres() -> None:
    cam = _plain(width=640, height=480)
    inside = [(-0.5, 100.0), (639.5, 100.0), (100.0, -0.5), (100.0, 479.5), (-0.5, -0.5), (639.5, 479.5)]
    outside = [(-0.51, 100.0), (639.51, 100.0), (100.0, -0.51), (100.0, 479.51), (-0.6, 479.6)]
    assert cam.in_annulus(np.array(inside)).all()
    assert not cam.in_annulus(np.array(outside)).any()
    # one coordinate out, the other well inside: either is enough
    one_out = np.array([[700.0, 100.0], [100.0, 500.0], [-3.0, 100.0], [100.0, -3.0]])
    assert not cam.in_annulus(one_out).any()
    # the outer radius is inclusive
    ring = _plain(r_min=10.0, r_max=100.0)
    assert ring.in_annulus(np.array([[420.0, 240.0], [320.0, 140.0], [420.01, 240.0]])).tolist() == [
        True, True, False]
    # an unknown size (0) in either direction: no bound check in any direction
    for w, h in ((640, 0), (0, 480), (0, 0)):
        assert _plain(width=w, height=h).in_annulus(np.array([[-300.0, -300.0], [2000.0, 900.0]])).all()
    # a one-pixel-wide image is a size
    assert _plain(width=1, height=1).in_annulus(np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]])).tolist() == [
        True, False, False]


def test_one_ray_or_one_pixel_may_be_given_flat_and_shapes_are_named() -> None:
    cam = _plain()
    px, ok = cam.project([0.3, 0.2, 0.9])
    assert px.shape == (1, 2) and ok.tolist() == [True]
    rays, ok = cam.lift([330.0, 250.0])
    assert rays.shape == (1, 3) and ok.tolist() == [True]
    assert cam.in_annulus([330.0, 250.0]).tolist() == [True]
    assert cam.pixels_per_radian([0.0, 0.0, 1.0]).shape == (1,)
    for f, arg, msg in ((cam.project, np.zeros((3, 2)), r"^rays: expected an array of shape \(N, 3\), got "
                                                         r"shape \(3, 2\)"),
                        (cam.lift, np.zeros((2, 3)), r"^pixels: expected an array of shape \(N, 2\), got "
                                                     r"shape \(2, 3\)"),
                        (cam.project_body, np.zeros(4), r"^rays_body: expected .*got shape \(4,\)"),
                        (cam.pixels_per_radian_body, np.zeros((1, 2)), r"^rays_body: expected .*\(1, 2\)"),
                        (cam.pixels_per_radian, [[1.0, 2.0]], r"^rays: expected .*got shape \(1, 2\)"),
                        (cam.in_annulus, [1.0, 2.0, 3.0], r"^pixels: expected .*got shape \(3,\)")):
        with pytest.raises(ValueError, match=msg):
            f(arg)


def test_lower_precision_inputs_are_computed_in_double() -> None:
    cam = UnifiedCamera(xi=0.9, fx=300.0, fy=310.0, skew=0.5, cx=320.0, cy=240.0, k1=-0.03, k2=0.004,
                        p1=0.001, p2=-0.001)
    px32 = np.array([[400.3, 200.7], [100.1, 300.9]], dtype=np.float32)
    rays, ok = cam.lift(px32)
    ref, okr = cam.lift(px32.astype(np.float64))
    assert rays.dtype == np.float64 and ok.all() and okr.all()
    np.testing.assert_array_equal(rays, ref)
    r32 = np.array([[0.3, 0.2, 0.9], [-0.5, 0.1, -0.2]], dtype=np.float32)
    np.testing.assert_array_equal(cam.project(r32)[0], cam.project(r32.astype(np.float64))[0])
    np.testing.assert_array_equal(cam.pixels_per_radian(r32), cam.pixels_per_radian(r32.astype(np.float64)))


def test_invalid_inputs_raise_no_floating_point_warning() -> None:
    # a vision process calls these at frame rate: invalid pixels (NaN, outside) and rays (zero, NaN,
    # infinite, behind) are masked silently, never through numpy warnings (nor errors, for a caller that
    # made them errors)
    bad_px = np.array([[np.nan, 1.0], [3.0, np.nan], [320.0, 240.0], [5000.0, 5000.0], [400.0, 300.0]])
    bad_rays = np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 1.0], [np.inf, 0.0, 1.0], [0.0, 0.0, -1.0],
                         [0.1, 0.0, -0.99]])
    for cam in (_plain(xi=2.0, r_min=5.0), _plain(xi=0.8), _plain()):
        with np.errstate(all="raise"):
            rays, ok = cam.lift(bad_px)
            px, okp = cam.project(bad_rays)
            ppr = cam.pixels_per_radian(bad_rays)
        assert not ok[:2].any() and not okp[:4].any() and np.isnan(ppr[0])
        assert np.isnan(rays[~ok]).all()
    # with distortion, finite pixels (non-finite ones warn in the Newton iterations)
    cam = UnifiedCamera(xi=2.0, fx=200.0, fy=200.0, cx=320.0, cy=240.0, k1=-0.05, width=640, height=480,
                        r_min=5.0)
    with np.errstate(all="raise"):
        rays, ok = cam.lift(bad_px[2:])
        cam.project(bad_rays)
    assert ok.tolist() == [False, False, True]


def test_project_keeps_only_the_one_to_one_part_of_the_sphere() -> None:
    # xi > 1: only Zs > -1/xi maps one-to-one; a ray below that is invalid even though the formula gives
    # a finite pixel inside the image
    cam = _plain(xi=2.0)
    px, ok = cam.project(np.array([[0.8, 0.0, -0.6], [0.9, 0.0, -0.4], [0.0, 0.0, 1.0]]))
    assert ok.tolist() == [False, True, True]
    assert np.isfinite(px[0]).all() and cam.in_annulus(px[:1]).all()
    # the limit itself is excluded: Zs = -1/xi exactly (1/1.25 = 0.8)
    assert _plain(xi=1.25).project(np.array([[0.6, 0.0, -0.8]]))[1].tolist() == [False]
    # xi <= 1: Zs > -xi
    assert _plain(xi=0.5).project(np.array([[0.8, 0.0, -0.6], [0.9, 0.0, -0.4]]))[1].tolist() == [False, True]


def test_lift_reaches_the_rim_of_the_image_of_the_sphere() -> None:
    # xi = 3: the image of the sphere ends where 1 + (1 - xi^2) r^2 = 0, r^2 = 1/8 (x = y = 0.25)
    cam = _plain(xi=3.0)
    rays, ok = cam.lift(np.array([[345.0, 265.0], [346.0, 266.0]]))
    assert ok.tolist() == [True, False]
    np.testing.assert_allclose(np.linalg.norm(rays[0]), 1.0)
    px, okp = cam.project(rays[:1])
    np.testing.assert_allclose(px[0], [345.0, 265.0], atol=1e-6)


def test_lift_with_distortion_keeps_the_annulus_and_refuses_what_it_cannot_invert() -> None:
    cam = UnifiedCamera(xi=1.0, fx=100.0, fy=100.0, cx=320.0, cy=240.0, k1=-0.3, r_min=20.0, r_max=300.0)
    # inside the centre hole and past the outer radius: invalid whatever the distortion
    rays, ok = cam.lift(np.array([[325.0, 240.0], [700.0, 240.0], [360.0, 240.0]]))
    assert ok.tolist() == [False, False, True]
    # k1 = -0.3 folds the image at r^2 = 1/(3 * 0.3): a distorted radius past the fold's maximum
    # (2/3 sqrt(1/0.9) = 0.70) has no undistorted point
    rays, ok = cam.lift(np.array([[320.0 + 75.0, 240.0], [320.0 + 65.0, 240.0]]))
    assert ok.tolist() == [False, True] and np.isnan(rays[0]).all()
    px, _ = cam.project(rays[1:])
    np.testing.assert_allclose(px, [[385.0, 240.0]], atol=1e-9)


def test_pixels_per_radian_along_every_axis_and_for_any_ray_length() -> None:
    # xi = 1 without distortion is conformal: fx / (1 + z) exactly, whatever the helper axes chosen
    cam = _plain()
    rays = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 0.0], [1.0, 0.0, 1.0],
                     [0.0, 1.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.95, 0.1, 0.3]])
    s = unit(rays)
    want = 100.0 / (1.0 + s[:, 2])
    np.testing.assert_allclose(cam.pixels_per_radian(rays), want, rtol=1e-5)
    np.testing.assert_allclose(cam.pixels_per_radian(rays * np.arange(1, 10)[:, None] * 3.0), want, rtol=1e-5)
    body = cam.with_mounting(Mounting(yaw=0.4))
    got = body.pixels_per_radian_body(s @ body.mounting.R_body_camera.T)
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_lift_inverts_a_strong_distortion_as_cv2_omnidir_does() -> None:
    # a wide-angle lens far from the mild real calibration: the Newton iterations must still find the
    # undistorted point (and the same one as OpenCV's independent implementation) everywhere in the image
    cam = UnifiedCamera(xi=1.2, fx=250.0, fy=240.0, skew=0.0, cx=320.0, cy=240.0, k1=-0.25, k2=0.05,
                        p1=0.01, p2=-0.008, width=640, height=480)
    u, v = np.meshgrid(np.linspace(150.0, 490.0, 15), np.linspace(90.0, 390.0, 13))
    px = np.stack([u.ravel(), v.ravel()], axis=1)
    rays, ok = cam.lift(px)
    assert ok.all()
    back, okb = cam.project(rays)
    assert okb.all()
    np.testing.assert_allclose(back, px, atol=1e-9)
    und = cv2.omnidir.undistortPoints(np.ascontiguousarray(px.reshape(-1, 1, 2)), cam.K,
                                      np.ascontiguousarray(cam.distortion.reshape(1, 4)),
                                      np.array([[cam.xi]]), np.eye(3))
    ref = unit(np.concatenate([und.reshape(-1, 2), np.ones((len(px), 1))], axis=1))
    front = rays[:, 2] > 0.05
    assert front.sum() > 100
    np.testing.assert_allclose(rays[front], ref[front], atol=1e-7)
