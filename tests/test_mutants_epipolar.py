"""Epipolar geometry on the sphere (vision/epipolar.py): behaviour pinned where the mutation check
(benchmarks/mutation.py) found single-line bugs that ``tests/test_epipolar.py`` did not catch.

Exact results on constructed inputs: the rotation exponential against Rodrigues' formula, the Fibonacci grid
of the translation scan, the homography test of a planar scene at its 90 % bound, arcs between opposite rays,
signed arc lengths for rays exactly along or against ``toward`` (no floating-point warnings), inputs of any
length and of other types, the servo outputs' input checks and their messages, the robust mean in double.
The estimator's stages as documented: the quality flags on given singular values (each bound just inside
and just outside), the weighted inlier sets, the number of hypotheses drawn, and, through spies on the
module's helpers (each records its calls and calls the real function), the local optimisation's re-fits,
the preemptive ranking and pivoted solve, and what the refinements are given; Levenberg-Marquardt's damping
and stopping rule, try by try. All data are constructed or drawn with fixed seeds.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

import vision.epipolar as epipolar_module
from vision.camera import UnifiedCamera
from vision.epipolar import (
    Quality,
    _cheirality,
    _depths,
    _finish,
    _general_design,
    _general_linear,
    _general_minimal,
    _half_sphere_grid,
    _is_planar_scene,
    _lm,
    _median,
    _n_iterations,
    _planar_design,
    _planar_E,
    _planar_h,
    _planar_linear,
    _planar_minimal,
    _planar_residuals,
    _planar_scan_psi,
    _planar_step,
    _sample,
    _sample_fast,
    _sampson_jac,
    _slerp_arcs,
    _so3_exp,
    arc_lengths,
    arc_lengths_px,
    epipolar_great_circle,
    essential_from_pose,
    estimate_relative_pose,
    robust_mean,
    sampson_residuals,
    servo_outputs,
    wrap_angle,
)

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))  #: the turn between consecutive points of a Fibonacci lattice


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotate_about(x: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """``x`` rotated by ``angle`` about the unit ``axis`` (Rodrigues)."""
    return (x * math.cos(angle) + np.cross(axis, x) * math.sin(angle)
            + axis * float(axis @ x) * (1.0 - math.cos(angle)))


def general_scene(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n noise-free correspondences all around the sphere for a general motion, and its E."""
    P = unit(rng.normal(size=(n, 3))) * rng.uniform(2.0, 8.0, (n, 1))
    R = cv2.Rodrigues(np.array([0.1, -0.25, 0.3]))[0]
    t = unit(np.array([0.4, 1.0, -0.3]))
    return unit(P), unit(P @ R.T + t), essential_from_pose(R, t)


def planar_e(h: np.ndarray) -> np.ndarray:
    """The essential matrix [[0, 0, a], [0, 0, b], [c, d, 0]] of planar parameters h = (a, b, c, d)."""
    a, b, c, d = h
    return np.array([[0.0, 0.0, a], [0.0, 0.0, b], [c, d, 0.0]])


# ----------------------------------------------------------------------------------------- wrap_angle
def test_wrap_angle_returns_floats_for_scalars_and_arrays_for_arrays() -> None:
    """Scalars (Python, numpy, 0-d arrays) give a Python float, arrays (any shape, one element too) an array
    of that shape; the result lies in (-pi, pi], pi itself included."""
    for a in (3.5, 7, np.float64(-4.0), np.array(2.0 * math.pi + 0.5)):
        w = wrap_angle(a)
        assert type(w) is float
        assert w == pytest.approx(math.remainder(float(a), 2.0 * math.pi), abs=1e-12)
    assert wrap_angle(math.pi) == math.pi and wrap_angle(-math.pi) == math.pi and wrap_angle(0.0) == 0.0
    for a in (np.array([3.5]), np.array([-4.0, 0.25, 3.0 * math.pi]), np.full((2, 3), 10.0)):
        w = wrap_angle(a)
        assert isinstance(w, np.ndarray) and w.shape == a.shape
        assert np.all((w > -math.pi) & (w <= math.pi))
        np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)


def test_wrap_angle_of_single_precision_values_is_computed_in_double() -> None:
    """float32 angles are wrapped in double: the same bits as the float64 angle of the same value."""
    a32 = np.array([3.5, -4.0, 100.25, 1e-3, -7.1], dtype=np.float32)
    w = wrap_angle(a32)
    assert w.dtype == np.float64
    np.testing.assert_array_equal(w, wrap_angle(a32.astype(np.float64)))
    assert wrap_angle(np.float32(100.25)) == wrap_angle(100.25)


# ------------------------------------------------------------------------------ essential matrix, residuals
def test_essential_from_pose_is_unit_norm_in_double_and_zero_for_no_translation() -> None:
    """E = [t]x R scaled to unit Frobenius norm for any length of t (short baselines too), computed in
    double for float32 inputs; t = 0 gives the zero matrix, without a floating-point warning."""
    R = cv2.Rodrigues(np.array([0.1, -0.25, 0.3]))[0]
    t = np.array([0.04, 0.1, -0.03])  # |[t]x R| = sqrt 2 |t| < 1
    E = essential_from_pose(R, t)
    assert np.linalg.norm(E) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(E, np.cross(t, R.T).T / (math.sqrt(2.0) * np.linalg.norm(t)), atol=1e-15)
    R32, t32 = R.astype(np.float32), t.astype(np.float32)
    for a, b in ((R32, t32), (R32, t32.astype(np.float64)), (R32.astype(np.float64), t32)):
        np.testing.assert_array_equal(essential_from_pose(a, b),
                                      essential_from_pose(a.astype(np.float64), b.astype(np.float64)))
    with np.errstate(all="raise"):
        np.testing.assert_array_equal(essential_from_pose(R, np.zeros(3)), np.zeros((3, 3)))


def test_sampson_residual_is_the_constraint_over_the_tangent_gradients() -> None:
    """r = x2^T E x1 / sqrt(|P2 E x1|^2 + |P1 E^T x2|^2) with P = I - x x^T the projections on the tangent
    planes of the unit rays; a float32 E is used in double."""
    rng = np.random.default_rng(38)
    x1, x2 = unit(rng.normal(size=(20, 3))), unit(rng.normal(size=(20, 3)))
    E = rng.normal(size=(3, 3))
    c = np.einsum("ni,ij,nj->n", x2, E, x1)
    g2 = x1 @ E.T - c[:, None] * x2  # P2 E x1
    g1 = x2 @ E - c[:, None] * x1  # P1 E^T x2
    want = c / np.sqrt(np.sum(g1 * g1, axis=1) + np.sum(g2 * g2, axis=1))
    np.testing.assert_allclose(sampson_residuals(E, x1, x2), want, rtol=1e-12)
    E32 = E.astype(np.float32)
    np.testing.assert_array_equal(sampson_residuals(E32, x1, x2),
                                  sampson_residuals(E32.astype(np.float64), x1, x2))


# ------------------------------------------------------------------------------------------- _so3_exp
@pytest.mark.parametrize("w", [
    (0.3, -0.5, 0.7),  # every component non-zero, so every entry has both its first- and second-order term
    (-1.1, 0.4, 0.9),
    (2.0, 1.5, -1.0),  # past pi/2
    (0.02, -0.03, 0.01),  # small, but far above the series branch
    (0.0, 0.0, 0.6),
])
def test_so3_exp_is_rodrigues_rotation(w: tuple[float, float, float]) -> None:
    """exp([w]x) is the rotation by |w| about w: equal to OpenCV's Rodrigues, orthonormal with det 1, and it
    fixes w itself."""
    wv = np.array(w)
    R = _so3_exp(wv)
    np.testing.assert_allclose(R, cv2.Rodrigues(wv)[0], atol=1e-13)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-13)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-13)
    np.testing.assert_allclose(R @ wv, wv, atol=1e-13)


def test_so3_exp_at_tiny_angles_is_the_second_order_series() -> None:
    """Below |w| = 1e-12 the exponential is its series I + K + K^2 / 2 (K = [w]x), exactly: the first-order
    term with coefficient 1, the second-order one with 1/2 (the limits of sin(th)/th and (1-cos th)/th^2)."""
    x, y = 1e-13, 2e-13  # z = 0: the off-diagonal (0, 1) and (1, 0) entries are the second-order term alone
    R = _so3_exp(np.array([x, y, 0.0]))
    expected = np.array([[1.0, 0.5 * x * y, y], [0.5 * x * y, 1.0, -x], [-y, x, 1.0]])
    np.testing.assert_allclose(R, expected, rtol=1e-12, atol=0.0)
    np.testing.assert_array_equal(np.diag(R), 1.0)
    assert np.array_equal(_so3_exp(np.zeros(3)), np.eye(3))


# ----------------------------------------------------------------------------------- _half_sphere_grid
@pytest.mark.parametrize("n", [50, 200])
def test_half_sphere_grid_is_a_fibonacci_lattice(n: int) -> None:
    """The scan grid is the upper half of a 2n-point Fibonacci lattice: heights z_k = 1 - (k + 1/2) / n for
    k = 0 .. n - 1, each point turned by the golden angle pi (3 - sqrt 5) from the previous one
    (counter-clockwise about z)."""
    G = _half_sphere_grid(n)
    assert G.shape == (n, 3)
    np.testing.assert_allclose(G[:, 2], 1.0 - (np.arange(n) + 0.5) / n, atol=1e-15)
    az = np.arctan2(G[:, 1], G[:, 0])
    turn = np.mod(np.diff(az), 2.0 * np.pi)
    np.testing.assert_allclose(turn, GOLDEN_ANGLE, atol=1e-9)
    assert az[0] == pytest.approx(0.5 * GOLDEN_ANGLE, abs=1e-12)


# --------------------------------------------------------------------------------- planar parametrisation
def test_planar_h_broadcasts_with_the_parameters_on_the_last_axis() -> None:
    """(a, b, c, d) = (sin psi, -cos psi, sin(phi - psi), cos(phi - psi)) element-wise, the four parameters
    on the last axis: scalars give (4,), (2, 3) arrays (2, 3, 4), a scalar phi goes with an array psi."""
    h = _planar_h(np.float64(0.7), np.float64(0.2))
    np.testing.assert_allclose(h, [math.sin(0.2), -math.cos(0.2), math.sin(0.5), math.cos(0.5)], atol=1e-15)
    phi = np.array([[0.1, -0.4, 2.0], [1.0, 0.0, -3.0]])
    psi = np.array([[0.3, 1.2, -2.2], [-0.5, 3.0, 0.9]])
    for p, want_phi in ((phi, phi), (0.25, np.full((2, 3), 0.25))):
        H = _planar_h(p, psi)
        assert H.shape == (2, 3, 4)
        np.testing.assert_allclose(H[..., 0], np.sin(psi), atol=1e-15)
        np.testing.assert_allclose(H[..., 1], -np.cos(psi), atol=1e-15)
        np.testing.assert_allclose(H[..., 2], np.sin(want_phi - psi), atol=1e-15)
        np.testing.assert_allclose(H[..., 3], np.cos(want_phi - psi), atol=1e-15)


