"""Epipolar geometry on the sphere: conventions (poses, epipoles, servo outputs), estimators with fixed seeds,
the real stereo rig against ``cv2.omnidir.stereoCalibrate``, arcs and conics, bad input."""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.paths import resolve_config
from vision.camera import UnifiedCamera, load_calibration
from vision.epipolar import (
    Quality,
    _general_minimal,
    _sample_fast,
    _scan_translation,
    arc_lengths,
    arc_lengths_px,
    epipolar_conic_px,
    epipolar_great_circle,
    essential_from_pose,
    estimate_relative_pose,
    geometric_outputs,
    noise_weights,
    relative_pose_from_poses,
    robust_mean,
    sampson_residuals,
    servo_outputs,
    servo_outputs_from_pose,
    wrap_angle,
)

GOAL = (0.0, 0.0, math.pi / 2)


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_err_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(Ra @ Rb.T) - 1) / 2))))


def ang_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, float(unit(a) @ unit(b))))))


def az_err_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(abs(wrap_angle(math.atan2(a[1], a[0]) - math.atan2(b[1], b[0]))))


def world_points(rng: np.random.Generator, n: int, near: float = 3.0, far: float = 6.0) -> np.ndarray:
    """Points around the goal (world frame), 3-6 m away, from the floor to 2.5 m (camera focus at 0.5 m)."""
    a = rng.uniform(-np.pi, np.pi, n)
    r = rng.uniform(near, far, n)
    return np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(0.0, 2.5, n) - 0.5], axis=1)


def body_rays(P_world: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """Unit rays (body frame of the robot at ``pose``) toward world points (z relative to the focus)."""
    x, y, th = pose
    return unit((P_world - np.array([x, y, 0.0])) @ rz(th))


def planar_scene(rng, baseline, n=200, sigma=1.7e-3, outliers=0.1):
    P = world_points(rng, n)
    psi = rng.uniform(-np.pi, np.pi)
    cur = (baseline * math.cos(psi), baseline * math.sin(psi), math.pi / 2 + rng.uniform(-0.6, 0.6))
    x1, x2 = body_rays(P, GOAL), body_rays(P, cur)
    x1 = unit(x1 + sigma * rng.normal(size=x1.shape))
    x2 = unit(x2 + sigma * rng.normal(size=x2.shape))
    k = int(outliers * n)
    x2[:k] = unit(rng.normal(size=(k, 3)))
    R, t = relative_pose_from_poses(GOAL, cur)
    return x1, x2, R, t, cur


# ------------------------------------------------------------------------------------------ conventions
def test_relative_pose_from_poses_convention() -> None:
    """x2 = R x1 + t for the body coordinates of any world point: R = Rz(pi/2 - theta), t = -Rz(theta)^T p."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        cur = (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-np.pi, np.pi))
        R, t = relative_pose_from_poses(GOAL, cur)
        np.testing.assert_allclose(R, rz(math.pi / 2 - cur[2]), atol=1e-15)
        np.testing.assert_allclose(t, -rz(cur[2]).T @ np.array([cur[0], cur[1], 0.0]), atol=1e-15)
        P = rng.normal(size=(5, 3)) * 3
        X1 = P @ rz(GOAL[2])  # body of the goal
        X2 = (P - np.array([cur[0], cur[1], 0.0])) @ rz(cur[2])
        np.testing.assert_allclose(X2, X1 @ R.T + t, atol=1e-12)
        # the epipole in the goal view toward the current position is (y, -x, 0) / d
        d = math.hypot(cur[0], cur[1])
        np.testing.assert_allclose(-R.T @ t / np.linalg.norm(t), [cur[1] / d, -cur[0] / d, 0.0], atol=1e-12)


def _poses_all_around():
    for d in (0.05, 0.7, 2.0, 7.5):
        for a in np.linspace(-np.pi, np.pi, 24, endpoint=False):
            for th in np.linspace(-np.pi, np.pi, 13):
                yield (d * math.cos(a + 0.01), d * math.sin(a + 0.01), float(th))


def test_servo_outputs_from_true_epipoles_match_geometry() -> None:
    """Noise-free: y1, y2 from the two epipoles equal y2 = atan2(x, y), y1 = wrap(y2 + theta - pi/2), 1e-9."""
    n = 0
    for x, y, th in _poses_all_around():
        R, t = relative_pose_from_poses(GOAL, (x, y, th))
        e_goal = -R.T @ t / np.linalg.norm(t)
        e_current = t / np.linalg.norm(t)
        y1, y2 = servo_outputs(e_goal, e_current)
        g1, g2 = geometric_outputs(x, y, th)
        assert abs(wrap_angle(y1 - g1)) < 1e-9 and abs(wrap_angle(y2 - g2)) < 1e-9, (x, y, th)
        assert -math.pi < y1 <= math.pi and -math.pi < y2 <= math.pi
        n += 1
    assert n == 4 * 24 * 13
    # spot values: robot on the goal's right (x > 0) facing the goal's heading
    assert geometric_outputs(1.0, 0.0, math.pi / 2) == pytest.approx((math.pi / 2, math.pi / 2))
    assert geometric_outputs(0.0, -2.0, math.pi / 2) == pytest.approx((math.pi, math.pi))


def test_servo_outputs_from_estimated_pose_match_geometry() -> None:
    """Noise-free rays through the planar estimator: the same outputs (it picks the right antipodes)."""
    rng = np.random.default_rng(1)
    P = world_points(rng, 60)
    worst = 0.0
    for x, y, th in list(_poses_all_around())[::7]:
        if math.hypot(x, y) < 0.5:
            continue
        pose = estimate_relative_pose(body_rays(P, GOAL), body_rays(P, (x, y, th)), rng=0)
        assert pose.quality == Quality.GOOD
        y1, y2 = servo_outputs_from_pose(pose)
        g1, g2 = geometric_outputs(x, y, th)
        worst = max(worst, abs(wrap_angle(y1 - g1)), abs(wrap_angle(y2 - g2)))
    assert worst < 1e-9


def test_output_kinematics_eqs_8_to_10() -> None:
    """With these outputs the paper's eqs. (9)-(10) hold: y1' = u2 - u1 sin(y1)/d, y2' = -u1 sin(y1)/d."""
    rng = np.random.default_rng(2)
    h = 1e-6
    for _ in range(50):
        x, y, th = rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-np.pi, np.pi)
        u1, u2 = rng.uniform(-1, 1), rng.uniform(-1, 1)
        y1, y2 = geometric_outputs(x, y, th)
        z1, z2 = geometric_outputs(x + h * u1 * math.cos(th), y + h * u1 * math.sin(th), th + h * u2)
        d = math.hypot(x, y)
        assert wrap_angle(z1 - y1) / h == pytest.approx(u2 - u1 * math.sin(y1) / d, abs=1e-4)
        assert wrap_angle(z2 - y2) / h == pytest.approx(-u1 * math.sin(y1) / d, abs=1e-4)


