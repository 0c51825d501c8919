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