def test_planar_residuals_are_the_sampson_residuals_of_the_planar_essential_matrix() -> None:
    """The fast planar path equals :func:`sampson_residuals` of E = [[0, 0, a], [0, 0, b], [c, d, 0]], signs
    included, for several hypotheses at once, for rays that do and rays that do not satisfy them."""
    rng = np.random.default_rng(21)
    x1 = unit(rng.normal(size=(30, 3)))
    H = _planar_h(np.array([0.3, -1.2, 2.5, 0.0]), np.array([0.8, 2.0, -0.4, 1.3]))
    R, t = rz(0.3), np.array([math.cos(0.8), math.sin(0.8), 0.0])
    x2 = unit(x1 * rng.uniform(2.0, 6.0, (30, 1)) @ R.T + t)  # satisfies hypothesis 0 ...
    x2[20:] = unit(rng.normal(size=(10, 3)))  # ... except these
    r = _planar_residuals(H, x1, x2)
    assert r.shape == (4, 30)
    for k in range(4):
        np.testing.assert_allclose(r[k], sampson_residuals(planar_e(H[k]), x1, x2), rtol=1e-9, atol=1e-15)
    assert np.all(np.abs(r[0, :20]) < 1e-12) and np.all(np.abs(r[0, 20:]) > 1e-3)
    # a hypothesis scaled, or given with its own design matrix, is the same
    np.testing.assert_allclose(_planar_residuals(3.0 * H, x1, x2), r, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(_planar_residuals(H, x1, x2, _planar_design(x1, x2)), r)


def planar_scene(rng: np.random.Generator, n: int, phi: float = 0.3,
                 psi: float = 0.8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n noise-free correspondences of the planar motion R = Rz(phi), t = (cos psi, sin psi, 0), points off
    the plane of motion, and its unit planar parameters h."""
    P = np.stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(0.3, 2.0, n)], axis=1)
    P[::2, 2] *= -1.0
    x1 = unit(P)
    x2 = unit(P @ rz(phi).T + np.array([math.cos(psi), math.sin(psi), 0.0]))
    return x1, x2, _planar_h(np.float64(phi), np.float64(psi)) / math.sqrt(2.0)


def test_planar_minimal_hypotheses_are_unit_roots_of_the_planar_constraint() -> None:
    """Every 2-point hypothesis is a unit vector in the null space of its two rows with a^2 + b^2 = c^2 + d^2
    (a root of the quadratic, not just any null vector), for rays of a planar motion and for unrelated
    rays alike (where some samples have no real root and give nothing)."""
    rng = np.random.default_rng(24)
    x1p, x2p, _ = planar_scene(rng, 40)
    for x1, x2 in ((x1p, x2p), (unit(rng.normal(size=(40, 3))), unit(rng.normal(size=(40, 3))))):
        A = _planar_design(x1, x2)
        idx = _sample(rng, 40, 200, 2)
        H = _planar_minimal(A, idx)
        assert H.ndim == 2 and H.shape[1] == 4 and 0 < H.shape[0] <= 400
        np.testing.assert_allclose(np.linalg.norm(H, axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(H[:, 0] ** 2 + H[:, 1] ** 2 - H[:, 2] ** 2 - H[:, 3] ** 2, 0.0, atol=1e-9)
        residual = np.abs(np.einsum("nk,mk->mn", A, H))
        # each hypothesis fits (at least) the two rows it came from
        assert np.all(np.sort(residual, axis=1)[:, 1] < 1e-9)


def test_planar_minimal_gives_both_roots_one_of_them_the_true_motion() -> None:
    """A noise-free sample of a planar motion has two roots, two distinct hypotheses, and the true motion
    (up to sign) is one of them, whichever of the two it is."""
    rng = np.random.default_rng(25)
    x1, x2, h_true = planar_scene(rng, 40)
    A = _planar_design(x1, x2)
    which = set()
    for pair in _sample(rng, 40, 30, 2):
        H = _planar_minimal(A, pair[None, :])
        assert H.shape == (2, 4)
        assert np.max(np.abs(np.abs(H[0] @ H[1]) - 1.0)) > 1e-6  # two different hypotheses
        match = np.abs(np.abs(H @ h_true) - 1.0) < 1e-9
        assert match.sum() == 1
        which.add(int(np.argmax(match)))
    assert which == {0, 1}  # the true motion is sometimes the first root, sometimes the second


def test_planar_estimate_of_rays_in_the_plane_of_motion_is_degenerate_silently() -> None:
    """All rays on the horizon: every 2-point system is empty, no sample gives a hypothesis; the estimate says
    DEGENERATE without a floating-point error (even with numpy's errors raised)."""
    rng = np.random.default_rng(3)
    az, dist = rng.uniform(-np.pi, np.pi, 50), rng.uniform(3.0, 6.0, 50)
    P = np.stack([dist * np.cos(az), dist * np.sin(az), np.zeros(50)], axis=1)
    x1 = unit(P)
    x2 = unit((P - np.array([1.0, 0.5, 0.0])) @ rz(0.4))
    A = _planar_design(x1, x2)
    with np.errstate(all="raise"):
        assert _planar_minimal(A, _sample(rng, 50, 20, 2)).shape == (0, 4)
        pose = estimate_relative_pose(x1, x2, rng=0)
    assert pose.quality is Quality.DEGENERATE and np.isnan(pose.E).all()


def test_planar_linear_fit_follows_the_weights() -> None:
    """The weighted linear planar fit: rows of zero weight (outliers) do not pull it, so 20 exact
    correspondences among 10 random ones give the true motion (up to sign) with weights, not without."""
    rng = np.random.default_rng(26)
    x1, x2, h_true = planar_scene(rng, 30)
    x2[20:] = unit(rng.normal(size=(10, 3)))
    A = _planar_design(x1, x2)
    got = _planar_linear(A, np.r_[np.ones(20), np.zeros(10)])
    assert got.shape == (4,)  # (a, b, c, d) of a planar motion: norm sqrt 2
    assert abs(got @ h_true) == pytest.approx(math.sqrt(2.0), abs=1e-9)
    np.testing.assert_allclose(np.sign(got @ h_true) * got, math.sqrt(2.0) * h_true, atol=1e-9)
    unweighted = _planar_linear(A)
    assert abs(abs(unweighted @ h_true) - math.sqrt(2.0)) > 1e-3


def _scan_reference(phi: float, x1: np.ndarray, x2: np.ndarray, threshold: float,
                    rw: np.ndarray | None) -> float:
    """The documented scan, from the public functions: Cauchy cost (scale threshold / 2) of the Sampson
    residuals at psi_k = k pi / 90, then the vertex of the parabola through the best and its neighbours
    (cyclic: psi and psi + pi give the same E)."""
    n = 90
    R = rz(phi)
    cost = np.empty(n)
    for k in range(n):
        p = k * math.pi / n
        r = sampson_residuals(essential_from_pose(R, np.array([math.cos(p), math.sin(p), 0.0])), x1, x2)
        r = r if rw is None else r * rw
        cost[k] = np.sum(np.log1p(r * r / (0.5 * threshold) ** 2))
    j = int(np.argmin(cost))
    cm, c0, cp = cost[(j - 1) % n], cost[j], cost[(j + 1) % n]
    assert cm - 2.0 * c0 + cp > 0  # precondition: a curved minimum (the flat case has its own test)
    return j * math.pi / n + 0.5 * (cm - cp) / (cm - 2.0 * c0 + cp) * (math.pi / n)


@pytest.mark.parametrize(("psi0", "threshold", "baseline", "weighted"), [
    (0.7, 5e-3, 0.3, False), (0.7, 5e-3, 0.3, True),  # an interior grid point
    (3.12, 5e-3, 0.3, False), (0.01, 5e-3, 0.3, True),  # the best at the last / first grid point (wrapping)
    (1.9, 0.3, 0.3, False), (2.2, 5e-3, 0.05, True),  # flat costs (curvature below 1)
])
def test_planar_scan_psi_is_the_parabola_refined_cauchy_grid_search(psi0, threshold, baseline,
                                                                     weighted) -> None:
    """_planar_scan_psi returns phi unchanged and psi as documented: the best of 90 azimuths on [0, pi) by
    the Cauchy-robust (weighted) Sampson cost, moved to the vertex of the parabola through its neighbours."""
    rng = np.random.default_rng(4)
    P = np.stack([rng.uniform(-5, 5, 40), rng.uniform(-5, 5, 40), rng.uniform(-0.5, 2.0, 40)], axis=1)
    phi = 0.4
    x1 = unit(P)
    x2 = unit(unit(P @ rz(phi).T + baseline * np.array([math.cos(psi0), math.sin(psi0), 0.0]))
              + 1e-3 * rng.normal(size=P.shape))
    x2[:6] = unit(rng.normal(size=(6, 3)))  # outliers
    rw = rng.uniform(0.5, 2.0, 40) if weighted else None
    phi_out, psi = _planar_scan_psi(phi, x1, x2, threshold, rw)
    assert phi_out == phi
    assert psi == pytest.approx(_scan_reference(phi, x1, x2, threshold, rw), abs=1e-12)
    if threshold < 0.01 and baseline > 0.1:  # and it is close to the truth (mod pi)
        assert abs(wrap_angle(2.0 * (psi - psi0))) / 2.0 < math.radians(1.0)


def test_planar_scan_psi_with_a_flat_cost_stays_on_the_grid() -> None:
    """Rays that every azimuth explains alike (all on the horizon: every residual zero) leave the cost flat:
    the scan returns the first grid azimuth, 0, finite and without a floating-point warning."""
    az = np.linspace(0.0, 2.0 * np.pi, 12, endpoint=False)
    x1 = np.stack([np.cos(az), np.sin(az), np.zeros(12)], axis=1)
    x2 = x1 @ rz(0.3).T
    with np.errstate(all="raise"):
        assert _planar_scan_psi(0.3, x1, x2, 5e-3) == (0.3, 0.0)


# ------------------------------------------------------------------------------------ _is_planar_scene
def _rotation_pairs_with_off_rays(k: int, n: int = 20, off: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """n correspondences of a pure rotation (one homography), k of them moved ``off`` rad off it."""
    rng = np.random.default_rng(5)
    x1 = unit(rng.normal(size=(n, 3)))
    x2 = x1 @ rz(0.4).T
    for i in range(k):
        axis = unit(np.cross(x2[i], [0.3, 0.5, 0.8]))
        x2[i] = rotate_about(x2[i], axis, off)
    return x1, x2


@pytest.mark.parametrize(("k", "planar"), [(0, True), (1, True), (2, True), (3, False), (6, False)])
def test_planar_scene_needs_ninety_percent_on_one_homography(k: int, planar: bool) -> None:
    """A scene is planar when one homography explains at least 90 % of the correspondences within the
    threshold: 18 of 20 (exactly 90 %) is still planar, 17 of 20 is not; the off rays (5 thresholds away)
    count against it however their coordinates compare with the homography's prediction."""
    x1, x2 = _rotation_pairs_with_off_rays(k)
    assert _is_planar_scene(x1, x2, 0.01) is planar


# ----------------------------------------------------------------------------------------- general model
def test_general_linear_fit_follows_the_weights() -> None:
    """The weighted linear 8-point fit: rows of zero weight (outliers) do not pull it, so 20 exact
    correspondences among 10 random ones give the true E (up to sign) with weights, and not without."""
    rng = np.random.default_rng(22)
    x1, x2, E = general_scene(rng, 30)
    x2[20:] = unit(rng.normal(size=(10, 3)))
    A = _general_design(x1, x2)
    w = np.r_[np.ones(20), np.zeros(10)]
    got = _general_linear(A, w)
    assert got.shape == (3, 3)
    np.testing.assert_allclose(np.sign(np.sum(got * E)) * got, E, atol=1e-9)
    unweighted = _general_linear(A)
    assert np.max(np.abs(np.abs(np.sum(unweighted * E)) - 1.0)) > 1e-3


def test_pivoted_eight_point_hypotheses_are_unit_with_the_pivot_entry_positive() -> None:
    """With a pivot the 8x8 system is solved with that entry of E set to 1, then normalised: the raw
    hypotheses are unit vectors whose pivot entry is positive (the eigen-decomposition without a pivot
    gives unit vectors of either sign)."""
    rng = np.random.default_rng(23)
    x1, x2, E = general_scene(rng, 40)
    A = _general_design(x1, x2)
    idx = _sample_fast(rng, 40, 50, 8)
    for pivot in (2, 5, int(np.argmax(np.abs(E.ravel())))):
        raw = _general_minimal(A, idx, pivot, project=False)
        np.testing.assert_allclose(np.linalg.norm(raw, axis=(1, 2)), 1.0, atol=1e-12)
        assert np.all(raw.reshape(50, 9)[:, pivot] > 0)
        want = np.sign(E.ravel()[pivot]) * E
        np.testing.assert_allclose(raw, np.broadcast_to(want, raw.shape), atol=1e-7)
    plain = _general_minimal(A, idx, project=False)
    np.testing.assert_allclose(np.linalg.norm(plain, axis=(1, 2)), 1.0, atol=1e-12)


# ------------------------------------------------------------------------------------- small helpers
@pytest.mark.parametrize("n", [*range(1, 14), 200, 201, 300, 301])
def test_median_is_numpys_median(n: int) -> None:
    """The fast median equals ``np.median`` for odd and even sizes (mean of the two middle values), with
    ties, in any order of the values (large arrays too, where a partition leaves the halves unsorted)."""
    rng = np.random.default_rng(n)
    for _ in range(40):
        v = rng.normal(size=n) if rng.random() < 0.7 else rng.integers(0, 4, n).astype(float)
        assert _median(v.copy()) == pytest.approx(float(np.median(v)), abs=1e-15)


def test_ransac_iteration_count() -> None:
    """Iterations for ``confidence`` given the inlier ratio: log(1 - conf) / log(1 - ratio^m); none needed
    when every correspondence is an inlier, unbounded when none is."""
    assert _n_iterations(0.5, 2, 0.99) == pytest.approx(math.log(0.01) / math.log(0.75), rel=1e-12)
    assert _n_iterations(0.9, 8, 0.999) == pytest.approx(math.log(0.001) / math.log(1.0 - 0.9**8), rel=1e-12)
    assert _n_iterations(1.0, 8, 0.99) == 0.0
    assert _n_iterations(0.0, 2, 0.99) == math.inf


def test_cheirality_counts_points_in_front_minus_points_behind() -> None:
    """Points in front of both cameras count +1, behind both -1 (whatever their distance, nearer than the
    baseline too); flipping t flips the count."""
    rng = np.random.default_rng(28)
    R, t = rz(0.2), np.array([1.0, 0.0, 0.0])
    P = unit(rng.normal(size=(12, 3))) * rng.uniform(0.05, 0.9, (12, 1))  # all nearer than the baseline
    x1 = unit(P)
    x2 = unit(P @ R.T + t)
    l1, l2 = _depths(R, t, x1, x2)
    assert np.all(l1 > 0) and np.all(l2 > 0) and np.all(l1 < 1.0)
    assert _cheirality(R, t, x1, x2) == 12
    assert _cheirality(R, -t, x1, x2) == -12
    # three of them seen in the opposite directions: behind both cameras
    x1b, x2b = x1.copy(), x2.copy()
    x1b[:3], x2b[:3] = -x1[:3], -x2[:3]
    assert _cheirality(R, t, x1b, x2b) == 9 - 3


def test_sampson_jacobian_is_the_derivative_of_the_sampson_residual() -> None:
    """_sampson_jac returns the Sampson residuals of :func:`sampson_residuals` and their derivative with
    respect to the nine entries of E (central differences), for a non-essential E too."""
    rng = np.random.default_rng(29)
    x1, x2 = unit(rng.normal(size=(15, 3))), unit(rng.normal(size=(15, 3)))
    for E in (essential_from_pose(rz(0.4), unit(np.array([0.3, 0.9, -0.2]))), rng.normal(size=(3, 3))):
        r, dr = _sampson_jac(E, x1, x2)
        np.testing.assert_allclose(r, sampson_residuals(E, x1, x2), rtol=1e-12, atol=1e-15)
        assert dr.shape == (15, 9)
        h = 1e-6
        for k in range(9):
            d = np.zeros(9)
            d[k] = h
            num = (sampson_residuals(E + d.reshape(3, 3), x1, x2)
                   - sampson_residuals(E - d.reshape(3, 3), x1, x2)) / (2 * h)
            np.testing.assert_allclose(dr[:, k], num, rtol=1e-5, atol=1e-7)


# ------------------------------------------------------------------------------------- Levenberg-Marquardt
def test_the_planar_model_is_the_essential_matrix_of_its_pose_and_its_derivative() -> None:
    """_planar_E(phi, psi) is the essential matrix of the rotation phi about z and the translation at
    azimuth psi, up to scale and sign, and its (9, 2) derivative matches central differences;
    _planar_step adds the step to both angles."""
    for s in ((0.3, 0.8), (-2.0, 1.1), (3.0, -2.9)):
        E, dE = _planar_E(s)
        assert E.shape == (3, 3) and dE.shape == (9, 2)
        ref = essential_from_pose(rz(s[0]), np.array([math.cos(s[1]), math.sin(s[1]), 0.0]))
        En = E / np.linalg.norm(E)  # (the reference is of unit Frobenius norm; E of norm sqrt 2)
        assert min(np.abs(En - ref).max(), np.abs(En + ref).max()) < 1e-12
        h = 1e-6
        for k in range(2):
            d = np.zeros(2)
            d[k] = h
            num = (_planar_E(_planar_step(s, d))[0] - _planar_E(_planar_step(s, -d))[0]) / (2 * h)
            np.testing.assert_allclose(dE[:, k], num.ravel(), atol=1e-8)
    assert _planar_step((0.5, -1.0), np.array([0.25, 2.0])) == (0.75, 1.0)


def _cauchy_cost(s, x1, x2, scale, rw=None) -> float:
    r = sampson_residuals(_planar_E(s)[0], x1, x2)
    r = r if rw is None else r * rw
    return float(np.sum(np.log1p(r * r / scale**2)))


def _cauchy_gradient(s, *args) -> np.ndarray:
    h = 1e-7
    return np.array([
        (_cauchy_cost((s[0] + h, s[1]), *args) - _cauchy_cost((s[0] - h, s[1]), *args)) / (2 * h),
        (_cauchy_cost((s[0], s[1] + h), *args) - _cauchy_cost((s[0], s[1] - h), *args)) / (2 * h),
    ])


def _lm_scene() -> tuple[np.ndarray, np.ndarray, float, float]:
    rng = np.random.default_rng(30)
    P = np.stack([rng.uniform(-5, 5, 60), rng.uniform(-5, 5, 60), rng.uniform(0.3, 2.0, 60)], axis=1)
    P[::2, 2] *= -1.0
    phi, psi = 0.3, 0.8
    return unit(P), unit(P @ rz(phi).T + np.array([math.cos(psi), math.sin(psi), 0.0])), phi, psi


@pytest.mark.parametrize(("start", "iterations", "tol"), [
    ((0.35, 0.72), None, 1e-12),  # the default iterations and tolerance
    ((0.35, 0.72), 3, 1e-9),  # Gauss-Newton speed: three steps from 5 degrees off
    ((0.8, 1.8), None, 1e-12),  # from far: the first steps overshoot and are damped
])
def test_lm_converges_to_the_exact_motion_on_noise_free_data(start, iterations, tol) -> None:
    """On exact correspondences Levenberg-Marquardt reaches the true motion to rounding, quickly from near
    and (damping the steps that raise the cost) from far."""
    x1, x2, phi, psi = _lm_scene()
    kw = {} if iterations is None else {"iterations": iterations}
    s = _lm(_planar_E, _planar_step, start, 2, x1, x2, 5e-3, **kw)
    assert abs(s[0] - phi) < tol and abs(s[1] - psi) < tol


@pytest.mark.parametrize(("scale", "weighted"), [(5e-3, False), (2e-2, False), (5e-3, True), (2e-2, True)])
def test_lm_minimises_the_weighted_cauchy_cost_at_its_scale(scale: float, weighted: bool) -> None:
    """With noise and outliers the result is a stationary point of sum log(1 + (w r)^2 / scale^2) for the
    scale and weights given (the gradient down from ~1e3 at the start to rounding)."""
    x1, x2, phi, psi = _lm_scene()
    rng = np.random.default_rng(31)
    x2 = unit(x2 + 2e-3 * rng.normal(size=x2.shape))
    x2[:10] = unit(rng.normal(size=(10, 3)))
    rw = rng.uniform(0.5, 2.0, 60) if weighted else None
    start = (phi + 0.05, psi - 0.08)
    s = _lm(_planar_E, _planar_step, start, 2, x1, x2, scale, rw, iterations=50, rtol=1e-12)
    assert np.max(np.abs(_cauchy_gradient(start, x1, x2, scale, rw))) > 100.0
    assert np.max(np.abs(_cauchy_gradient(s, x1, x2, scale, rw))) < 1e-2
    assert abs(s[0] - phi) < 0.01 and abs(s[1] - psi) < 0.02


# ------------------------------------------------------------------------------------ input checks
def test_ray_checks_name_the_argument_the_rows_and_the_count() -> None:
    """Each check names the argument it found wrong (rays1 or rays2), lists at most ten offending rows, and
    the count check states the minimum and the number given; exactly the minimum is accepted."""
    rng = np.random.default_rng(34)
    good = unit(rng.normal(size=(14, 3)))
    for name, pos in (("rays1", 0), ("rays2", 1)):
        def call(bad, _pos=pos):
            args = [good, good]
            args[_pos] = bad
            return estimate_relative_pose(*args, method="general", rng=0)
        with pytest.raises(ValueError, match=rf"^{name}: expected an array of shape \(N, 3\), got shape "
                                             r"\(14, 2\)$"):
            call(good[:, :2])
        nan = good.copy()
        nan[:12, 0] = np.nan
        with pytest.raises(ValueError, match=rf"^{name}: non-finite values in row\(s\) "
                                             r"\[0, 1, 2, 3, 4, 5, 6, 7, 8, 9\]$"):
            call(nan)
        zero = good.copy()
        zero[[1, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]] = 0.0
        with pytest.raises(ValueError, match=rf"^{name}: zero-length ray\(s\) in row\(s\) "
                                             r"\[1, 3, 4, 5, 6, 7, 8, 9, 10, 11\]$"):
            call(zero)
        tiny = good.copy()
        tiny[2] *= 1e-11  # short, but not zero: normalised
        call(tiny)
    with pytest.raises(ValueError, match=r"^rays1/rays2: need at least 8 correspondences, got 7$"):
        estimate_relative_pose(good[:7], good[:7], method="general")
    with pytest.raises(ValueError, match=r"^rays1/rays2: need at least 3 correspondences, got 2$"):
        estimate_relative_pose(good[:2], good[:2])
    assert estimate_relative_pose(good[:8], good[:8], method="general", rng=0).n_inliers == 8
    assert estimate_relative_pose(good[:3], good[:3], rng=0).method == "planar"


def test_rays_and_weights_of_other_lengths_and_types_give_the_same_estimate() -> None:
    """Rays are normalised and, like the weights, converted to double first: scaled float32 rays and float32
    weights give exactly the estimate of the same values in double."""
    rng = np.random.default_rng(35)
    x1, x2, _ = planar_scene(rng, 60)
    x1 = unit(x1 + 1e-3 * rng.normal(size=x1.shape)).astype(np.float32)
    x2 = unit(x2 + 1e-3 * rng.normal(size=x2.shape)).astype(np.float32)
    w = rng.uniform(0.2, 3.0, 60).astype(np.float32)
    x1d, x2d, wd = x1.astype(np.float64), x2.astype(np.float64), w.astype(np.float64)
    ref = estimate_relative_pose(x1d, x2d, rng=0, weights=wd)
    got = estimate_relative_pose(x1, x2, rng=0, weights=w)
    np.testing.assert_array_equal(got.E, ref.E)
    scaled = estimate_relative_pose(x1d * 3.0, x2d * 0.5, rng=0, weights=wd)
    np.testing.assert_allclose(scaled.E, ref.E, atol=1e-12)


def test_weights_must_be_finite_and_positive() -> None:
    """Weights below 1 are fine, a zero, negative or non-finite weight is a ValueError with its message."""
    rng = np.random.default_rng(36)
    x1, x2, _ = planar_scene(rng, 20)
    assert estimate_relative_pose(x1, x2, rng=0, weights=np.full(20, 0.3)).ok
    for bad in (0.0, -1.0, np.nan, np.inf):
        w = np.ones(20)
        w[4] = bad
        with pytest.raises(ValueError, match=r"^weights: expected finite positive values$"):
            estimate_relative_pose(x1, x2, rng=0, weights=w)


@pytest.mark.parametrize(("method", "n_in", "min_inliers", "too_few"), [
    ("general", 8, 3, False), ("general", 7, 3, True), ("general", 12, 12, False), ("general", 11, 12, True),
    ("planar", 3, 0, False), ("planar", 2, 0, True), ("planar", 12, 12, False), ("planar", 11, 12, True),
])
def test_too_few_inliers_is_below_the_larger_of_min_inliers_and_the_minimal_set(method, n_in, min_inliers,
                                                                                 too_few) -> None:
    """TOO_FEW_INLIERS below max(min_inliers, 8 for the general model, 3 for the planar one); at the bound
    the estimate is judged on its merits (here: good)."""
    rng = np.random.default_rng(37)
    if method == "general":
        x1, x2, _ = general_scene(rng, 30)
        R, t = cv2.Rodrigues(np.array([0.1, -0.25, 0.3]))[0], unit(np.array([0.4, 1.0, -0.3]))
    else:
        x1, x2, _ = planar_scene(rng, 30)
        R, t = rz(0.3), np.array([math.cos(0.8), math.sin(0.8), 0.0])
    inl = np.zeros(30, bool)
    inl[:n_in] = True
    pose = _finish(x1, x2, R, t, inl, method, 1, 5e-3, min_inliers, 0.01)
    assert pose.method == method and pose.n_inliers == n_in
    assert (pose.quality is Quality.TOO_FEW_INLIERS) is too_few
    if not too_few:
        assert pose.quality is Quality.GOOD


# ------------------------------------------------------------------------------ estimator: budget, arguments
@pytest.mark.parametrize(("kw", "drawn"), [
    ({}, 32),  # every correspondence an inlier: the first batch is enough, and min_iterations = 32
    ({"max_iterations": 1}, 1),
    ({"max_iterations": 7, "min_iterations": 0, "batch": 5}, 5),
    ({"min_iterations": 0, "batch": 10}, 10),
    ({"min_iterations": 100}, 128),  # whole batches up to the minimum
])
def test_hypotheses_drawn_follow_the_budget(kw, drawn: int) -> None:
    """Noise-free planar data (all inliers): the estimator draws whole batches until min_iterations, one
    batch when the stopping rule needs none, never more than max_iterations; ``iterations`` reports it."""
    x1, x2, _ = planar_scene(np.random.default_rng(40), 60)
    pose = estimate_relative_pose(x1, x2, rng=0, **kw)
    assert pose.iterations == drawn and pose.ok


def test_hypotheses_drawn_follow_the_inlier_ratio() -> None:
    """Half of the correspondences outliers: the general estimator keeps drawing (in batches of up to eight
    at once) until the RANSAC count for its inlier ratio, log(0.01) / log(1 - ratio^8), is reached."""
    rng = np.random.default_rng(40)
    planar_scene(rng, 60)
    x1, x2, _ = general_scene(rng, 200)
    x2[:100] = unit(rng.normal(size=(100, 3)))
    pose = estimate_relative_pose(x1, x2, method="general", rng=0)
    needed = math.log(0.01) / math.log(1.0 - (pose.n_inliers / 200) ** 8)
    assert pose.n_inliers >= 95 and needed <= pose.iterations <= needed + 8 * 32 and pose.iterations < 2000


def test_estimator_arguments_are_checked_by_name() -> None:
    """method, threshold (> 0, finite) and max_iterations (>= 1) are checked, each error naming its
    argument and the value; max_iterations = 1 is allowed."""
    x1, x2, _ = planar_scene(np.random.default_rng(41), 20)
    for kw, msg in (({"method": "five-point"}, r"^method: expected 'planar' or 'general', got 'five-point'$"),
                    ({"threshold": 0.0}, r"^threshold: expected a positive number of radians, got 0.0$"),
                    ({"threshold": math.inf}, r"^threshold: expected a positive number of radians, got inf$"),
                    ({"max_iterations": 0}, r"^max_iterations: expected >= 1, got 0$")):
        with pytest.raises(ValueError, match=msg):
            estimate_relative_pose(x1, x2, rng=0, **kw)
    assert estimate_relative_pose(x1, x2, rng=0, max_iterations=1).iterations == 1


# ----------------------------------------------------------------------------------------- _finish
def test_estimate_statistics_are_those_of_the_inliers() -> None:
    """residual_median / residual_rms / sigma / parallax_median are the median and RMS of the inliers' Sampson
    residuals (rad), 1.4826 x the median, and the median angle between R x1 and x2 over the inliers."""
    rng = np.random.default_rng(32)
    for method, scene in (("planar", planar_scene), ("general", general_scene)):
        x1, x2, _ = scene(rng, 80)
        x2 = unit(x2 + 1e-3 * rng.normal(size=x2.shape))
        x2[:8] = unit(rng.normal(size=(8, 3)))
        pose = estimate_relative_pose(x1, x2, method=method, rng=0, threshold=5e-3)
        inl = pose.inliers
        assert pose.n_inliers == int(inl.sum()) > 20
        r = np.abs(sampson_residuals(pose.E, x1, x2))[inl]
        assert isinstance(pose.residual_rms, float) and isinstance(pose.residual_median, float)
        assert pose.residual_median == pytest.approx(float(np.median(r)), rel=1e-9)
        assert pose.residual_rms == pytest.approx(float(np.sqrt(np.mean(r * r))), rel=1e-9)
        assert pose.sigma == pytest.approx(1.4826 * float(np.median(r)), rel=1e-9)
        rx = x1[inl] @ pose.R.T
        ang = np.arccos(np.clip(np.sum(unit(rx) * x2[inl], axis=1), -1.0, 1.0))
        assert pose.parallax_median == pytest.approx(float(np.median(ang)), rel=1e-6)
        assert np.linalg.norm(pose.t) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.filterwarnings("error")
def test_estimate_without_any_inlier_has_nan_statistics_silently() -> None:
    """Unrelated rays and a tight threshold: no correspondence is an inlier; the estimate says
    TOO_FEW_INLIERS with NaN statistics, and no warning (numpy errors raised too)."""
    rng = np.random.default_rng(0)
    r1, r2 = unit(rng.normal(size=(30, 3))), unit(rng.normal(size=(30, 3)))
    with np.errstate(all="raise"):
        pose = estimate_relative_pose(r1, r2, method="general", rng=0, threshold=1e-5, max_iterations=64)
    assert pose.n_inliers == 0 and pose.quality is Quality.TOO_FEW_INLIERS and pose.iterations == 64
    for x in (pose.residual_median, pose.residual_rms, pose.sigma, pose.parallax_median):
        assert isinstance(x, float) and math.isnan(x)
    assert np.isfinite(pose.E).all() and np.linalg.norm(pose.t) == pytest.approx(1.0, abs=1e-12)


def test_finish_reports_a_unit_translation() -> None:
    """The pose is reported with a unit t (and E of unit norm) whatever the length of the t it is given."""
    rng = np.random.default_rng(33)
    x1, x2, E = general_scene(rng, 30)
    R = cv2.Rodrigues(np.array([0.1, -0.25, 0.3]))[0]
    t = unit(np.array([0.4, 1.0, -0.3]))
    pose = _finish(x1, x2, R, 3.0 * t, np.ones(30, bool), "general", 7, 5e-3, 12, 0.01)
    np.testing.assert_allclose(pose.t, t, atol=1e-15)
    np.testing.assert_allclose(pose.e2, t, atol=1e-15)
    np.testing.assert_allclose(pose.E, E, atol=1e-15)
    assert pose.iterations == 7 and pose.n_inliers == 30


# ------------------------------------------------------------------------------------ samplers, depths
def test_depths_of_consistent_correspondences_are_exact() -> None:
    """For l2 x2 = l1 R x1 + t exactly, the least-squares depths are (l1, l2), whatever the angle between
    R x1 and x2 (perpendicular rays included), and behind the camera they are negative."""
    R = rz(0.3)
    x1 = unit(np.array([[1.0, 0.0, 0.0], [0.2, 0.9, -0.3], [-0.5, 0.1, 0.8], [0.0, 0.0, 1.0]]))
    a = x1 @ R.T
    x2 = unit(np.array([[0.0, 1.0, 0.0], [0.7, -0.2, 0.5], [0.1, 0.3, 0.9], [1.0, 0.0, 0.0]]))
    x2[0] = unit(np.cross(a[0], [0.0, 0.0, 1.0]))  # exactly perpendicular to R x1 (a rotation of the axes)
    assert float(a[0] @ x2[0]) == 0.0
    l1_true = np.array([2.0, -1.5, 4.0, 0.7])
    l2_true = np.array([3.0, 2.5, -1.0, 1.2])
    # t chosen per row would differ; use one row at a time with its own exact t
    for i in range(4):
        t = l2_true[i] * x2[i] - l1_true[i] * a[i]
        l1, l2 = _depths(R, t, x1[i : i + 1], x2[i : i + 1])
        assert l1[0] == pytest.approx(l1_true[i], rel=1e-12) and l2[0] == pytest.approx(l2_true[i], rel=1e-12)


def test_sampler_with_as_many_correspondences_as_the_sample_takes_them_all() -> None:
    """n == m (e.g. eight rays for the 8-point solver): every sample is all the indices; n > m: distinct."""
    rng = np.random.default_rng(27)
    np.testing.assert_array_equal(_sample(rng, 8, 5, 8), np.tile(np.arange(8), (5, 1)))
    np.testing.assert_array_equal(_sample_fast(rng, 8, 5, 8), np.tile(np.arange(8), (5, 1)))
    idx = _sample(rng, 9, 300, 8)
    assert idx.shape == (300, 8) and np.all(np.diff(np.sort(idx, axis=1), axis=1) > 0)
    assert np.bincount(idx.ravel(), minlength=9).min() > 0


# ----------------------------------------------------------------------------------------- _sample_fast
@pytest.mark.parametrize("n", [33, 40])
def test_fast_sampler_near_four_times_the_sample_size_is_distinct_and_uniform(n: int) -> None:
    """Just above n = 4 m most integer draws repeat an index and are drawn again, some still after the last
    round: every row is still m distinct indices, and every index is drawn about equally often."""
    idx = np.concatenate([_sample_fast(np.random.default_rng(seed), n, 400, 8) for seed in range(10)])
    assert idx.shape == (4000, 8) and idx.min() == 0 and idx.max() == n - 1
    srt = np.sort(idx, axis=1)
    assert np.all(srt[:, 1:] != srt[:, :-1])
    counts = np.bincount(idx.ravel(), minlength=n)
    assert counts.min() > 0.85 * counts.mean() and counts.max() < 1.15 * counts.mean()


def test_fast_sampler_small_batches_are_distinct() -> None:
    """Batches of a dozen rows, over many seeds (some rounds leave exactly one row to draw again)."""
    for seed in range(60):
        idx = _sample_fast(np.random.default_rng(seed), 40, 12, 8)
        srt = np.sort(idx, axis=1)
        assert np.all(srt[:, 1:] != srt[:, :-1]), seed


# ----------------------------------------------------------------------------------------- _slerp_arcs
def test_slerp_arc_between_opposite_rays_keeps_its_ends_and_has_no_midpoint() -> None:
    """Opposite rays have no shorter arc: the samples still start at g and end at c, the first half stays at
    g and the second at c (unit vectors), and the halfway sample, which has no direction, is NaN (so an
    odd number of samples marks such a row invalid in :func:`arc_lengths_px`)."""
    g = unit(np.array([[0.3, -0.4, 0.5], [0.0, 0.0, 1.0]]))
    with np.errstate(invalid="ignore"):
        P = _slerp_arcs(g, -g, 5)
    assert P.shape == (2, 5, 3)
    for i in range(2):
        np.testing.assert_allclose(P[i, :2], np.broadcast_to(g[i], (2, 3)), atol=1e-15)
        np.testing.assert_allclose(P[i, 3:], np.broadcast_to(-g[i], (2, 3)), atol=1e-15)
        assert np.isnan(P[i, 2]).all()


# ------------------------------------------------------------------------ rays of any length: _unit_rows
def test_signed_arcs_great_circles_and_pixel_arcs_take_rays_of_any_length() -> None:
    """Every ray argument is normalised first: scaled goal rays, current rays, ``toward`` and epipole give
    the same signed arcs, pixel arcs and great circle as unit ones."""
    g = unit(np.array([[1.0, 0.0, 0.1], [0.0, 1.0, 0.0], [0.3, 0.3, -0.9], [0.2, -1.0, 0.3]]))
    c = unit(np.array([[1.0, 0.1, 0.3], [0.0, 1.0, -0.05], [0.3, 0.2, -0.8], [0.25, -1.0, 0.2]]))
    R = rz(0.02)
    toward = np.array([0.0, 0.0, 1.0])
    ref = arc_lengths(g, c, R, toward=toward)
    assert np.unique(np.sign(ref)).size == 2  # both signs occur
    np.testing.assert_allclose(arc_lengths(g * 7.0, c * 0.01, R, toward=toward * 40.0), ref, rtol=1e-12)
    cam = UnifiedCamera(xi=1.0, fx=150.0, fy=150.0, cx=320.0, cy=240.0)
    px_ref, ok_ref = arc_lengths_px(g, c, R, cam, toward=toward)
    px, ok = arc_lengths_px(g * 7.0, c * 0.01, R, cam, toward=toward * 40.0)
    np.testing.assert_array_equal(ok, ok_ref)
    np.testing.assert_allclose(px, px_ref, rtol=1e-9)
    e, x = np.array([1.0, 0.0, 0.0]), np.array([0.6, 0.8, 0.0])
    np.testing.assert_allclose(epipolar_great_circle(e * 3.0, x * 0.2, n=13),
                               epipolar_great_circle(e, x, n=13), atol=1e-15)


# ----------------------------------------------------------------------------------------- arc_lengths
# rays whose unit vectors have a dot product with themselves of 1 + 2^-52 (and -1 - 2^-52 with their
# antipodes): the comparisons with ``toward`` must clip before the arc cosine
_DIAG = unit(np.array([1.0, 1.0, 1.0]))
_OTHER = unit(np.array([0.2, -0.7, 0.4]))


@pytest.mark.parametrize(("goal", "current", "sign"), [
    (_DIAG, _OTHER, 1.0),  # the goal ray along toward: the feature can only move away from it
    (_OTHER, _DIAG, -1.0),  # the current ray along toward: it moved toward it
    (_OTHER, -_DIAG, 1.0),  # the current ray opposite toward: it moved away
    (-_DIAG, _OTHER, -1.0),  # the goal ray opposite toward: it can only move toward it
])
def test_signed_arc_for_rays_exactly_along_or_against_toward(goal, current, sign) -> None:
    """A ray exactly along (or against) ``toward``, whose dot product with it rounds past +-1, still gives
    the arc its sign (away: +, toward: -) and raises no floating-point warning."""
    assert abs(float(_DIAG @ _DIAG)) > 1.0  # precondition: the rounding these rays are chosen for
    with np.errstate(all="raise"):
        s = arc_lengths(goal[None, :], current[None, :], np.eye(3), toward=[1.0, 1.0, 1.0])
        s_px, ok = arc_lengths_px(goal[None, :], current[None, :], np.eye(3),
                                  UnifiedCamera(xi=0.9, fx=150.0, fy=150.0, cx=320.0, cy=240.0),
                                  toward=[1.0, 1.0, 1.0])
    want = math.acos(max(-1.0, min(1.0, float(goal @ current))))
    assert s[0] == pytest.approx(sign * want, rel=1e-12)
    if ok[0]:
        assert np.sign(s_px[0]) == sign


def test_signed_arc_at_a_constant_angle_to_toward_is_positive() -> None:
    """A feature that keeps its angle to ``toward`` (here: along the horizon, ``toward`` vertical) moved
    neither toward nor away from it: its arc counts as positive (the unsigned arc), in pixels too."""
    az = np.array([0.0, 1.0, 2.0, -2.5])
    g = np.stack([np.cos(az), np.sin(az), np.zeros(4)], axis=1)
    c = np.stack([np.cos(az + 0.05), np.sin(az + 0.05), np.zeros(4)], axis=1)
    for toward in ([0.0, 0.0, 1.0], [0.0, 0.0, -1.0]):
        s = arc_lengths(g, c, np.eye(3), toward=toward)
        np.testing.assert_allclose(s, 0.05, rtol=1e-9)
        cam = UnifiedCamera(xi=1.0, fx=150.0, fy=150.0, cx=320.0, cy=240.0)
        s_px, ok = arc_lengths_px(g, c, np.eye(3), cam, toward=toward)
        assert ok.all() and np.all(s_px > 0)


# ----------------------------------------------------------------------------------------- robust_mean
def test_robust_mean_of_single_precision_values_is_computed_in_double() -> None:
    """float32 samples give exactly the estimate of the same values in double (no float32 arithmetic
    inside), also with NaNs among them."""
    rng = np.random.default_rng(3)
    samples = (rng.normal(3.0, 0.2, 41) + (rng.random(41) < 0.2) * 4.0, np.array([0.1, 0.37, 0.41, 9.3, 0.2]))
    for v in samples:
        v32 = v.astype(np.float32)
        assert robust_mean(v32) == robust_mean(v32.astype(np.float64))
        with_nan = np.append(v32, np.float32("nan"))
        assert robust_mean(with_nan) == robust_mean(v32.astype(np.float64))


# --------------------------------------------------------------------------------------- servo_outputs
def test_servo_outputs_take_row_and_column_vectors() -> None:
    """Epipoles as (3,), (1, 3) or (3, 1) arrays (or lists) give the same outputs."""
    eg, ec = np.array([0.6, -0.8, 0.1]), np.array([-0.28, 0.96, -0.2])
    want = servo_outputs(eg, ec)
    assert want == pytest.approx((math.atan2(0.96, 0.28), math.atan2(0.8, 0.6)), abs=1e-15)
    shapes = ((eg[None, :], ec), (eg, ec[:, None]), (eg[:, None], ec[None, :]), (eg.tolist(), [ec.tolist()]))
    for a, b in shapes:
        assert servo_outputs(a, b) == want


@pytest.mark.parametrize(("e_goal", "e_current"), [
    ([1.0, 0.0], [1.0, 0.0, 0.0]),
    ([1.0, 0.0, 0.0], [1.0, 0.0]),
    ([1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0]),
    ([1.0, 0.0, 0.0], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    ([None, 1.0, 0.0], [1.0, 0.0, 0.0]),  # a missing component is not a finite number
    ([1.0, 0.0, 0.0], [0.0, None, 0.0]),
    ([1.0, 0.0, 0.0], [0.0, 1.0, np.inf]),
])
def test_servo_outputs_reject_anything_but_two_finite_three_vectors(e_goal, e_current) -> None:
    """Either epipole of another size, or with a missing or non-finite component, is a ValueError that
    shows both inputs."""
    with pytest.raises(ValueError, match=r"^servo_outputs: expected two finite 3-vectors, got "):
        servo_outputs(e_goal, e_current)


@pytest.mark.parametrize("horizontal", [
    (1.0, 0.0, 0.0), (-1.0, 0.0, 0.5), (0.0, 1.0, 0.0), (0.0, -1.0, -0.5), (0.0, 1e-9, 1.0),
    (1e-9, 0.0, -1.0),
])
def test_servo_outputs_need_only_some_horizontal_component(horizontal) -> None:
    """An epipole whose horizontal part lies along an axis (x or y, however small above 1e-12) is usable in
    either role; the vertical component is ignored."""
    h = np.array(horizontal)
    y1, y2 = servo_outputs(h, [0.0, 1.0, 0.0])
    assert y2 == pytest.approx(wrap_angle(math.atan2(-h[1], h[0])), abs=1e-15)
    y1, y2 = servo_outputs([0.0, 1.0, 0.0], h)
    assert y1 == pytest.approx(wrap_angle(math.atan2(h[1], -h[0])), abs=1e-15)


@pytest.mark.parametrize(("e_goal", "e_current"), [
    ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]),
    ([1.0, 0.0, 0.0], [0.0, 0.0, -1.0]),
    ([1e-13, 0.0, 1.0], [0.3, 0.3, 0.0]),
    ([0.3, 0.3, 0.0], [0.0, 1e-13, -1.0]),
])
def test_servo_outputs_reject_a_vertical_epipole_by_name(e_goal, e_current) -> None:
    """An epipole without a horizontal component (a vertical baseline) has no azimuth: ValueError with the
    full message."""
    with pytest.raises(ValueError, match=r"^servo_outputs: an epipole has no horizontal component \(vertical "
                                         r"baseline\)$"):
        servo_outputs(e_goal, e_current)


# ------------------------------------------------------------------------------ _finish: the quality rule
def _general_truth() -> tuple[np.ndarray, np.ndarray]:
    return cv2.Rodrigues(np.array([0.1, -0.25, 0.3]))[0], unit(np.array([0.4, 1.0, -0.3]))


_G_GOOD = [9.0, 8.0, 7.0, 6.0, 5.0, 4.0, 3.0, 2.0, 0.1]  # s[-3] >= 10 s[-1], s[-2] >= 1.5 s[-1]


_QUALITY_CASES = [
    # the planar-scene test: a near-3-dimensional null space (s[-3] < 10 s[-1], or s[-3] <= 1e-6 s[0])
    # confirmed by a homography
    ("general", _G_GOOD, True, Quality.GOOD),  # a homography alone is not enough
    ("general", _G_GOOD, False, Quality.GOOD),
    ("general", [9.0, 8.0, 7.0, 6.0, 5.0, 4.0, 0.5, 0.4, 0.1], True, Quality.PLANAR_SCENE),  # s[-3] = 5 s[-1]
    ("general", [9.0, 8.0, 7.0, 6.0, 5.0, 4.0, 0.5, 0.4, 0.1], False, Quality.GOOD),  # no homography
    ("general", [9.0, 8.0, 7.0, 6.0, 5.0, 4.0, 1.05, 1.0, 0.1], True, Quality.GOOD),  # s[-3] = 10.5 s[-1]
    ("general", [2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1e-6, 1e-6, 1e-8], True, Quality.PLANAR_SCENE),  # 5e-7 s[0]
    ("general", [1000.0, 1.0, 1.0, 1.0, 1.0, 1.0, 5e-4, 5e-4, 1e-6], True, Quality.PLANAR_SCENE),
    # a second null direction: s[0] <= 1e-12, s[-2] <= 1e-6 s[0] or s[-2] < 1.5 s[-1]
    ("general", [2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.5e-6, 0.9e-6], False, Quality.DEGENERATE),  # 7.5e-7 s0
    ("general", [2.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 2.5e-6, 0.9e-6], False, Quality.GOOD),  # 1.25e-6 s[0]
    ("general", [9.0, 8.0, 7.0, 6.0, 5.0, 4.0, 3.0, 0.12, 0.1], False, Quality.DEGENERATE),  # 1.2 s[-1]
    ("general", [9.0, 8.0, 7.0, 6.0, 5.0, 4.0, 3.0, 0.2, 0.1], False, Quality.GOOD),  # 2 s[-1]
    ("general", [1e-9, 1e-12, 1e-12, 1e-12, 1e-12, 1e-12, 1e-12, 1e-13, 1e-14], False, Quality.GOOD),
    ("general", [1e-13, 1e-13, 1e-13, 1e-13, 1e-13, 1e-13, 1e-13, 1e-13, 1e-14], False, Quality.DEGENERATE),
    ("general", [0.0] * 9, False, Quality.DEGENERATE),
    ("planar", [3.0, 2.0, 1.0, 0.1], True, Quality.GOOD),  # the planar model has no planar-scene test
    ("planar", [3.0, 2.0, 2.5e-6, 1e-6], False, Quality.DEGENERATE),  # s[-2] <= 1e-6 s[0]
    ("planar", [3.0, 2.0, 3.5e-6, 1e-6], False, Quality.GOOD),
    ("planar", [3.0, 2.0, 0.14, 0.1], False, Quality.DEGENERATE),  # s[-2] < 1.5 s[-1]
    ("planar", [3.0, 2.0, 0.16, 0.1], False, Quality.GOOD),
    ("planar", [1e-9, 1e-12, 1e-13, 1e-14], False, Quality.GOOD),
]


@pytest.mark.parametrize(("method", "s", "planar", "want"), _QUALITY_CASES,
                         ids=[f"{c[0]}_{k}_{c[3].value}" for k, c in enumerate(_QUALITY_CASES)])
def test_quality_flags_follow_the_singular_values_of_the_inlier_design(monkeypatch, method, s, planar,
                                                                      want) -> None:
    """With enough inliers and parallax, the flag is decided by the singular values s (largest first) of
    the inliers' design matrix: PLANAR_SCENE (general model only) when the three smallest are close
    (s[-3] < 10 s[-1] or s[-3] <= 1e-6 s[0]) and a homography explains the points; else DEGENERATE when a
    second direction is (near) null (s[0] <= 1e-12, s[-2] <= 1e-6 s[0] or s[-2] < 1.5 s[-1]); else GOOD.
    Each bound is tried just inside and just outside (the singular values and the homography test given)."""
    monkeypatch.setattr(epipolar_module, "_singular_values", lambda A: np.array(s))
    monkeypatch.setattr(epipolar_module, "_is_planar_scene", lambda x1, x2, threshold: planar)
    rng = np.random.default_rng(39)
    if method == "general":
        x1, x2, _ = general_scene(rng, 30)
        R, t = _general_truth()
    else:
        x1, x2, _ = planar_scene(rng, 30)
        R, t = rz(0.3), np.array([math.cos(0.8), math.sin(0.8), 0.0])
    pose = _finish(x1, x2, R, t, np.ones(30, bool), method, 1, 5e-3, 12, 0.01)
    assert pose.parallax_median > 0.05
    assert pose.quality is want


def test_short_baseline_flag_is_the_median_parallax_below_its_bound() -> None:
    """SHORT_BASELINE when the inliers' median parallax is below ``short_baseline_parallax``, whatever the
    singular values: just above the measured median it is flagged, just below it is not."""
    rng = np.random.default_rng(39)
    x1, x2, _ = general_scene(rng, 30)
    R, t = _general_truth()
    inl = np.ones(30, bool)
    par = _finish(x1, x2, R, t, inl, "general", 1, 5e-3, 12, 0.0).parallax_median
    above = _finish(x1, x2, R, t, inl, "general", 1, 5e-3, 12, par * (1 + 1e-9))
    assert above.quality is Quality.SHORT_BASELINE
    assert _finish(x1, x2, R, t, inl, "general", 1, 5e-3, 12, par * (1 - 1e-9)).quality is Quality.GOOD


# ------------------------------------------------------------------------ estimator: weights and inliers
def _weighted_scene(method: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noisy correspondences (3e-3 rad) with 10 % outliers and weights from 0.05 to 8: many residuals
    are inside the 5e-3 bound with their weight and outside it without, or the other way round."""
    rng = np.random.default_rng(42)
    x1, x2, _ = (planar_scene if method == "planar" else general_scene)(rng, 150)
    x2 = unit(x2 + 3e-3 * rng.normal(size=x2.shape))
    x2[:15] = unit(rng.normal(size=(15, 3)))
    return x1, x2, rng.uniform(0.05, 8.0, 150)


@pytest.mark.parametrize(("method", "refine"), [("planar", True), ("planar", False), ("general", True),
                                                ("general", False)],
                         ids=["planar_refined", "planar_unrefined", "general_refined", "general_unrefined"])
def test_inliers_are_the_correspondences_whose_weighted_residual_is_within_the_bound(method, refine) -> None:
    """The reported inliers are exactly the correspondences whose Sampson residual under the reported pose,
    scaled by sqrt(w / mean(w)), is below the threshold: the weights count in the sampling stage's scores,
    in the refinement and in the final inlier set, refined or not."""
    x1, x2, w = _weighted_scene(method)
    rw = np.sqrt(w / w.mean())
    th = 2.5e-3
    pose = estimate_relative_pose(x1, x2, method=method, rng=1, weights=w, refine=refine, threshold=th)
    r = np.abs(sampson_residuals(pose.E, x1, x2))
    assert np.min(np.abs(r * rw - th)) > 1e-9  # precondition: no residual at the bound to rounding
    np.testing.assert_array_equal(pose.inliers, r * rw < th)
    assert np.count_nonzero((r < th) != pose.inliers) >= 3  # precondition: the weights matter here
    assert pose.n_inliers > 60


# ------------------------------------------------------------------------------ estimator: the refinement
def _noisy(x1: np.ndarray, x2: np.ndarray, seed: int, sigma: float = 1e-3) -> np.ndarray:
    return unit(x2 + sigma * np.random.default_rng(seed).normal(size=x2.shape))


@pytest.mark.parametrize(("method", "n"), [("planar", 3), ("planar", 4), ("general", 8), ("general", 9)],
                         ids=["planar_3", "planar_4", "general_8", "general_9"])
def test_the_refinement_runs_from_the_minimal_number_of_inliers(method: str, n: int) -> None:
    """With as few inliers as the model needs (3 planar, 8 general) the estimate is refined: it moves from
    the sampled model (refine=False) to a better least-squares fit of the same correspondences (a lower
    sum of squared residuals); refine=False leaves the sampled model alone."""
    rng = np.random.default_rng(43)
    x1, x2, _ = (planar_scene if method == "planar" else general_scene)(rng, n)
    x2 = _noisy(x1, x2, 44, 5e-4)
    raw = estimate_relative_pose(x1, x2, method=method, rng=0, refine=False)
    refined = estimate_relative_pose(x1, x2, method=method, rng=0)
    assert raw.n_inliers == refined.n_inliers == n
    ss_raw = float(np.sum(sampson_residuals(raw.E, x1, x2) ** 2))
    ss_ref = float(np.sum(sampson_residuals(refined.E, x1, x2) ** 2))
    assert ss_ref < ss_raw
    assert np.max(np.abs(np.abs(np.sum(raw.E * refined.E)) - 1.0)) > 1e-9


# ---------------------------------------------------------------------------- estimator: how many draws
#: the parameters (and defaults) of the helpers the spies below read the arguments of
_PARAMS = {
    "_lm": (("E_of", "apply", "state", "n_params", "x1", "x2", "scale", "rw", "iterations", "rtol"),
            {"rw": None, "iterations": 15, "rtol": 1e-6}),
    "_planar_scan_psi": (("phi", "x1", "x2", "threshold", "rw", "n"), {"rw": None, "n": 90}),
    "_scan_translation": (("R", "x1", "x2", "threshold", "rw"), {"rw": None}),
    "_planar_linear": (("A", "w"), {"w": None}),
    "_general_linear": (("A", "w"), {"w": None}),
}


def _named(name: str, args: tuple, kwargs: dict) -> dict:
    """The arguments of a recorded call of ``name`` by parameter name, defaults filled in."""
    names, defaults = _PARAMS[name]
    return {**defaults, **dict(zip(names, args, strict=False)), **kwargs}


def _spy(monkeypatch, name: str, calls: list | None = None) -> list:
    """Record every call of the module function ``name``: (args, kwargs) in ``calls`` (a new list unless
    given), and with ``calls`` given (shared by several spies) (name, args, kwargs, result)."""
    shared = calls is not None
    calls = [] if calls is None else calls
    real = getattr(epipolar_module, name)

    def spy(*args, **kwargs):
        if not shared:
            calls.append((args, kwargs))
            return real(*args, **kwargs)
        out = real(*args, **kwargs)
        calls.append((name, args, kwargs, out))
        return out

    monkeypatch.setattr(epipolar_module, name, spy)
    return calls


def test_the_search_draws_exactly_the_ransac_count_in_batches_of_at_most_eight() -> None:
    """Half of 200 correspondences outliers (noise-free inliers, so the first good hypothesis fixes the
    inlier ratio): one batch of 32, then what the stopping rule asks for in chunks of at most 8 batches,
    and not one hypothesis more than ceil(log(0.01) / log(1 - ratio^8))."""
    rng = np.random.default_rng(40)
    x1, x2, _ = general_scene(rng, 200)
    x2[:100] = unit(rng.normal(size=(100, 3)))
    with pytest.MonkeyPatch.context() as mp:
        calls = _spy(mp, "_sample_fast")
        pose = estimate_relative_pose(x1, x2, method="general", rng=0, refine=False)
    ks = [args[2] for args, _ in calls]
    needed = math.log(0.01) / math.log(1.0 - (pose.n_inliers / 200) ** 8)
    assert pose.n_inliers == 100
    assert pose.iterations == sum(ks) == math.ceil(needed)
    assert ks[0] == 32 and all(32 <= k <= 256 for k in ks)
    assert ks[1:-1] == [256] * (len(ks) - 2)


def test_the_search_never_draws_past_max_iterations() -> None:
    """The last chunk is cut at max_iterations (the stopping rule would ask for more)."""
    rng = np.random.default_rng(40)
    x1, x2, _ = general_scene(rng, 200)
    x2[:100] = unit(rng.normal(size=(100, 3)))
    with pytest.MonkeyPatch.context() as mp:
        calls = _spy(mp, "_sample_fast")
        pose = estimate_relative_pose(x1, x2, method="general", rng=0, refine=False, max_iterations=300)
    assert [args[2] for args, _ in calls] == [32, 256, 12] and pose.iterations == 300


@pytest.mark.parametrize("method", ["planar", "general"])
def test_the_default_budget_is_two_thousand_hypotheses(method: str) -> None:
    """Unrelated rays and a tight bound: no hypothesis has inliers beyond its own sample, the stopping rule
    asks for far more than 2000 hypotheses, and the default max_iterations (2000) stops the search."""
    rng = np.random.default_rng(45)
    r1, r2 = unit(rng.normal(size=(100, 3))), unit(rng.normal(size=(100, 3)))
    pose = estimate_relative_pose(r1, r2, method=method, rng=0, threshold=1e-9)
    assert pose.iterations == 2000


def test_the_planar_search_draws_the_two_point_ransac_count() -> None:
    """Planar model: the stopping rule is that of 2-point samples, log(1 - confidence) / log(1 - ratio^2),
    here with batches of 4 and no minimum: 17 hypotheses (16.008 asked for) for half of the correspondences
    inliers (exact ones; the seed is one whose first batch holds a sample of two inliers, so the ratio is
    known from the first batch on: a count pinned for this seed, the estimator being deterministic for a
    seed)."""
    rng = np.random.default_rng(46)
    x1, x2, _ = planar_scene(rng, 60)
    x2[:30] = unit(rng.normal(size=(30, 3)))
    pose = estimate_relative_pose(x1, x2, rng=0, refine=False, batch=4, min_iterations=0)
    assert pose.n_inliers == 30
    needed = math.log(0.01) / math.log(1.0 - 0.25)
    assert pose.iterations == math.ceil(needed) == 17


def test_the_search_stops_at_an_exact_ransac_count() -> None:
    """Inlier ratio 1/2 and confidence 1 - 0.75^2: the stopping rule asks for exactly two 2-point samples
    (log(0.5625) / log(0.75) = 2 to the last bit); one batch of one, then one more, and no third (the seed
    is one whose first sample is of two inliers: pinned for this seed, the estimator being deterministic)."""
    assert math.log(1.0 - 0.4375) / math.log(0.75) == 2.0
    rng = np.random.default_rng(46)
    x1, x2, _ = planar_scene(rng, 60)
    x2[:30] = unit(rng.normal(size=(30, 3)))
    pose = estimate_relative_pose(x1, x2, rng=5, refine=False, batch=1, min_iterations=0, confidence=0.4375)
    assert pose.n_inliers == 30 and pose.iterations == 2


def test_default_min_inliers_is_twelve() -> None:
    """Twelve exact correspondences among outliers: exactly enough for the default ``min_inliers``."""
    rng = np.random.default_rng(47)
    x1, x2, _ = planar_scene(rng, 40)
    x2[12:] = unit(rng.normal(size=(28, 3)))
    pose = estimate_relative_pose(x1, x2, rng=0)
    assert pose.n_inliers == 12 and pose.quality is Quality.GOOD
    assert estimate_relative_pose(x1, x2, rng=0, min_inliers=13).quality is Quality.TOO_FEW_INLIERS


def test_a_batch_without_hypotheses_does_not_end_the_search() -> None:
    """Rays on the horizon give no 2-point hypothesis: a first sample of two of them (the planar sampler's
    first sample for this seed) yields nothing, and the search goes on to the samples that do."""
    rng = np.random.default_rng(48)
    x1, x2, _ = planar_scene(rng, 40)
    az = rng.uniform(-np.pi, np.pi, 30)
    P = np.stack([4.0 * np.cos(az), 4.0 * np.sin(az), np.zeros(30)], axis=1)
    x1[:30] = unit(P)
    x2[:30] = unit(P @ rz(0.3).T + np.array([math.cos(0.8), math.sin(0.8), 0.0]))
    gen = np.random.default_rng(3)
    first = _sample(np.random.default_rng(3), 40, 1, 2)[0]
    assert np.all(first < 30)  # precondition: the first sample is of two horizon rays
    A = _planar_design(x1, x2)
    assert _planar_minimal(A, first[None, :]).shape == (0, 4)
    pose = estimate_relative_pose(x1, x2, rng=gen, batch=1, min_iterations=0)
    assert pose.iterations > 1 and np.isfinite(pose.E).all()
    E = essential_from_pose(rz(0.3), np.array([math.cos(0.8), math.sin(0.8), 0.0]))
    assert abs(float(np.sum(pose.E * E))) == pytest.approx(1.0, abs=1e-9)


# ----------------------------------------------------------------------------------- small helpers again
def test_median_of_even_sizes_is_the_mean_of_the_two_middle_values() -> None:
    """Even sizes, where the partition must place the lower middle value itself (not just something above
    the one below it): many sizes and draws."""
    rng = np.random.default_rng(49)
    for n in range(60, 161, 2):
        for _ in range(20):
            v = rng.normal(size=n)
            assert _median(v.copy()) == float(np.median(v))


def test_sampson_residuals_of_single_precision_rays_are_computed_in_double() -> None:
    """float32 E and float32 rays: the residuals of the same values in double (E is converted first)."""
    rng = np.random.default_rng(50)
    x1 = unit(rng.normal(size=(20, 3))).astype(np.float32)
    x2 = unit(rng.normal(size=(20, 3))).astype(np.float32)
    E = rng.normal(size=(3, 3)).astype(np.float32)
    got = sampson_residuals(E, x1, x2)
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, sampson_residuals(E.astype(np.float64), x1.astype(np.float64),
                                                         x2.astype(np.float64)))


# ------------------------------------------------------------------ estimator: the local optimisation
def _msac_events(calls: list, method: str, n: int) -> list[tuple[str, np.ndarray]]:
    """The sampling stage's scoring and local optimisation, from the spies' records: ("scores", residuals
    (M, N) of a batch or of a re-fit) and ("refit", the weights of a linear re-fit)."""
    events = []
    for name, args, _, out in calls:
        if name in ("_planar_linear", "_general_linear"):
            events.append(("refit", _named(name, args, {}).get("w")))
        elif name == "_planar_residuals" and len(args) == 4:  # the sampling stage passes its design matrix
            events.append(("scores", out))
        elif name == "sampson_residuals" and np.ndim(args[0]) == 3 and args[1].shape[0] == n:
            events.append(("scores", out))
    return events


def _replay_msac(events: list, m: int, th: float, rw: np.ndarray | None) -> int:
    """Check the events against MSAC with local optimisation as documented: per batch the hypothesis of
    lowest truncated score sum(min(r^2, th^2)) (weighted residuals); if it beats the best so far, up to three
    linear re-fits on its inliers (with at least m + 2 of them), weighted by 1 - r^2 / th^2 on the inliers
    (1e-9 elsewhere) times the correspondence weights, each kept while it lowers the score, and stopped once
    a re-fit gains less than 0.1 % of the score. Returns the number of re-fits."""
    th2 = th * th
    wl = None if rw is None else rw * rw
    best, i, refits = math.inf, 0, 0
    while i < len(events):
        kind, r = events[i]
        assert kind == "scores", f"event {i}: a re-fit where a batch was due"
        i += 1
        R2 = (r if rw is None else r * rw[None, :]) ** 2
        scores = np.minimum(R2, th2).sum(axis=1)
        j = int(np.argmin(scores))
        if not scores[j] < best:
            continue
        r2, score = R2[j], float(scores[j])
        for _ in range(3):
            inl = r2 < th2
            if np.count_nonzero(inl) < m + 2:
                break
            want = np.where(inl, 1.0 - r2 / th2, 0.0) + 1e-9
            kind, w = events[i]
            assert kind == "refit", f"event {i}: no re-fit of a hypothesis with {inl.sum()} inliers"
            assert w is not None, f"event {i}: a re-fit without weights"
            np.testing.assert_allclose(w, want if wl is None else want * wl, rtol=1e-12, atol=0.0)
            kind, rl = events[i + 1]
            assert kind == "scores" and rl.shape[0] == 1
            i, refits = i + 2, refits + 1
            r2l = (rl[0] if rw is None else rl[0] * rw) ** 2
            sl = float(np.minimum(r2l, th2).sum())
            if not sl < score:
                break
            gain = score - sl
            r2, score = r2l, sl
            if gain < 1e-3 * score:
                break
        best = min(best, score)
    return refits


_LO_SPIES = ("_planar_linear", "_general_linear", "_planar_residuals", "sampson_residuals")


@pytest.mark.parametrize(("method", "weighted", "noise", "seed"), [
    ("planar", False, 1.5e-3, 3), ("planar", True, 1.5e-3, 3), ("general", False, 1.5e-3, 3),
    ("general", True, 1.5e-3, 3),
    ("planar", False, 5e-3, 0), ("general", False, 3e-3, 0),  # the third re-fit still gains more than 0.1 %
], ids=["planar", "planar_weighted", "general", "general_weighted", "planar_noisier", "general_noisier"])
def test_the_local_optimisation_refits_the_inliers_of_each_new_best_hypothesis(method, weighted, noise,
                                                                                 seed) -> None:
    """Noisy correspondences with outliers (weighted or not): the sampling stage's re-fits are exactly those
    of MSAC with local optimisation (see _replay_msac), and there are some; at most three in a row even
    where a fourth would still lower the score."""
    rng = np.random.default_rng(51)
    n = 100
    x1, x2, _ = (planar_scene if method == "planar" else general_scene)(rng, n)
    x2 = _noisy(x1, x2, 52, noise)
    x2[:20] = unit(rng.normal(size=(20, 3)))
    w = rng.uniform(0.05, 8.0, n) if weighted else None
    calls: list = []
    with pytest.MonkeyPatch.context() as mp:
        for name in _LO_SPIES:
            _spy(mp, name, calls)
        estimate_relative_pose(x1, x2, method=method, rng=seed, weights=w, refine=False, threshold=4e-3)
    rw = None if w is None else np.sqrt(w / w.mean())
    assert _replay_msac(_msac_events(calls, method, n), 2 if method == "planar" else 8, 4e-3, rw) >= 2


@pytest.mark.parametrize(("method", "n_exact", "n_other"), [("planar", 4, 16), ("planar", 3, 16),
                                                             ("general", 10, 0), ("general", 9, 0)],
                         ids=["planar_4", "planar_3", "general_10", "general_9"])
def test_the_local_optimisation_needs_two_inliers_more_than_a_sample(method, n_exact, n_other) -> None:
    """A hypothesis is re-fitted only with at least m + 2 inliers (4 planar, 10 general): exactly that many
    exact correspondences (among unrelated rays) are re-fitted, one fewer are not."""
    rng = np.random.default_rng(53)
    n = n_exact + n_other
    x1, x2, _ = (planar_scene if method == "planar" else general_scene)(rng, n)
    x2[n_exact:] = unit(rng.normal(size=(n_other, 3)))
    calls: list = []
    with pytest.MonkeyPatch.context() as mp:
        for name in _LO_SPIES:
            _spy(mp, name, calls)
        pose = estimate_relative_pose(x1, x2, method=method, rng=0, refine=False, threshold=1e-6)
    m = 2 if method == "planar" else 8
    assert pose.n_inliers == n_exact
    refits = _replay_msac(_msac_events(calls, method, n), m, 1e-6, None)
    assert (refits > 0) is (n_exact >= m + 2)


# ------------------------------------------------------------------ estimator: preemptive ranking, pivot
def _rows_of(sub: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Indices of the rows of ``sub`` in ``x`` (rows distinct; to rounding: the estimator normalises them)."""
    d = np.linalg.norm(sub[:, None, :] - x[None, :, :], axis=2)
    assert np.all(np.min(d, axis=1) < 1e-15)
    return np.argmin(d, axis=1)


@pytest.mark.parametrize("weighted", [False, True])
def test_large_batches_are_ranked_on_forty_correspondences_and_the_best_eighth_scored(weighted) -> None:
    """With 150 correspondences (>= 120) the general method's batches (here 50 of 128) of more than 8
    hypotheses are drawn as raw 8-point null vectors, scored on 40 distinct random correspondences
    (truncated, weighted residuals), and only the best max(8, K / 8) of them are projected on rank 2 and
    scored on all; the first batch solves by eigen-decomposition, later ones by the pivoted solve on the
    largest entry of the best model (here the true E, the inliers being exact)."""
    rng = np.random.default_rng(54)
    n = 150
    x1, x2, E = general_scene(rng, n)
    x2[:15] = unit(rng.normal(size=(15, 3)))
    w = rng.uniform(0.05, 8.0, n) if weighted else None
    rw = np.ones(n) if w is None else np.sqrt(w / w.mean())
    calls: list = []
    with pytest.MonkeyPatch.context() as mp:
        for name in ("_general_minimal", "sampson_residuals", "_rank2"):
            _spy(mp, name, calls)
        pose = estimate_relative_pose(x1, x2, method="general", rng=0, weights=w, refine=False, batch=128,
                                      min_iterations=6400, max_iterations=6400)
    assert pose.n_inliers >= 135 and abs(float(np.sum(pose.E * E))) == pytest.approx(1.0, abs=1e-6)
    minimal = [c for c in calls if c[0] == "_general_minimal"]
    pivots = [c[1][2] if len(c[1]) > 2 else c[2].get("pivot") for c in minimal]
    assert pivots[0] is None and pivots[1:] == [int(np.argmax(np.abs(E.ravel())))] * (len(pivots) - 1)
    assert len(pivots) > 2 and int(np.argmax(np.abs(E.ravel()))) != 0
    batches = 0
    for k, (name, args, kwargs, out) in enumerate(calls):
        if name != "_general_minimal":
            continue
        K = args[1].shape[0]
        assert K > 8 and not kwargs.get("project", True)
        _, (Hr, s1, s2), _, rs = calls[k + 1][:4]
        assert calls[k + 1][0] == "sampson_residuals" and Hr is out and s1.shape == (40, 3)
        sub = _rows_of(s1, x1)
        assert np.unique(sub).size == 40 and np.allclose(s2, x2[sub], rtol=0.0, atol=1e-15)
        score = np.minimum((rs * rw[sub][None, :]) ** 2, 5e-3**2).sum(axis=1)
        keep_n = max(8, K // 8)
        name_r, (kept,), _, _ = calls[k + 2]
        assert name_r == "_rank2" and kept.shape == (keep_n, 3, 3)
        best = np.sort(np.argsort(score)[:keep_n])
        got = np.sort([int(np.flatnonzero(np.all(Hr == h, axis=(1, 2)))[0]) for h in kept])
        assert np.array_equal(got, best)
        batches += 1
    assert batches == len(minimal) == 50


@pytest.mark.parametrize(("n", "batch", "ranked"), [(120, 32, True), (119, 32, False), (150, 8, False),
                                                    (150, 9, True)],
                         ids=["n120_batch32", "n119_batch32", "n150_batch8", "n150_batch9"])
def test_preemptive_ranking_needs_120_correspondences_and_batches_above_eight(n, batch, ranked) -> None:
    """The ranking on a subset is used from 120 correspondences on and for batches of more than 8: below,
    every hypothesis is projected and scored on all correspondences, with the pivoted solve after the
    first batch all the same."""
    rng = np.random.default_rng(55)
    x1, x2, E = general_scene(rng, n)
    calls: list = []
    with pytest.MonkeyPatch.context() as mp:
        _spy(mp, "_general_minimal", calls)
        estimate_relative_pose(x1, x2, method="general", rng=0, refine=False, batch=batch,
                               min_iterations=2 * batch)
    projects = [bool(kwargs.get("project", True)) for _, _, kwargs, _ in calls]
    assert projects == [not ranked] * len(calls) and len(calls) == 2
    pivots = [args[2] if len(args) > 2 else kwargs.get("pivot") for _, args, kwargs, _ in calls]
    assert pivots == [None, int(np.argmax(np.abs(E.ravel())))]


# ------------------------------------------------------------------------- Levenberg-Marquardt: damping
def _lm_trace(x1, x2, scale, start, k, rtol, curve=0.0, iterations=15):
    """Run _lm on the planar model in units of k rad (state u, angles k u) and record every try; ``curve``:
    a step d moves phi by d0 + curve |d|^2 (a curved retraction: the same derivative at d = 0, but long steps
    overshoot)."""
    tries: list = []

    def E_of(u):
        E, dE = _planar_E((k * u[0], k * u[1]))
        return E, k * dE

    def apply(u, d):
        cand = (u[0] + float(d[0]) + curve * float(d @ d), u[1] + float(d[1]))
        tries.append((u, np.array(d, dtype=float), cand))
        return cand

    out = _lm(E_of, apply, (start[0] / k, start[1] / k), 2, x1, x2, scale, iterations=iterations, rtol=rtol)
    return out, tries, E_of


@pytest.mark.parametrize(("start", "scale", "k", "rtol", "outliers", "curve"), [
    ((0.5, 1.0), 5e-3, 1.0, 1e-6, 10, 5.0),  # long steps overshoot: rejected tries, damped ones accepted
    ((0.5, 1.0), 5e-3, 1e-5, 1e-6, 10, 5e-5),  # the same in units of 1e-5 rad: the damping's 1e-12 counts
    ((0.45, 0.6), 2e-2, 1.0, 1e-2, 20, 0.0),  # a loose tolerance: stops at the first small relative gain
    ((0.33, 0.75), 0.5, 1.0, 1e-2, 0, 0.0),  # a cost below 1: the tolerance is still relative
], ids=["overshooting", "overshooting_small_units", "loose_tolerance", "cost_below_one"])
def test_lm_damps_rejects_and_stops_as_levenberg_marquardt(start, scale, k, rtol, outliers, curve) -> None:
    """Every try solves (H + lam (diag(H) + 1e-12)) delta = -g with the IRLS H = J^T W J, g = J^T W r of the
    Cauchy-weighted Sampson residuals (W = 1 / (1 + r^2 / scale^2)); lam starts at 1e-4, is multiplied by 10
    after a try that raises the cost sum log(1 + r^2 / scale^2) (rejected: the next try starts from the same
    state) and divided by 10 (down to 1e-9) after one that does not (accepted: the next try starts from it);
    the search ends after an accepted try that lowered the cost by at most rtol of it, and returns the last
    accepted state."""
    x1, x2, _, _ = _lm_scene()
    rng = np.random.default_rng(56)
    x2 = unit(x2 + 1e-3 * rng.normal(size=x2.shape))
    x2[:outliers] = unit(rng.normal(size=(outliers, 3)))
    out, tries, E_of = _lm_trace(x1, x2, scale, start, k, rtol, curve)

    def cost(u):
        r = sampson_residuals(E_of(u)[0], x1, x2)
        return float(np.sum(np.log1p(r * r / scale**2)))

    lam, state, smalls, rejected = 1e-4, (start[0] / k, start[1] / k), [], 0
    for i, (u, d, cand) in enumerate(tries):
        assert u == state, f"try {i} starts from the wrong state"
        E, dE = E_of(u)
        r, dr = _sampson_jac(E, x1, x2)
        J = dr @ dE
        wJt = J.T / (1.0 + r * r / scale**2)
        H, g = wJt @ J, wJt @ r
        D = np.diag(H) + 1e-12
        got = float(-(g + H @ d) @ (D * d) / ((D * d) @ (D * d)))
        assert got == pytest.approx(lam, rel=1e-7), f"try {i}: damping {got} for {lam}"
        f, fc = cost(u), cost(cand)
        if fc <= f:
            state, lam = cand, max(lam / 10, 1e-9)
            smalls.append(float(np.max(np.abs(d))) < 1e-10 or (f - fc) <= rtol * f)
        else:
            rejected += 1
            lam *= 10
    assert out == state and len(smalls) >= 2
    assert not any(smalls[:-1]) and (smalls[-1] or len(smalls) == 15)  # it stops at the first small gain
    assert (rejected >= 3) is (curve > 0)


# ---------------------------------------------------------------- estimator: what the refinement is given
def _lm_calls(x1, x2, method, w, th=5e-3):
    calls: list = []
    with pytest.MonkeyPatch.context() as mp:
        _spy(mp, "_lm", calls)
        _spy(mp, "_planar_scan_psi", calls)
        pose = estimate_relative_pose(x1, x2, method=method, rng=4, weights=w, threshold=th)
    return pose, calls


def _converged(lm_call) -> float:
    """The largest partial derivative of the Cauchy cost an _lm call minimised, at its result (central
    differences along its own steps), times the squared scale (the cost's curvature goes with 1 / scale^2)."""
    a, out = _named("_lm", lm_call[1], lm_call[2]), lm_call[3]
    E_of, step, xa, xb, scale, wa = a["E_of"], a["apply"], a["x1"], a["x2"], a["scale"], a["rw"]
    n_params = E_of(out)[1].shape[1]  # the columns of dE

    def cost(s):
        r = sampson_residuals(E_of(s)[0], xa, xb) * (1.0 if wa is None else wa)
        return float(np.sum(np.log1p(r * r / scale**2)))

    g = []
    for k in range(n_params):
        d = np.zeros(n_params)
        d[k] = 1e-7
        g.append((cost(step(out, d)) - cost(step(out, -d))) / 2e-7)
    return float(np.max(np.abs(g))) * scale**2


@pytest.mark.parametrize("weighted", [False, True])
def test_the_planar_refinement_scans_and_refines_the_inliers_at_a_robust_scale(weighted) -> None:
    """The planar refinement scans t's azimuth on the sampling stage's inliers and refines (phi, psi) on them
    with their weights, at the Cauchy scale of 95 % efficiency for their residuals: 2.3849 robust sigmas
    (1.4826 x the median absolute weighted residual at the scanned pose), at least threshold / 20, to a
    stationary point; then once more on the new inlier set only if the refinement changed it."""
    x1, x2, w = _weighted_scene("planar")
    w = w if weighted else None
    rw = np.ones(len(x1)) if w is None else np.sqrt(w / w.mean())
    th = 5e-3
    pose, calls = _lm_calls(x1, x2, "planar", w, th)
    assert [c[0] for c in calls[:2]] == ["_planar_scan_psi", "_lm"] and len(calls) in (2, 3)
    a, scanned = _named("_planar_scan_psi", calls[0][1], calls[0][2]), calls[0][3]
    sx1, sx2, sth, srw = a["x1"], a["x2"], a["threshold"], a["rw"]
    inl = _rows_of(sx1, x1)
    assert sth == th and np.allclose(sx2, x2[inl], atol=1e-15)
    assert (srw is None) if w is None else np.array_equal(srw, rw[inl])
    for k, (_, args, _kw, out) in enumerate(calls[1:]):
        a = _named("_lm", args, _kw)
        E_of, step, state, xa, xb, scale, wa = (a[k] for k in ("E_of", "apply", "state", "x1", "x2", "scale",
                                                               "rw"))
        assert E_of is _planar_E and step is _planar_step
        assert np.array_equal(_rows_of(xa, x1), inl) and np.allclose(xb, x2[inl], atol=1e-15)
        assert (wa is None) if w is None else np.array_equal(wa, rw[inl])
        if k == 0:
            assert state == scanned
        r0 = np.abs(sampson_residuals(_planar_E(state)[0], xa, xb)) * rw[inl]
        assert scale == pytest.approx(max(2.3849 * 1.4826 * float(np.median(r0)), th / 20), rel=1e-12)
        assert _converged(calls[k + 1]) < 2e-6  # refined to a stationary point (relative tolerance 1e-9)
        new = np.flatnonzero((sampson_residuals(_planar_E(out)[0], x1, x2) * rw) ** 2 < th * th)
        if k + 2 < len(calls):  # refined again: only because the inlier set changed
            assert not np.array_equal(new, inl)
        else:
            np.testing.assert_array_equal(np.flatnonzero(pose.inliers), new)
        inl = new


@pytest.mark.parametrize("weighted", [False, True])
def test_the_planar_refinement_is_not_repeated_on_an_unchanged_inlier_set(weighted) -> None:
    """Exact correspondences among outliers: the first refinement (at the scale's lower bound, the
    residuals at the scanned pose being small) keeps the inlier set, and there is no second one."""
    rng = np.random.default_rng(57)
    x1, x2, _ = planar_scene(rng, 60)
    x2[:10] = unit(rng.normal(size=(10, 3)))
    w = rng.uniform(0.5, 2.0, 60) if weighted else None
    pose, calls = _lm_calls(x1, x2, "planar", w, 0.02)
    assert [c[0] for c in calls] == ["_planar_scan_psi", "_lm"] and pose.n_inliers >= 50
    assert calls[1][1][6] == 0.02 / 20  # exact residuals: the scale's lower bound, threshold / 20


@pytest.mark.parametrize(("weighted", "th"), [(False, 5e-3), (True, 5e-3), (False, 2e-3), (True, 2e-3)],
                         ids=["th5mrad", "th5mrad_weighted", "th2mrad", "th2mrad_weighted"])
def test_the_general_refinement_gates_at_four_robust_sigmas_and_uses_the_threshold_as_scale(weighted,
                                                                                           th) -> None:
    """The general refinement runs LM with the Cauchy scale = threshold on the correspondences within a gate
    of 4 robust sigmas (1.4826 x the root of the median squared weighted residual of the inliers) clamped to
    1 to 2 thresholds, with their weights, to a stationary point; it is re-gated from the refined pose until
    the gate repeats (at most three refinements). With the threshold below the noise (2e-3 for 3e-3) the
    gate is at its upper bound."""
    x1, x2, w = _weighted_scene("general")
    w = w if weighted else None
    rw = np.ones(len(x1)) if w is None else np.sqrt(w / w.mean())
    pose, calls = _lm_calls(x1, x2, "general", w, th)
    clamped = 0
    assert 1 <= len(calls) <= 3 and all(c[0] == "_lm" for c in calls)
    gates = []
    for _, args, kwargs, out in calls:
        a = _named("_lm", args, kwargs)
        state, xa, xb, scale, wa = a["state"], a["x1"], a["x2"], a["scale"], a["rw"]
        r2 = (sampson_residuals(essential_from_pose(state[0], state[1]), x1, x2) * rw) ** 2
        sig = 1.4826 * math.sqrt(float(np.median(r2[r2 < th * th])))
        g = min(2.0 * th, max(th, 4.0 * sig))
        clamped += 4.0 * sig > 2.0 * th
        gate = np.flatnonzero(r2 < g * g)
        assert np.array_equal(_rows_of(xa, x1), gate) and np.allclose(xb, x2[gate], atol=1e-15)
        assert (wa is None) if w is None else np.array_equal(wa, rw[gate])
        assert scale == th
        assert not gates or not np.array_equal(gate, gates[-1])
        assert _converged((None, args, kwargs, out)) < 2e-6  # refined to a stationary point (tolerance 1e-9)
        gates.append(gate)
    state = calls[-1][3]
    r2 = (sampson_residuals(essential_from_pose(state[0], state[1]), x1, x2) * rw) ** 2
    np.testing.assert_array_equal(pose.inliers, r2 < th * th)
    if len(calls) < 3:  # it stopped because the gate settled
        sig = 1.4826 * math.sqrt(float(np.median(r2[r2 < th * th])))
        g = min(2.0 * th, max(th, 4.0 * sig))
        assert np.array_equal(np.flatnonzero(r2 < g * g), gates[-1])
    assert (clamped > 0) is (th < 3e-3)


@pytest.mark.parametrize("weighted", [False, True])
def test_the_general_short_baseline_scan_is_over_the_weighted_inliers(weighted) -> None:
    """At a short baseline (median parallax under 0.05 rad) the general method scans t's direction with the
    refined rotation over the sampling stage's inliers, with their weights."""
    rng = np.random.default_rng(58)
    P = unit(rng.normal(size=(120, 3))) * rng.uniform(2.0, 8.0, (120, 1))
    R = cv2.Rodrigues(np.array([0.02, -0.05, 0.3]))[0]
    x1 = unit(P)
    x2 = unit(unit(P @ R.T + 0.05 * unit(np.array([0.4, 1.0, -0.3]))) + 5e-4 * rng.normal(size=P.shape))
    x2[:10] = unit(rng.normal(size=(10, 3)))
    w = rng.uniform(0.05, 8.0, 120) if weighted else None
    rw = np.ones(120) if w is None else np.sqrt(w / w.mean())
    calls: list = []
    with pytest.MonkeyPatch.context() as mp:
        _spy(mp, "_scan_translation", calls)
        _spy(mp, "_lm", calls)
        pose = estimate_relative_pose(x1, x2, method="general", rng=0, weights=w)
    assert pose.parallax_median < 0.05
    scans = [k for k, c in enumerate(calls) if c[0] == "_scan_translation"]
    assert len(scans) == 1
    a = _named("_scan_translation", calls[scans[0]][1], calls[scans[0]][2])
    Rs, sx1, sx2, th, srw = a["R"], a["x1"], a["x2"], a["threshold"], a["rw"]
    last = [c for c in calls[: scans[0]] if c[0] == "_lm"][-1][3]
    np.testing.assert_array_equal(Rs, last[0])
    inl = _rows_of(sx1, x1)  # the sampling stage's inliers
    assert inl.size > 100 and np.unique(inl).size == inl.size
    assert th == 5e-3 and np.allclose(sx2, x2[inl], atol=1e-15)
    assert (srw is None) if w is None else np.array_equal(srw, rw[inl])


def test_the_planar_refinement_runs_at_most_twice() -> None:
    """Noise as large as the threshold: the inlier set still changes after the second refinement, and there
    is no third."""
    rng = np.random.default_rng(60)
    x1, x2, _ = planar_scene(rng, 150)
    x2 = unit(x2 + 5e-3 * rng.normal(size=x2.shape))
    x2[:15] = unit(rng.normal(size=(15, 3)))
    pose, calls = _lm_calls(x1, x2, "planar", None)
    lms = [c for c in calls if c[0] == "_lm"]
    assert len(lms) == 2
    inl = _rows_of(lms[-1][1][4], x1)
    new = np.flatnonzero(sampson_residuals(_planar_E(lms[-1][3])[0], x1, x2) ** 2 < 5e-3**2)
    assert not np.array_equal(new, inl)  # precondition: a third pass would have other inliers
    np.testing.assert_array_equal(np.flatnonzero(pose.inliers), new)