def test_servo_outputs_bad_input() -> None:
    with pytest.raises(ValueError, match="horizontal"):
        servo_outputs([0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        servo_outputs([np.nan, 0.0, 1.0], [1.0, 0.0, 0.0])


# ------------------------------------------------------------------------------------------ estimators
def test_general_full_sphere_with_outliers() -> None:
    rng = np.random.default_rng(3)
    for outl in (0.0, 0.2, 0.5):
        for trial in range(4):
            d = unit(rng.normal(size=(300, 3)))
            P = d * rng.uniform(2, 10, 300)[:, None]
            w = unit(rng.normal(size=3)) * rng.uniform(0.05, 0.5)
            R, _ = cv2.Rodrigues(w)
            t = unit(rng.normal(size=3))
            x1 = unit(P + 1.7e-3 * np.linalg.norm(P, axis=1, keepdims=True) * rng.normal(size=P.shape))
            x2 = unit(P @ R.T + t)
            x2 = unit(x2 + 1.7e-3 * rng.normal(size=x2.shape))
            k = int(outl * 300)
            x2[:k] = unit(rng.normal(size=(k, 3)))
            assert np.mean(x1[:, 2] < 0) > 0.4  # about half the rays behind
            pose = estimate_relative_pose(x1, x2, method="general", rng=trial)
            assert pose.quality == Quality.GOOD
            assert rot_err_deg(pose.R, R) < 0.1, (outl, trial)
            assert ang_deg(pose.t, t) < 0.5, (outl, trial)
            assert np.count_nonzero(pose.inliers[:k]) < 0.05 * max(k, 1) + 2  # outliers rejected
            assert pose.n_inliers > 0.9 * (300 - k)
            np.testing.assert_allclose(pose.e2, pose.t)
            np.testing.assert_allclose(pose.e1, -pose.R.T @ pose.t)


@pytest.mark.parametrize(("baseline", "max_median_deg"), [(1.0, 0.3), (0.3, 0.6), (0.1, 1.5), (0.03, 8.0)])
def test_planar_accuracy_by_baseline(baseline: float, max_median_deg: float) -> None:
    rng = np.random.default_rng(4)
    err, rot = [], []
    for trial in range(20):
        x1, x2, R, t, _ = planar_scene(rng, baseline)
        pose = estimate_relative_pose(x1, x2, method="planar", rng=trial)
        az = math.degrees(abs(wrap_angle(math.atan2(pose.t[1], pose.t[0]) - math.atan2(t[1], t[0]))))
        err.append(az)
        rot.append(rot_err_deg(pose.R, R))
        assert pose.t[2] == 0.0 and abs(pose.R[2, 2] - 1.0) < 1e-15
    assert np.median(err) < max_median_deg
    assert np.median(rot) < 0.1


@pytest.mark.parametrize("baseline", [0.01, 0.03, 0.1, 1.0])
def test_planar_sign_never_wrong(baseline: float) -> None:
    rng = np.random.default_rng(5)
    for trial in range(25):
        x1, x2, _, t, _ = planar_scene(rng, baseline)
        pose = estimate_relative_pose(x1, x2, method="planar", rng=trial)
        assert pose.t @ t > 0, (baseline, trial)


def test_general_refinement_is_seed_independent() -> None:
    """Different seeds, different winning samples: the same final pose at 0, 20 and 50 % outliers (to 1e-4,
    0.006 deg, a tenth of the noise-driven error; a leaked outlier near the gate may differ between seeds)."""
    rng = np.random.default_rng(13)
    for outl in (0.0, 0.2, 0.5):
        d = unit(rng.normal(size=(300, 3)))
        P = d * rng.uniform(2, 10, 300)[:, None]
        R, _ = cv2.Rodrigues(unit(rng.normal(size=3)) * 0.4)
        t = unit(rng.normal(size=3))
        x1 = unit(unit(P) + 1.7e-3 * rng.normal(size=P.shape))
        x2 = unit(unit(P @ R.T + t) + 1.7e-3 * rng.normal(size=P.shape))
        k = int(outl * 300)
        x2[:k] = unit(rng.normal(size=(k, 3)))
        poses = [estimate_relative_pose(x1, x2, method="general", rng=s) for s in range(4)]
        for pose in poses:
            assert pose.quality == Quality.GOOD
            assert np.max(np.abs(pose.R - poses[0].R)) < 1e-4 and np.max(np.abs(pose.t - poses[0].t)) < 1e-4
            assert rot_err_deg(pose.R, R) < 0.1 and ang_deg(pose.t, t) < 0.5


def test_general_short_baseline_scans_translation() -> None:
    """At 3 cm the cost in t is flat with several minima: the general method scans t's direction globally
    (without the scan, on these seeds: median 6.1 deg, 90th percentile 51 deg)."""
    rng = np.random.default_rng(16)
    err = []
    for trial in range(20):
        x1, x2, R, t, _ = planar_scene(rng, 0.03)
        pose = estimate_relative_pose(x1, x2, method="general", rng=trial)
        assert pose.quality == Quality.SHORT_BASELINE
        e1, e1_true = -pose.R.T @ pose.t, -R.T @ t
        err.append(max(az_err_deg(pose.t, t), az_err_deg(e1, e1_true)))
    assert np.median(err) < 5.0 and np.percentile(err, 90) < 20.0


def test_scan_translation_finds_the_baseline() -> None:
    rng = np.random.default_rng(17)
    for _ in range(10):
        d = unit(rng.normal(size=(100, 3)))
        P = d * rng.uniform(2, 10, 100)[:, None]
        R, _ = cv2.Rodrigues(rng.normal(size=3) * 0.3)
        t = unit(rng.normal(size=3))
        x1, x2 = unit(P), unit(P @ R.T + 0.05 * t)
        ts = _scan_translation(R, x1, x2, 5e-3)
        assert abs(np.linalg.norm(ts) - 1.0) < 1e-12 and ts[2] >= 0.0
        assert ang_deg(ts, np.sign(ts @ t) * t) < 10.0  # the grid is about 10 deg apart


def test_fast_sampler_draws_distinct_indices() -> None:
    rng = np.random.default_rng(14)
    for n, m in ((300, 8), (40, 8), (9, 8), (1680, 8)):
        idx = _sample_fast(rng, n, 500, m)
        assert idx.shape == (500, m) and idx.min() >= 0 and idx.max() < n
        srt = np.sort(idx, axis=1)
        assert np.all(srt[:, 1:] != srt[:, :-1])
    # every index is drawn, about equally often
    counts = np.bincount(_sample_fast(rng, 300, 4000, 8).ravel(), minlength=300)
    assert counts.min() > 0.6 * counts.mean() and counts.max() < 1.4 * counts.mean()


def test_pivoted_eight_point_solver_agrees_with_eigen_decomposition() -> None:
    rng = np.random.default_rng(15)
    d = unit(rng.normal(size=(40, 3)))
    P = d * rng.uniform(2, 10, 40)[:, None]
    R, _ = cv2.Rodrigues(np.array([0.1, -0.2, 0.3]))
    t = unit(np.array([0.3, 1.0, -0.4]))
    x1, x2 = unit(P), unit(P @ R.T + t)
    A = (x2[:, :, None] * x1[:, None, :]).reshape(-1, 9)
    idx = _sample_fast(rng, 40, 50, 8)
    ref = _general_minimal(A, idx)
    E_true = essential_from_pose(R, t)
    for pivot in (0, 4, int(np.argmax(np.abs(E_true.ravel())))):
        for project in (True, False):
            got = _general_minimal(A, idx, pivot, project=project)
            assert got.shape == (50, 3, 3)
            # noise-free minimal samples: every hypothesis is the true E up to sign and scale
            s = np.sign(np.sum(got * E_true[None], axis=(1, 2)))[:, None, None]
            G = s * got / np.linalg.norm(got, axis=(1, 2), keepdims=True)
            np.testing.assert_allclose(G, np.broadcast_to(E_true, G.shape), atol=1e-6)
    s = np.sign(np.sum(ref * E_true[None], axis=(1, 2)))[:, None, None]
    np.testing.assert_allclose(s * ref, np.broadcast_to(E_true, ref.shape), atol=1e-6)


def test_deterministic_with_seed() -> None:
    x1, x2, *_ = planar_scene(np.random.default_rng(6), 0.3)
    for method in ("planar", "general"):
        a = estimate_relative_pose(x1, x2, method=method, rng=11)
        b = estimate_relative_pose(x1, x2, method=method, rng=11)
        np.testing.assert_array_equal(a.E, b.E)
        np.testing.assert_array_equal(a.inliers, b.inliers)


def test_quality_flags() -> None:
    rng = np.random.default_rng(7)
    # no baseline: rotation only
    P = world_points(rng, 100)
    x1 = body_rays(P, GOAL)
    x2 = body_rays(P, (0.0, 0.0, 2.0))
    assert estimate_relative_pose(x1, x2, rng=0).quality == Quality.SHORT_BASELINE
    # random pairs: nothing agrees
    r1, r2 = unit(rng.normal(size=(60, 3))), unit(rng.normal(size=(60, 3)))
    q = estimate_relative_pose(r1, r2, method="general", rng=0, threshold=1e-4).quality
    assert q == Quality.TOO_FEW_INLIERS
    # all points at the focus' height: rays in the plane of motion do not determine planar motion
    P0 = P.copy()
    P0[:, 2] = 0.0
    cur = (1.0, 0.5, 1.2)
    q = estimate_relative_pose(body_rays(P0, GOAL), body_rays(P0, cur), rng=0).quality
    assert q == Quality.DEGENERATE
    # only the floor (one plane) seen by the general estimator
    Pf = P.copy()
    Pf[:, 2] = -0.5
    q = estimate_relative_pose(body_rays(Pf, GOAL), body_rays(Pf, cur), method="general", rng=0).quality
    assert q == Quality.PLANAR_SCENE
    # a good case is good
    assert estimate_relative_pose(body_rays(P, GOAL), body_rays(P, cur), rng=0).quality == Quality.GOOD


def test_bad_input_errors() -> None:
    good = unit(np.random.default_rng(8).normal(size=(20, 3)))
    with pytest.raises(ValueError, match="at least 8"):
        estimate_relative_pose(good[:7], good[:7], method="general")
    with pytest.raises(ValueError, match="at least 3"):
        estimate_relative_pose(good[:2], good[:2], method="planar")
    with pytest.raises(ValueError, match="same shape"):
        estimate_relative_pose(good, good[:10])
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        estimate_relative_pose(good[:, :2], good[:, :2])
    bad = good.copy()
    bad[4, 1] = np.nan
    with pytest.raises(ValueError, match=r"rays2: non-finite values in row\(s\) \[4\]"):
        estimate_relative_pose(good, bad)
    zero = good.copy()
    zero[3] = 0.0
    with pytest.raises(ValueError, match=r"rays1: zero-length ray\(s\) in row\(s\) \[3\]"):
        estimate_relative_pose(zero, good)
    with pytest.raises(ValueError, match="method"):
        estimate_relative_pose(good, good, method="five-point")
    with pytest.raises(ValueError, match="threshold"):
        estimate_relative_pose(good, good, threshold=-1.0)


@settings(max_examples=50)
@given(seed=st.integers(0, 2**32 - 1), eps=st.floats(1e-5, 1e-3))
def test_sampson_residual_is_an_angle(seed: int, eps: float) -> None:
    """Zero on exact correspondences; moving one ray off its epipolar great circle by a small angle eps gives
    a residual of at most eps (the correction is shared by both rays); invariant to E's scale and sign."""
    rng = np.random.default_rng(seed)
    R, _ = cv2.Rodrigues(rng.normal(size=3) * 0.3)
    t = unit(rng.normal(size=3))
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
    P = unit(rng.normal(size=(10, 3))) * rng.uniform(2, 5, (10, 1))
    x1, x2 = unit(P), unit(P @ R.T + t)
    assert np.all(np.abs(sampson_residuals(E, x1, x2)) < 1e-12)
    n = unit(x1 @ E.T)  # normals of the epipolar planes in view 2 (x2 is orthogonal to them)
    x2p = unit(x2 + math.tan(eps) * n)
    r = sampson_residuals(E, x1, x2p)
    assert np.all(np.abs(r) <= eps * (1 + 1e-3)) and np.all(np.abs(r) > 0.05 * eps)
    np.testing.assert_allclose(sampson_residuals(-3.0 * E, x1, x2p), -r, rtol=1e-9)
    stack = sampson_residuals(np.stack([E, 2 * E]), x1, x2p)
    assert stack.shape == (2, 10)
    np.testing.assert_allclose(stack[1], r, rtol=1e-9)


# ---------------------------------------------------------------------------------- the real stereo rig
@pytest.fixture(scope="module")
def stereo_rig(data_dir):
    fs = cv2.FileStorage(str(data_dir / "omnidir" / "omni_stereocalib_data.xml"), cv2.FILE_STORAGE_READ)

    def views(key: str, dim: int) -> list[np.ndarray]:
        node = fs.getNode(key)
        return [
            np.ascontiguousarray(node.at(i).mat(), dtype=np.float64).reshape(-1, 1, dim)
            for i in range(node.size())
        ]

    obj, im1, im2 = views("objectPoints", 3), views("imagePoints1", 2), views("imagePoints2", 2)
    fs.release()
    names = ("rms", "K1", "xi1", "D1", "K2", "xi2", "D2", "rvec", "tvec", "idx")
    # OpenCV's stereo calibration takes seconds; the mutation check (benchmarks/mutation.py) runs this
    # fixture once per mutant and names a folder to keep its result in: OpenCV's numbers, which no mutant
    # of this project's code changes (the suite itself computes them every time)
    cache = os.environ.get("OMNISERVO_TEST_CACHE")
    stored = Path(cache) / f"stereo_rig_{cv2.__version__}.npz" if cache else None
    if stored is not None and stored.is_file():
        with np.load(stored) as z:
            rms, K1, xi1, D1, K2, xi2, D2, rvec, tvec, idx = (z[n] for n in names)
    else:
        # 60 iterations: within 0.005 deg of the 200-iteration rig pose, in a third of the time
        crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 60, 1e-8)
        out = cv2.omnidir.stereoCalibrate(
            obj, im1, im2, (704, 576), (704, 576), None, None, None, None, None, None, 0, crit
        )
        rms, _, _, _, K1, xi1, D1, K2, xi2, D2, rvec, tvec, _, _, idx = out
        if stored is not None:
            tmp = stored.with_suffix(f".{os.getpid()}.npz")
            np.savez(tmp, **dict(zip(names, (rms, K1, xi1, D1, K2, xi2, D2, rvec, tvec, idx), strict=True)))
            os.replace(tmp, stored)
    assert rms < 0.6

    def cam(K, xi, D):
        d = D.ravel()
        return UnifiedCamera(
            xi=float(xi.ravel()[0]),
            fx=K[0, 0],
            fy=K[1, 1],
            skew=K[0, 1],
            cx=K[0, 2],
            cy=K[1, 2],
            k1=d[0],
            k2=d[1],
            p1=d[2],
            p2=d[3],
        )

    used = np.asarray(idx).ravel()
    p1 = np.concatenate([im1[i] for i in used]).reshape(-1, 2)
    p2 = np.concatenate([im2[i] for i in used]).reshape(-1, 2)
    R, _ = cv2.Rodrigues(rvec)
    return cam(K1, xi1, D1), cam(K2, xi2, D2), p1, p2, R, tvec.ravel()


@pytest.mark.slow
def test_real_stereo_rig_against_stereo_calibrate(stereo_rig) -> None:
    c1, c2, p1, p2, R, T = stereo_rig
    r1, ok1 = c1.lift(p1)
    r2, ok2 = c2.lift(p2)
    assert ok1.all() and ok2.all() and len(r1) > 1500
    pose = estimate_relative_pose(r1, r2, method="general", rng=0, threshold=2e-3)
    assert pose.quality == Quality.GOOD
    assert rot_err_deg(pose.R, R) < 0.05
    assert ang_deg(pose.t, T) < 0.05
    assert pose.n_inliers > 0.85 * len(r1)


@pytest.mark.slow
def test_real_stereo_rig_refinement_is_seed_independent(stereo_rig) -> None:
    """The general method's last refinement has a fixed loss: whatever sample wins, the same pose (the rig has
    no gross outliers, and a tenth of its corners lie past the 2e-3 rad threshold)."""
    c1, c2, p1, p2, R, T = stereo_rig
    r1, _ = c1.lift(p1)
    r2, _ = c2.lift(p2)
    poses = [estimate_relative_pose(r1, r2, method="general", rng=s, threshold=2e-3) for s in range(3)]
    for pose in poses:
        assert np.max(np.abs(pose.R - poses[0].R)) < 1e-5 and np.max(np.abs(pose.t - poses[0].t)) < 1e-5
        assert rot_err_deg(pose.R, R) < 0.05 and ang_deg(pose.t, T) < 0.05
        e1, e1_true = -pose.R.T @ pose.t, -R.T @ unit(T)
        assert max(az_err_deg(pose.t, T), az_err_deg(e1, e1_true)) < 0.02


# -------------------------------------------------------------------------------------- arcs and conics
def test_arc_lengths_zero_at_goal_and_signed_by_displacement() -> None:
    rng = np.random.default_rng(9)
    P = world_points(rng, 40)
    g = body_rays(P, GOAL)
    np.testing.assert_allclose(arc_lengths(g, g, np.eye(3)), 0.0, atol=1e-7)
    fwd = np.array([1.0, 0.0, 0.0])  # the goal's forward axis in its body frame (world +y)
    for dy, sign in ((0.4, 1.0), (-0.4, -1.0)):
        cur = (0.0, dy, math.pi / 2 + 0.3)  # displaced along the goal heading, and turned
        R, t = relative_pose_from_poses(GOAL, cur)
        c = body_rays(P, cur)
        s = arc_lengths(g, c, R)
        # the arc is the angle between the goal ray and the rotation-compensated current ray ...
        expected = [math.radians(ang_deg(a, b)) for a, b in zip(g, c @ R, strict=True)]
        np.testing.assert_allclose(s, expected, rtol=1e-6, atol=1e-7)
        assert np.all(s > 1e-3)
        # ... which lies on the epipolar great circle through the goal ray and the epipole
        e1 = -R.T @ t
        normals = unit(np.cross(e1[None, :], g))
        np.testing.assert_allclose(np.sum(normals * (c @ R), axis=1), 0.0, atol=1e-12)
        signed = arc_lengths(g, c, R, toward=fwd)
        assert np.all(np.sign(signed) == sign)
        assert robust_mean(signed) == pytest.approx(sign * robust_mean(s), rel=1e-9)


def test_arc_lengths_px_on_the_horizon() -> None:
    """Near the horizon of a xi = 1 camera one radian of arc is gamma pixels, in both directions."""
    cam = load_calibration(resolve_config("sim_paraboloid_640", "cameras"))
    az = np.array([0.0, 1.0, 2.0, -2.5])
    g = np.stack([np.cos(az), np.sin(az), np.zeros(4)], axis=1)
    up = np.stack(
        [np.cos(az) * math.cos(0.01), np.sin(az) * math.cos(0.01), np.full(4, math.sin(0.01))], axis=1
    )
    side = np.stack([np.cos(az + 0.01), np.sin(az + 0.01), np.zeros(4)], axis=1)
    for c in (up, side):
        s = arc_lengths(g, c, np.eye(3))
        np.testing.assert_allclose(s, 0.01, rtol=1e-9)
        s_px, ok = arc_lengths_px(g, c, np.eye(3), cam)
        assert ok.all()
        np.testing.assert_allclose(s_px, 150.0 * s, rtol=2e-2)
    # signed: the features rose, i.e. moved away from the floor direction and toward the ceiling
    s_down, _ = arc_lengths_px(g, up, np.eye(3), cam, toward=[0.0, 0.0, -1.0])
    s_up, _ = arc_lengths_px(g, up, np.eye(3), cam, toward=[0.0, 0.0, 1.0])
    assert np.all(s_down > 0) and np.all(s_up < 0)
    np.testing.assert_allclose(-s_up, s_down)


def test_epipolar_great_circle_and_conic() -> None:
    cam = load_calibration(resolve_config("sim_paraboloid_1280", "cameras"))
    rng = np.random.default_rng(10)
    P = world_points(rng, 5)
    cur = (0.8, -1.1, 2.0)
    R, t = relative_pose_from_poses(GOAL, cur)
    e1 = unit(-R.T @ t)
    g = body_rays(P, GOAL)
    c = body_rays(P, cur) @ R
    for gi, ci in zip(g, c, strict=True):
        pts = epipolar_great_circle(e1, gi, n=721)
        np.testing.assert_allclose(np.linalg.norm(pts, axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(pts[0], e1, atol=1e-12)
        nrm = unit(np.cross(e1, gi))
        np.testing.assert_allclose(pts @ nrm, 0.0, atol=1e-12)
        assert np.max(pts @ gi) > 1 - 1e-5 and np.max(pts @ ci) > 1 - 1e-5  # through both features
        px, ok = epipolar_conic_px(cam, e1, gi, n=721)
        assert px.shape == (721, 2) and ok.any()
        gp, _ = cam.project_body(gi[None, :])
        assert np.min(np.linalg.norm(px[ok] - gp, axis=1)) < 3.0
    with pytest.raises(ValueError, match="parallel"):
        epipolar_great_circle(e1, -e1)


def test_noise_weights() -> None:
    cam = load_calibration(resolve_config("sim_paraboloid_1280", "cameras"))
    rng = np.random.default_rng(12)
    x1, x2, R, t, _ = planar_scene(rng, 0.3)
    w = noise_weights(cam.pixels_per_radian_body(x1), cam.pixels_per_radian_body(x2))
    assert w.shape == (len(x1),) and np.all(w > 0)
    np.testing.assert_allclose(noise_weights([2.0], [2.0]), [4.0])
    pose = estimate_relative_pose(x1, x2, rng=0, weights=w)
    assert pose.quality == Quality.GOOD and rot_err_deg(pose.R, R) < 0.1 and ang_deg(pose.t, t) < 1.0
    # uniform weights are no weights
    a = estimate_relative_pose(x1, x2, rng=0, weights=np.full(len(x1), 7.0))
    b = estimate_relative_pose(x1, x2, rng=0)
    np.testing.assert_allclose(a.E, b.E, atol=1e-12)
    with pytest.raises(ValueError, match=r"weights: expected shape \(200,\)"):
        estimate_relative_pose(x1, x2, weights=w[:5])
    with pytest.raises(ValueError, match="positive"):
        estimate_relative_pose(x1, x2, weights=-w)


# ------------------------------------------------------------------ helpers, pinned by the mutation check
def _huber(v: np.ndarray, c: float) -> float:
    """An independent Huber location M-estimate (scale 1.4826 MAD), run to convergence."""
    v = v[np.isfinite(v)]
    mu = float(np.median(v))
    s = 1.4826 * float(np.median(np.abs(v - mu)))
    for _ in range(500):
        r = np.abs(v - mu) / s
        w = np.where(r <= c, 1.0, c / np.maximum(r, 1e-300))
        mu = float(np.dot(w, v) / w.sum())
    return mu


def test_robust_mean_is_the_huber_estimate() -> None:
    rng = np.random.default_rng(7)
    for v in (np.array([0.0, 0.0, 0.1, 0.3, 0.35, 5.0]), np.array([1.0, 2.0, 2.5, 3.0, 40.0, 41.0]),
              rng.normal(3.0, 0.2, 40) + (rng.random(40) < 0.2) * 4.0, np.array([-5.0, 0.1, 0.2, 0.4, 0.45])):
        for c in (1.345, 0.5, 3.0):
            want = _huber(v, c)
            kw = {} if c == 1.345 else {"c": c}
            assert robust_mean(v, iterations=200, **kw) == pytest.approx(want, abs=1e-9)
            if c == 1.345:
                assert robust_mean(v) == pytest.approx(want, abs=1e-6)  # the default c, 10 iterations
        assert abs(_huber(v, 1.345) - float(np.median(v))) > 1e-3  # the data tell Huber from the median
    assert robust_mean(np.array([0.0, 0.0, 0.1, 0.3, 0.35, 5.0]), iterations=1) != pytest.approx(
        robust_mean(np.array([0.0, 0.0, 0.1, 0.3, 0.35, 5.0])), abs=1e-6)  # (so 10 iterations do matter)
    with np.errstate(all="raise"):
        assert math.isnan(robust_mean([]))
        assert math.isnan(robust_mean([math.nan, math.inf]))
        assert robust_mean([3.0]) == 3.0
        assert robust_mean([1.0, 1.0, 1.0, 1.0, 5.0]) == 1.0  # no spread (MAD 0): the median
        assert robust_mean(np.array([2.0, 2.0, 2.0, 7.0, np.nan], dtype=np.float32)) == 2.0


def test_noise_weights_in_double() -> None:
    assert noise_weights(np.array([2.0, 1.0]), np.array([2.0, np.inf])).tolist() == [4.0, 2.0]
    k1 = np.array([301.7, 52.3], dtype=np.float32)
    k2 = np.array([120.1, 77.7], dtype=np.float32)
    w = noise_weights(k1, k2)
    assert w.dtype == np.float64
    np.testing.assert_array_equal(w, noise_weights(k1.astype(np.float64), k2.astype(np.float64)))


def test_slerp_arcs_are_even_steps_on_the_great_circle_one_arc_per_ray() -> None:
    from vision.epipolar import _slerp_arcs

    g = unit(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.2], [0.3, -0.2, 0.9], [0.0, 0.0, 1.0]]))
    c = unit(np.array([[0.0, 1.0, 0.0], [0.1, 0.9, 0.3], [0.3, -0.2, 0.9], [0.5, 0.0, -0.8]]))
    with np.errstate(all="raise"):  # a zero arc (row 2) warns about nothing
        P = _slerp_arcs(g, c, 9)
    assert P.shape == (4, 9, 3)
    np.testing.assert_allclose(np.linalg.norm(P, axis=2), 1.0)
    np.testing.assert_allclose(P[:, 0], g, atol=1e-12)
    np.testing.assert_allclose(P[:, -1], c, atol=1e-12)
    for i in range(4):
        omega = math.atan2(np.linalg.norm(np.cross(g[i], c[i])), float(g[i] @ c[i]))
        steps = np.arccos(np.clip(np.sum(P[i, 1:] * P[i, :-1], axis=1), -1.0, 1.0))
        np.testing.assert_allclose(steps, omega / 8, atol=1e-7)
        normal = np.cross(g[i], c[i])
        if np.linalg.norm(normal) > 1e-9:
            np.testing.assert_allclose(P[i] @ normal, 0.0, atol=1e-12)  # on the great circle of g and c


def test_epipolar_great_circle_defaults_direction_and_errors() -> None:
    e = np.array([1.0, 0.0, 0.0])
    x = np.array([math.cos(math.radians(44.0)), math.sin(math.radians(44.0)), 0.0])
    pts = epipolar_great_circle(e, x)
    assert pts.shape == (181, 3)  # every 2 degrees, both ends
    steps = np.arccos(np.clip(np.sum(pts[1:] * pts[:-1], axis=1), -1.0, 1.0))
    np.testing.assert_allclose(steps, math.radians(2.0), atol=1e-9)
    np.testing.assert_allclose(pts[0], e, atol=1e-12)
    # from the epipole toward the ray first: the ray (44 deg away) is the 23rd point
    np.testing.assert_allclose(pts[np.argmax(pts @ x)], x, atol=1e-9)
    assert np.argmax(pts @ x) == 22
    cam = UnifiedCamera(xi=1.0, fx=100.0, fy=100.0, cx=320.0, cy=240.0)
    px, ok = epipolar_conic_px(cam, e, x)
    assert px.shape == (361, 2) and ok.shape == (361,)
    for bad, name in (([[1.0, 0.0]], "epipole"), ([0.0, 0.0, 0.0], "epipole")):
        with pytest.raises(ValueError, match=rf"^{name}: "):
            epipolar_great_circle(bad, x)
    with pytest.raises(ValueError, match=r"^ray: rays must be finite and non-zero"):
        epipolar_great_circle(e, [np.nan, 0.0, 1.0])
    with pytest.raises(ValueError, match=r"^epipolar_great_circle: the ray is parallel to the epipole \(no "
                                         r"epipolar plane\)$"):
        epipolar_great_circle(e, -e)


def test_arc_lengths_px_per_row_validity_sampling_and_errors() -> None:
    # xi = 0.5: rays below Zs = -0.5 (camera frame; body up) have no projection; a row through there is
    # invalid, the others not
    cam = UnifiedCamera(xi=0.5, fx=100.0, fy=100.0, cx=320.0, cy=240.0)
    g = unit(np.array([[1.0, 0.0, 0.1], [0.0, 1.0, 0.0], [0.0, 0.8, 0.4]]))
    c = unit(np.array([[1.0, 0.1, 0.1], [0.0, 1.0, 0.05], [0.0, -0.8, 0.4]]))  # row 2 passes the zenith
    s_px, ok = arc_lengths_px(g, c, np.eye(3), cam)
    assert ok.tolist() == [True, True, False] and np.isnan(s_px[2]) and np.all(s_px[:2] > 0)
    # the default samples an arc at 16 points; more samples approach the true length from below
    assert np.array_equal(s_px[:2], arc_lengths_px(g[:2], c[:2], np.eye(3), cam, n_samples=16)[0])
    s2 = arc_lengths_px(g[:2], c[:2], np.eye(3), cam, n_samples=2)[0]
    s17 = arc_lengths_px(g[:2], c[:2], np.eye(3), cam, n_samples=17)[0]
    assert s2[0] < s_px[0] < s17[0] and np.all(s2 <= s_px[:2] + 1e-9) and np.all(s_px[:2] <= s17 + 1e-9)
    # R in any float type is applied in double
    R32 = np.eye(3, dtype=np.float32)
    assert np.array_equal(arc_lengths_px(g[:2], c[:2], R32, cam)[0], s_px[:2])
    with pytest.raises(ValueError, match=r"^n_samples: expected >= 2, got 1"):
        arc_lengths_px(g, c, np.eye(3), cam, n_samples=1)
    with pytest.raises(ValueError, match=r"^rays_goal: rays must be finite and non-zero"):
        arc_lengths_px(np.zeros((3, 3)), c, np.eye(3), cam)
    with pytest.raises(ValueError, match=r"^rays_current: expected shape \(N, 3\)"):
        arc_lengths_px(g, np.zeros((3, 2)), np.eye(3), cam)
    with pytest.raises(ValueError, match=r"^rays_goal and rays_current: expected the same shape, got "
                                         r"\(3, 3\) and \(2, 3\)"):
        arc_lengths_px(g, c[:2], np.eye(3), cam)


def test_arc_lengths_errors_and_rotation_in_double() -> None:
    g = unit(np.array([[1.0, 0.0, 0.1], [0.0, 1.0, 0.0]]))
    c = unit(np.array([[1.0, 0.1, 0.1], [0.0, 1.0, 0.05]]))
    R32 = np.array(_rz_test(0.3), dtype=np.float32)
    assert np.array_equal(arc_lengths(g, c, R32), arc_lengths(g, c, R32.astype(np.float64)))
    with pytest.raises(ValueError, match=r"^rays_goal: rays must be finite and non-zero"):
        arc_lengths(np.zeros((2, 3)), c, np.eye(3))
    with pytest.raises(ValueError, match=r"^rays_current: expected shape \(N, 3\), got \(2, 2\)"):
        arc_lengths(g, np.zeros((2, 2)), np.eye(3))
    with pytest.raises(ValueError, match=r"^rays_goal and rays_current: expected the same shape, got "
                                         r"\(2, 3\) and \(1, 3\)"):
        arc_lengths(g, c[:1], np.eye(3))
    with pytest.raises(ValueError, match=r"^R: expected a finite 3x3 rotation, got shape \(2, 2\)"):
        arc_lengths(g, c, np.eye(2))
    with pytest.raises(ValueError, match=r"^toward: rays must be finite and non-zero"):
        arc_lengths(g, c, np.eye(3), toward=[0.0, 0.0, 0.0])


def _rz_test(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


def test_the_translation_scan_grid_covers_the_half_sphere_evenly() -> None:
    from vision.epipolar import _half_sphere_grid

    for n in (50, 400):
        G = _half_sphere_grid(n)
        assert abs(len(G) - n) <= 1
        np.testing.assert_allclose(np.linalg.norm(G, axis=1), 1.0, atol=1e-12)
        assert np.all(G[:, 2] >= 0.0) and G[:, 2].max() > 1.0 - 1.5 / n and G[:, 2].min() < 1.5 / n
        cos = np.clip(G @ G.T, -1.0, 1.0)
        np.fill_diagonal(cos, -1.0)
        nearest = np.arccos(cos.max(axis=1))
        spacing = math.sqrt(2.0 * math.pi / n)  # the half sphere's area per point
        assert nearest.min() > 0.5 * spacing and nearest.max() < 1.5 * spacing
        # every direction of the half sphere is near a grid point
        probe = unit(np.random.default_rng(1).normal(size=(2000, 3)))
        probe[:, 2] = np.abs(probe[:, 2])
        assert np.arccos(np.clip(probe @ G.T, -1.0, 1.0)).min(axis=1).max() < 1.0 * spacing


def test_rays_of_any_length_and_float_type_are_normalised_in_double() -> None:
    g = unit(np.array([[1.0, 0.0, 0.1], [0.0, 1.0, 0.0], [0.3, 0.3, -0.9]]))
    c = unit(np.array([[1.0, 0.1, 0.1], [0.0, 1.0, 0.05], [0.3, 0.2, -0.9]]))
    R = _rz_test(0.02)
    ref = arc_lengths(g, c, R)
    np.testing.assert_allclose(arc_lengths(g * 7.0, c * 0.01, R), ref, rtol=1e-12)
    g32, c32 = g.astype(np.float32), c.astype(np.float32)
    want = arc_lengths(g32.astype(np.float64), c32.astype(np.float64), R)
    assert np.array_equal(arc_lengths(g32, c32, R), want)


def test_a_pure_rotation_or_a_plane_is_a_planar_scene_from_eight_points() -> None:
    from vision.epipolar import _is_planar_scene

    rng = np.random.default_rng(5)
    x1 = unit(rng.normal(size=(12, 3)))
    R = _rz_test(0.4)
    rot = x1 @ R.T  # a pure rotation: x2 = R x1, one homography
    pts = x1 * rng.uniform(2.0, 5.0, (12, 1))  # a 3D scene seen after a translation: no homography
    moved = unit(pts @ R.T + np.array([0.8, -0.5, 0.3]))
    for n in (8, 12):
        assert _is_planar_scene(x1[:n], rot[:n], 1e-3)
        assert not _is_planar_scene(x1[:n], moved[:n], 1e-3)
    assert not _is_planar_scene(x1[:7], rot[:7], 1e-3)  # too few to tell: not planar


def test_a_degenerate_estimate_is_all_nan_and_says_so() -> None:
    # all points at the focus' height: no planar motion fits; every field says "nothing" in its own type
    rng = np.random.default_rng(3)
    P = world_points(rng, 100)
    P[:, 2] = 0.0
    pose = estimate_relative_pose(body_rays(P, GOAL), body_rays(P, (1.0, 0.5, 1.2)), rng=0)
    assert pose.quality == Quality.DEGENERATE and not pose.ok and pose.method == "planar"
    for m in (pose.E, pose.R):
        assert m.shape == (3, 3) and np.isnan(m).all()
    for v in (pose.t, pose.e1, pose.e2):
        assert v.shape == (3,) and np.isnan(v).all()
    assert pose.e1 is not pose.e2  # two arrays: writing one does not change the other
    assert pose.inliers.dtype == bool and pose.inliers.shape == (100,) and not pose.inliers.any()
    assert pose.n_inliers == 0 and isinstance(pose.n_inliers, int)
    for x in (pose.residual_median, pose.residual_rms, pose.sigma, pose.parallax_median):
        assert isinstance(x, float) and math.isnan(x)
    assert isinstance(pose.iterations, int) and pose.iterations > 0


def test_the_translation_scan_follows_the_weights() -> None:
    # two groups of correspondences, each consistent with its own translation: the weights decide which
    # one the scan follows (a weight scales a correspondence's residual, it does not divide it)
    from vision.epipolar import _scan_translation

    rng = np.random.default_rng(2)
    ta, tb = unit(np.array([0.3, -0.4, 0.5])), unit(np.array([-0.6, 0.1, 0.4]))
    Pa, Pb = rng.normal(size=(30, 3)) * 3.0, rng.normal(size=(30, 3)) * 3.0
    x1 = unit(np.vstack([Pa, Pb]))
    x2 = unit(np.vstack([Pa + 0.3 * ta, Pb + 0.3 * tb]))
    favour_a = np.r_[np.ones(30), np.full(30, 0.1)]
    for w, want in ((favour_a, ta), (favour_a[::-1], tb)):
        t = _scan_translation(np.eye(3), x1, x2, 5e-3, w)
        assert abs(t @ want) > math.cos(math.radians(10.0))
    assert abs(_scan_translation(np.eye(3), x1[:30], x2[:30], 5e-3) @ ta) > math.cos(math.radians(10.0))
