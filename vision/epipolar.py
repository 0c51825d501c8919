"""Epipolar geometry on the sphere: relative pose from unit bearing vectors, epipoles, servo outputs, arcs.

Conventions (pinned by ``tests/test_epipolar*.py``)
--------------------------------------------------
* Rays are unit 3-vectors in the robot BODY frame (REP 103: x forward, y left, z up), see
  :meth:`vision.camera.UnifiedCamera.lift_body`.
* View 1 = the goal, view 2 = the current view, ``x2 = R x1 + t`` (as PoseLib and pycolmap), ``E = [t]x R``,
  ``x2^T E x1 = 0``.
* Epipoles: ``e1 = -R^T t / |t|`` is the epipole in view 1 (goal body frame) pointing TOWARD camera 2's centre
  (the current position); ``e2 = +t / |t|`` is the epipole in view 2 (current body frame) pointing TOWARD
  camera 1's centre (the goal). Their antipodes are the other intersections of the baseline with the sphere.
* World frame = the goal robot frame of the paper, goal pose ``(0, 0, pi/2)``, poses ``(x, y, theta)``.
  Servo outputs by their geometric meaning: ``y2 = atan2(x, y)``, ``y1 = wrap(y2 + theta - pi/2)``.

Residuals are measured on the sphere: the first-order (Sampson) distance of a correspondence to the epipolar
constraint, with the gradients projected on the tangent planes of both rays, in radians.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

__all__ = [
    "Quality",
    "RelativePose",
    "arc_lengths",
    "arc_lengths_px",
    "epipolar_conic_px",
    "epipolar_great_circle",
    "essential_from_pose",
    "estimate_relative_pose",
    "geometric_outputs",
    "noise_weights",
    "relative_pose_from_poses",
    "robust_mean",
    "sampson_residuals",
    "servo_outputs",
    "servo_outputs_from_pose",
    "wrap_angle",
]


class Quality(StrEnum):
    """How far an estimate can be trusted."""

    GOOD = "good"
    SHORT_BASELINE = "short_baseline"  # parallax of the inliers too small: the epipoles are noise-dominated
    TOO_FEW_INLIERS = "too_few_inliers"
    PLANAR_SCENE = "planar_scene"  # inlier points lie on one plane: E is ambiguous (twisted pair)
    DEGENERATE = "degenerate"  # the data do not determine E (e.g. all rays in the plane of motion)


@dataclass(frozen=True)
class RelativePose:
    """A relative pose ``x2 = R x1 + t`` (view 1 = goal, view 2 = current, body frames) estimated from rays.

    ``E`` (3x3, unit Frobenius norm, ``E = [t]x R``), ``R`` (3x3), ``t`` (unit 3-vector; the sign chosen by
    positive depths along the rays), ``inliers`` (bool mask over the input correspondences), ``n_inliers``,
    ``e1`` = ``-R^T t`` (view 1, pointing toward camera 2's centre), ``e2`` = ``+t`` (view 2, pointing toward
    camera 1's centre), residual statistics over the inliers in radians on the sphere (``residual_median``,
    ``residual_rms``, ``sigma``: a robust noise scale), ``parallax_median`` (rad: median angle between
    ``R x1`` and ``x2`` over the inliers), ``quality``, ``method``, ``iterations`` (hypotheses drawn).
    """

    E: np.ndarray
    R: np.ndarray
    t: np.ndarray
    inliers: np.ndarray
    n_inliers: int
    e1: np.ndarray
    e2: np.ndarray
    residual_median: float
    residual_rms: float
    sigma: float
    parallax_median: float
    quality: Quality
    method: str
    iterations: int

    @property
    def ok(self) -> bool:
        """``quality == "good"``."""
        return self.quality is Quality.GOOD


# ------------------------------------------------------------------------------------------ small helpers
def wrap_angle(a: Any) -> Any:
    """Wrap angles (rad) to (-pi, pi]."""
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2.0 * np.pi)
    return float(w) if np.ndim(w) == 0 else w


def _rz(phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


#: the generators of so(3): _GENERATORS[k] = [e_k]x
_GENERATORS = np.array([
    [[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
    [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]],
    [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
])


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _so3_exp(w: np.ndarray) -> np.ndarray:
    x, y, z = float(w[0]), float(w[1]), float(w[2])
    th2 = x * x + y * y + z * z
    if th2 < 1e-24:
        a, b = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    # Rodrigues: I + a K + b K^2 with K = [w]x, K^2 = w w^T - th2 I
    return np.array([
        [1.0 + b * (x * x - th2), -a * z + b * x * y, a * y + b * x * z],
        [a * z + b * x * y, 1.0 + b * (y * y - th2), -a * x + b * y * z],
        [-a * y + b * x * z, a * x + b * y * z, 1.0 + b * (z * z - th2)],
    ])


def essential_from_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``E = [t]x R`` normalised to unit Frobenius norm."""
    E = _skew(np.asarray(t, dtype=np.float64)) @ np.asarray(R, dtype=np.float64)
    n = np.linalg.norm(E)
    return E / n if n > 0 else E


def _check_weights(weights: Any, n: int) -> np.ndarray | None:
    """Per-correspondence residual scale factors sqrt(w / mean(w)) from weights w (N,) > 0, or None."""
    if weights is None:
        return None
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (n,):
        raise ValueError(f"weights: expected shape ({n},) (one per correspondence), got {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ValueError("weights: expected finite positive values")
    return np.sqrt(w / float(np.mean(w)))


def noise_weights(pixels_per_radian1: Any, pixels_per_radian2: Any) -> np.ndarray:
    """Weights for :func:`estimate_relative_pose` from the image scale at each ray of both views.

    ``pixels_per_radian1/2`` (N,): how many pixels one radian on the sphere spans at each ray (see
    :meth:`vision.camera.UnifiedCamera.pixels_per_radian_body`); with isotropic pixel noise the angular noise
    of a ray is proportional to its inverse, and a correspondence's Sampson residual then has variance
    proportional to ``(1/k1^2 + 1/k2^2) / 2``: the weight is its inverse."""
    k1 = np.asarray(pixels_per_radian1, dtype=np.float64)
    k2 = np.asarray(pixels_per_radian2, dtype=np.float64)
    return 2.0 / (1.0 / (k1 * k1) + 1.0 / (k2 * k2))


def _check_rays(rays1: Any, rays2: Any, minimal: int) -> tuple[np.ndarray, np.ndarray]:
    x1 = np.asarray(rays1, dtype=np.float64)
    x2 = np.asarray(rays2, dtype=np.float64)
    for name, x in (("rays1", x1), ("rays2", x2)):
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"{name}: expected an array of shape (N, 3), got shape {x.shape}")
    if x1.shape != x2.shape:
        raise ValueError(f"rays1 and rays2: expected the same shape (one row per correspondence), "
                         f"got {x1.shape} and {x2.shape}")
    if x1.shape[0] < minimal:
        raise ValueError(f"rays1/rays2: need at least {minimal} correspondences, got {x1.shape[0]}")
    for name, x in (("rays1", x1), ("rays2", x2)):
        bad = ~np.all(np.isfinite(x), axis=1)
        if bad.any():
            raise ValueError(f"{name}: non-finite values in row(s) {np.flatnonzero(bad)[:10].tolist()}")
        n = np.linalg.norm(x, axis=1)
        zero = n < 1e-12
        if zero.any():
            raise ValueError(f"{name}: zero-length ray(s) in row(s) {np.flatnonzero(zero)[:10].tolist()}")
    x1 = x1 / np.linalg.norm(x1, axis=1)[:, None]
    x2 = x2 / np.linalg.norm(x2, axis=1)[:, None]
    return np.ascontiguousarray(x1), np.ascontiguousarray(x2)


def sampson_residuals(E: np.ndarray, rays1: np.ndarray, rays2: np.ndarray) -> np.ndarray:
    """Signed first-order distance on the sphere (rad) of each correspondence to ``x2^T E x1 = 0``.

    ``E`` may be one (3, 3) matrix -> (N,), or a stack (M, 3, 3) -> (M, N). The gradients are projected on the
    tangent planes of the unit rays, so the value is the angular displacement (split over both rays) that puts
    the pair on the constraint."""
    E = np.asarray(E, dtype=np.float64)
    single = E.ndim == 2
    Es = E[None] if single else E
    Ex1 = np.matmul(Es, rays1.T)  # (M, 3, N)
    Etx2 = np.matmul(np.swapaxes(Es, 1, 2), rays2.T)  # (M, 3, N)
    c = np.sum(Ex1 * rays2.T[None, :, :], axis=1)
    den = np.sum(Ex1 * Ex1, axis=1) + np.sum(Etx2 * Etx2, axis=1) - 2.0 * c * c
    r = c / np.sqrt(np.maximum(den, 1e-300))
    return r[0] if single else r


def _depths(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares depths (l1, l2) with ``l2 x2 ~= l1 R x1 + t`` for unit rays."""
    a = x1 @ R.T
    c = np.sum(a * x2, axis=1)
    at = a @ t
    bt = x2 @ t
    det = np.maximum(1.0 - c * c, 1e-12)
    l1 = (-at + c * bt) / det
    l2 = (bt - c * at) / det
    return l1, l2


def _cheirality(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> int:
    l1, l2 = _depths(R, t, x1, x2)
    return int(np.count_nonzero((l1 > 0) & (l2 > 0))) - int(np.count_nonzero((l1 < 0) & (l2 < 0)))


def _median(v: np.ndarray) -> float:
    """Median of a non-empty 1-D array (no NaN checks; faster than ``np.median`` for small arrays)."""
    n = v.size
    k = n // 2
    p = np.partition(v, k - 1 if n % 2 == 0 else k)
    if n % 2:
        return float(p[k])
    return 0.5 * float(p[k - 1] + np.min(p[k:]))


def robust_mean(values: Any, *, c: float = 1.345, iterations: int = 10) -> float:
    """Huber M-estimate of the location of ``values`` (scale 1.4826 x MAD). NaNs ignored; NaN if empty."""
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan")
    mu = float(np.median(v))
    s = 1.4826 * float(np.median(np.abs(v - mu)))
    if s <= 0:
        return mu
    for _ in range(iterations):
        r = (v - mu) / s
        w = np.minimum(1.0, c / np.maximum(np.abs(r), 1e-12))
        mu_new = float(np.sum(w * v) / np.sum(w))
        if abs(mu_new - mu) < 1e-12 * (1.0 + abs(mu)):
            mu = mu_new
            break
        mu = mu_new
    return mu


# ---------------------------------------------------------------------------------- planar parametrisation
# Planar motion: R = Rz(phi), t = (tx, ty, 0). E = [[0, 0, a], [0, 0, b], [c, d, 0]] with a = ty, b = -tx,
# c = tx sin(phi) - ty cos(phi), d = tx cos(phi) + ty sin(phi): two degrees of freedom
# (a^2 + b^2 = c^2 + d^2).
def _planar_design(x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    return np.stack([x2[:, 0] * x1[:, 2], x2[:, 1] * x1[:, 2], x2[:, 2] * x1[:, 0], x2[:, 2] * x1[:, 1]],
                    axis=1)


def _planar_h(phi: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """(a, b, c, d) for R = Rz(phi), t = (cos psi, sin psi, 0); broadcasts, last axis = 4."""
    tx, ty = np.cos(psi), np.sin(psi)
    s, co = np.sin(phi), np.cos(phi)
    return np.stack([ty, -tx, tx * s - ty * co, tx * co + ty * s], axis=-1)


def _planar_decompose(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest planar motion (phi, psi) of (a, b, c, d) rows (M, 4); psi: t's azimuth up to t's sign."""
    a, b, c, d = h[..., 0], h[..., 1], h[..., 2], h[..., 3]
    tx, ty = -b, a
    cphi = tx * d - ty * c
    sphi = tx * c + ty * d
    return np.arctan2(sphi, cphi), np.arctan2(ty, tx)


def _planar_residuals(h: np.ndarray, x1: np.ndarray, x2: np.ndarray,
                      A: np.ndarray | None = None) -> np.ndarray:
    """Sampson residuals (M, N) for planar hypotheses h (M, 4): the fast path of ``sampson_residuals``."""
    if A is None:
        A = _planar_design(x1, x2)
    c = h @ A.T  # (M, N)
    a, b, cc, dd = h[:, 0:1], h[:, 1:2], h[:, 2:3], h[:, 3:4]
    z1, z2 = x1[:, 2][None, :], x2[:, 2][None, :]
    e1z = cc * x1[:, 0][None, :] + dd * x1[:, 1][None, :]
    e2z = a * x2[:, 0][None, :] + b * x2[:, 1][None, :]
    den = (a * a + b * b) * z1 * z1 + e1z * e1z + (cc * cc + dd * dd) * z2 * z2 + e2z * e2z - 2.0 * c * c
    return c / np.sqrt(np.maximum(den, 1e-300))


def _planar_minimal(A: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """2-point minimal solver, vectorised over samples idx (K, 2) -> hypotheses (M, 4), <= 2 per sample."""
    As = A[idx]  # (K, 2, 4)
    _, _, vt = np.linalg.svd(As, full_matrices=True)
    v1, v2 = vt[:, 2, :], vt[:, 3, :]
    D = np.array([1.0, 1.0, -1.0, -1.0])
    q11 = np.sum(v1 * v1 * D, axis=1)
    q12 = np.sum(v1 * v2 * D, axis=1)
    q22 = np.sum(v2 * v2 * D, axis=1)
    # q(v1 + mu v2) = q11 + 2 mu q12 + mu^2 q22 = 0; and q(v2) = 0 when q22 = 0 (then mu = -q11 / (2 q12)).
    disc = q12 * q12 - q11 * q22
    ok = disc >= 0
    sq = np.sqrt(np.where(ok, disc, 0.0))
    hyps = []
    with np.errstate(divide="ignore", invalid="ignore"):
        for sgn in (1.0, -1.0):
            # stable form: mu = q11 / (-q12 -/+ sq)  (the roots of q22 mu^2 + 2 q12 mu + q11 = 0)
            den = -q12 - sgn * sq
            mu = q11 / den
            h = v1 + mu[:, None] * v2
            good = ok & np.isfinite(mu) & (np.abs(den) > 1e-15)
            hyps.append(h[good])
    H = np.concatenate(hyps, axis=0)
    n = np.linalg.norm(H, axis=1)
    return H[n > 0] / n[n > 0, None]


def _normal_matrix(A: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """``A^T diag(w) A`` (tall-matrix LAPACK calls such as an SVD of A are slow under multithreaded
    OpenBLAS on a loaded machine; the normal matrix has at most 9 columns)."""
    return A.T @ A if w is None else (A.T * w) @ A


def _null_vector(A: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Unit vector minimising ``|diag(sqrt(w)) A v|``: the eigenvector of the smallest eigenvalue of
    ``A^T diag(w) A``."""
    _, vec = np.linalg.eigh(_normal_matrix(A, w))
    return vec[:, 0]


def _singular_values(A: np.ndarray) -> np.ndarray:
    """Singular values of a tall A, largest first (from the eigenvalues of ``A^T A``)."""
    ev = np.linalg.eigvalsh(_normal_matrix(A))[::-1]
    return np.sqrt(np.maximum(ev, 0.0))


def _planar_scan_psi(phi: float, x1: np.ndarray, x2: np.ndarray, threshold: float,
                     rw: np.ndarray | None = None, n: int = 90) -> tuple[float, float]:
    """Best translation azimuth psi on a grid over [0, pi) (t and -t give the same E) for the rotation phi,
    by the Cauchy-robust Sampson cost; refined by a parabola through the best grid point and neighbours.
    """
    psis = np.arange(n) * (np.pi / n)
    H = _planar_h(np.full(n, phi), psis)
    r = _planar_residuals(H, x1, x2)
    if rw is not None:
        r = r * rw[None, :]
    c2 = (0.5 * threshold) ** 2
    cost = np.sum(np.log1p(r * r / c2), axis=1)
    j = int(np.argmin(cost))
    cm, c0, cp = cost[(j - 1) % n], cost[j], cost[(j + 1) % n]
    den = cm - 2.0 * c0 + cp
    off = 0.5 * (cm - cp) / den if den > 0 else 0.0
    return phi, float(psis[j] + np.clip(off, -1.0, 1.0) * (np.pi / n))


def _planar_linear(A: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Linear (>= 3 points) planar estimate: weighted least-squares null vector on planar motion."""
    phi, psi = _planar_decompose(_null_vector(A, w)[None, :])
    return _planar_h(phi, psi)[0]


# ------------------------------------------------------------------------------------ general (8-point)
def _rank2(E: np.ndarray) -> np.ndarray:
    """Project (M, 3, 3) matrices onto essential matrices (singular values 1, 1, 0), unit Frobenius norm."""
    u, _, vt = np.linalg.svd(E)
    S = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    return np.matmul(u * S[None, None, :], vt)


def _general_design(x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    return (x2[:, :, None] * x1[:, None, :]).reshape(-1, 9)


def _general_minimal(A: np.ndarray, idx: np.ndarray, pivot: int | None = None,
                     project: bool = True) -> np.ndarray:
    """8-point hypotheses (K, 3, 3) for the samples idx (K, 8); ``project``: onto rank 2 (else the raw null
    vectors, for a first cheap ranking). ``pivot`` (an entry of E, 0..8, that is far from zero in the
    current best model): solve the 8x8 system with that entry set to 1, ten times cheaper than the
    eigen-decomposition used without it (or when a sample's system is singular)."""
    As = A[idx]  # (K, 8, 9)
    v = None
    if pivot is not None:
        cols = [c for c in range(9) if c != pivot]
        try:
            sol = np.linalg.solve(As[:, :, cols], -As[:, :, pivot : pivot + 1])[:, :, 0]
        except np.linalg.LinAlgError:
            sol = None
        if sol is not None and np.all(np.isfinite(sol)):
            v = np.empty((As.shape[0], 9))
            v[:, cols] = sol
            v[:, pivot] = 1.0
            v /= np.linalg.norm(v, axis=1, keepdims=True)
    if v is None:
        # null vector of the 8x9 system = eigenvector of the smallest eigenvalue of A^T A
        _, vec = np.linalg.eigh(np.matmul(np.swapaxes(As, 1, 2), As))
        v = vec[:, :, 0]
    E = v.reshape(-1, 3, 3)
    return _rank2(E) if project else E


def _general_linear(A: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    return _rank2(_null_vector(A, w).reshape(1, 3, 3))[0]


def _decompose_essential(E: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    u, _, vt = np.linalg.svd(E)
    if np.linalg.det(u) < 0:
        u = -u
    if np.linalg.det(vt) < 0:
        vt = -vt
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    t = u[:, 2]
    R1 = u @ W @ vt
    R2 = u @ W.T @ vt
    return [(R1, t), (R1, -t), (R2, t), (R2, -t)]


# ------------------------------------------------------------------------------------ robust machinery
def _sampson_jac(E: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sampson residuals on the sphere (N,) and their derivative with respect to the entries of E (N, 9)."""
    u = x1 @ E.T  # E x1
    v = x2 @ E  # E^T x2
    c = np.sum(x2 * u, axis=1)
    den = np.maximum(np.sum(u * u, axis=1) + np.sum(v * v, axis=1) - 2.0 * c * c, 1e-30)
    sd = np.sqrt(den)
    r = c / sd
    dc = (x2[:, :, None] * x1[:, None, :]).reshape(-1, 9)
    dden = 2.0 * ((u[:, :, None] * x1[:, None, :]) + (x2[:, :, None] * v[:, None, :])).reshape(-1, 9)
    dden -= 4.0 * c[:, None] * dc
    dr = dc / sd[:, None] - (0.5 * c / (den * sd))[:, None] * dden
    return r, dr


def _planar_E(s: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """E(phi, psi) of the planar model and its derivative (9, 2) with respect to (phi, psi): the model
    :func:`_lm` refines in the planar method."""
    # a = sin psi, b = -cos psi, c = sin(phi - psi), d = cos(phi - psi)
    sp, cp = math.sin(s[1]), math.cos(s[1])
    sd, cd = math.sin(s[0] - s[1]), math.cos(s[0] - s[1])
    E = np.array([[0.0, 0.0, sp], [0.0, 0.0, -cp], [sd, cd, 0.0]])
    dE = np.zeros((9, 2))
    dE[6, 0], dE[7, 0] = cd, -sd
    dE[2, 1], dE[5, 1], dE[6, 1], dE[7, 1] = cp, sp, -cd, sd
    return E, dE


def _planar_step(s: tuple[float, float], d: np.ndarray) -> tuple[float, float]:
    """(phi, psi) moved by the step ``d`` of :func:`_lm`."""
    return (s[0] + float(d[0]), s[1] + float(d[1]))


def _lm(
    E_of: Callable[[Any], tuple[np.ndarray, np.ndarray]],
    apply: Callable[[Any, np.ndarray], Any],
    state: Any,
    n_params: int,
    x1: np.ndarray,
    x2: np.ndarray,
    scale: float,
    rw: np.ndarray | None = None,
    iterations: int = 15,
    rtol: float = 1e-6,
) -> Any:
    """Levenberg-Marquardt on the Cauchy-robustified Sampson error (IRLS weights) of E.

    ``E_of(state) -> (E (3, 3), dE (9, n_params))``: E and its derivative along the local coordinates that
    ``apply(state, delta) -> state`` moves along. ``scale`` (rad): the Cauchy scale."""
    c2 = scale * scale

    def cost(r: np.ndarray) -> float:
        return float(np.sum(np.log1p(r * r / c2)))

    def rj(E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r, dr = _sampson_jac(E, x1, x2)
        return (r, dr) if rw is None else (r * rw, dr * rw[:, None])

    def r_only(E: np.ndarray) -> np.ndarray:
        r = sampson_residuals(E, x1, x2)
        return r if rw is None else r * rw

    E, dE = E_of(state)
    r, dr = rj(E)
    f = cost(r)
    lam = 1e-4
    for _ in range(iterations):
        J = dr @ dE
        w = 1.0 / (1.0 + r * r / c2)
        JtW = J.T * w
        H = JtW @ J
        g = JtW @ r
        improved = small = False
        for _ in range(6):
            try:
                delta = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            cand = apply(state, delta)
            Ec, dEc = E_of(cand)
            rc = r_only(Ec)
            fc = cost(rc)
            if fc <= f:
                small = float(np.max(np.abs(delta))) < 1e-10 or (f - fc) <= rtol * max(f, 1e-300)
                state, E, dE, f, improved = cand, Ec, dEc, fc, True
                if not small:
                    r, dr = rj(E)
                lam = max(lam / 10, 1e-9)
                break
            lam *= 10
        if not improved or small:
            break
    return state


def _n_iterations(inlier_ratio: float, m: int, confidence: float) -> float:
    p = inlier_ratio**m
    if p <= 0:
        return math.inf
    if p >= 1:
        return 0.0
    return math.log(1.0 - confidence) / math.log(1.0 - p)


def _sample(rng: np.random.Generator, n: int, k: int, m: int) -> np.ndarray:
    """k random subsets of size m from range(n), each without repetition (K, m)."""
    return np.argpartition(rng.random((k, n)), m, axis=1)[:, :m] if n > m else np.tile(np.arange(n), (k, 1))


def _sample_fast(rng: np.random.Generator, n: int, k: int, m: int) -> np.ndarray:
    """As :func:`_sample` (K, m), by integer draws with the rows that repeat an index drawn again (far
    cheaper than ordering k x n random keys when n >> m)."""
    if n < 4 * m:
        return _sample(rng, n, k, m)
    idx = rng.integers(0, n, (k, m))
    for _ in range(8):
        srt = np.sort(idx, axis=1)
        bad = np.flatnonzero(np.any(srt[:, 1:] == srt[:, :-1], axis=1))
        if bad.size == 0:
            return idx
        idx[bad] = rng.integers(0, n, (bad.size, m))
    srt = np.sort(idx, axis=1)
    bad = np.flatnonzero(np.any(srt[:, 1:] == srt[:, :-1], axis=1))
    if bad.size:
        idx[bad] = _sample(rng, n, bad.size, m)
    return idx


# --------------------------------------------------------------------------------------------- estimator
#: the final refinement of the general method uses the correspondences whose residual is under this many
#: thresholds (outside it a Cauchy weight is below 20 % anyway)
_FINAL_GATE = 2.0
_FINAL_SCALE = 1.0  # the Cauchy scale of the final refinement, in thresholds
_GATE_SIGMAS = 4.0
#: below this median parallax (rad, sine of the angle between R x1 and x2 over the inliers) the general method
#: also scans t's direction globally before its final refinement
_SCAN_PARALLAX = 0.05
_SCAN_GRID = 200  # directions on the half sphere (about 10 deg apart)
_SCAN_SAME = math.cos(math.radians(15.0))  # a scanned t this close to the refined one is in the same basin


def _half_sphere_grid(n: int) -> np.ndarray:
    """About n unit vectors (M, 3) with z >= 0, evenly spread (a Fibonacci lattice)."""
    k = np.arange(2 * n) + 0.5
    z = 1.0 - k / n
    keep = z >= 0
    z, k = z[keep], k[keep]
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    a = k * (math.pi * (3.0 - math.sqrt(5.0)))
    return np.stack([r * np.cos(a), r * np.sin(a), z], axis=1)


_T_GRID = _half_sphere_grid(_SCAN_GRID)


def _scan_translation(R: np.ndarray, x1: np.ndarray, x2: np.ndarray, threshold: float,
                      rw: np.ndarray | None = None) -> np.ndarray:
    """The direction t (unit, up to sign) on a grid of the half sphere with the lowest Cauchy-robust Sampson
    cost for the rotation R: for E = [t]x R, ``x2^T E x1 = t . (R x1 x x2)`` and the Sampson denominator is
    ``1 - (t . R x1)^2 + 1 - (t . x2)^2 - 2 c^2``."""
    a = x1 @ R.T
    m = np.cross(a, x2)
    T = _T_GRID
    c = T @ m.T
    ta = T @ a.T
    tb = T @ x2.T
    den = 2.0 - ta * ta - tb * tb - 2.0 * c * c
    r = c / np.sqrt(np.maximum(den, 1e-300))
    if rw is not None:
        r = r * rw[None, :]
    cost = np.sum(np.log1p(r * r / (0.25 * threshold * threshold)), axis=1)
    return T[int(np.argmin(cost))].copy()
#: preemptive ranking of the general method's hypotheses (batches of more than _PRE_KEEP, N >= _PRE_MIN_N):
#: all are scored on _PRE_SUBSET random correspondences, the best 1/_PRE_FRACTION (at least _PRE_KEEP) on all
_PRE_MIN_N = 120
_PRE_SUBSET = 40
_PRE_FRACTION = 8
_PRE_KEEP = 8

def estimate_relative_pose(
    rays1: Any,
    rays2: Any,
    *,
    method: str = "planar",
    rng: np.random.Generator | int | None = None,
    threshold: float = 5e-3,
    max_iterations: int = 2000,
    min_iterations: int = 32,
    confidence: float = 0.99,
    batch: int = 32,
    min_inliers: int = 12,
    short_baseline_parallax: float = 0.01,
    refine: bool = True,
    weights: Any = None,
) -> RelativePose:
    """Robust relative pose ``x2 = R x1 + t`` from rays of the same points (view 1 = goal, view 2 = current).

    ``rays1``, ``rays2``: (N, 3) rays in the BODY frames of view 1 and view 2 (any length > 0, normalised
    here). ``method``: ``"planar"`` (R = Rz(phi), t in the xy plane: 2-point minimal solver, 2 DoF) or
    ``"general"`` (normalised linear 8-point with projection on rank 2). Either runs inside MSAC with local
    optimisation (linear re-fit on the inliers) and a Sampson error on the sphere; ``threshold`` (rad) is the
    inlier bound of that error. The best model is then refined by Levenberg-Marquardt with Cauchy M-estimator
    weights (``refine``): for the planar method on its inliers, after a global scan of t's azimuth; for the
    general method over R on SO(3) and t on S^2 with a fixed loss (Cauchy scale = ``threshold``) on the
    correspondences within a gate of 4 robust sigmas of the inliers' residuals (1-2 thresholds), so that the
    result does not depend on which sample won; at short baselines (median parallax under 0.05 rad) it also
    scans t's direction on a grid of the half sphere and refines from there, keeping the lower cost. It ranks
    large batches of hypotheses on 40 random correspondences first and scores only the best eighth on all of
    them. The sign of t (and, for the general method, the choice among the four decompositions of E) is
    decided by positive depths along the rays.

    ``rng``: a ``numpy.random.Generator`` or a seed (the result is deterministic for a given seed).
    Raises ``ValueError`` for fewer correspondences than the minimal set, non-finite values, zero rays or
    mismatched shapes. Degenerate data give a result whose ``quality`` says so (never a silent pose).
    """
    if method not in ("planar", "general"):
        raise ValueError(f"method: expected 'planar' or 'general', got {method!r}")
    if not (threshold > 0 and math.isfinite(threshold)):
        raise ValueError(f"threshold: expected a positive number of radians, got {threshold!r}")
    if max_iterations < 1:
        raise ValueError(f"max_iterations: expected >= 1, got {max_iterations}")
    m = 2 if method == "planar" else 8
    x1, x2 = _check_rays(rays1, rays2, 3 if method == "planar" else 8)
    rw = _check_weights(weights, x1.shape[0])
    wl = None if rw is None else rw * rw
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    n = x1.shape[0]
    th2 = threshold * threshold

    if method == "planar":
        A = _planar_design(x1, x2)

        def minimal(idx: np.ndarray) -> np.ndarray:
            return _planar_minimal(A, idx)

        def resid(H: np.ndarray) -> np.ndarray:
            r = _planar_residuals(H, x1, x2, A)
            return r if rw is None else r * rw[None, :]

        def linear(w: np.ndarray) -> np.ndarray:
            return _planar_linear(A, w if wl is None else w * wl)[None, :]
    else:
        A = _general_design(x1, x2)

        def minimal(idx: np.ndarray) -> np.ndarray:
            # the first batch by eigen-decomposition, later ones by the cheaper pivoted solve (an entry that
            # is large in the best model so far is set to 1)
            pivot = None if best_h is None else int(np.argmax(np.abs(best_h[0].ravel())))
            if n < _PRE_MIN_N or idx.shape[0] <= _PRE_KEEP:
                return _general_minimal(A, idx, pivot)
            # preemptive ranking: the raw hypotheses are scored on a random subset of the correspondences, and
            # only the best ones are projected on rank 2 and scored on all of them
            Hr = _general_minimal(A, idx, pivot, project=False)
            sub = gen.choice(n, _PRE_SUBSET, replace=False)
            rs = sampson_residuals(Hr, x1[sub], x2[sub])
            if rw is not None:
                rs = rs * rw[sub][None, :]
            keep_n = max(_PRE_KEEP, idx.shape[0] // _PRE_FRACTION)
            keep = np.argpartition(np.minimum(rs * rs, th2).sum(axis=1), keep_n - 1)[:keep_n]
            return _rank2(Hr[keep])

        def resid(H: np.ndarray) -> np.ndarray:
            r = sampson_residuals(H, x1, x2)
            return r if rw is None else r * rw[None, :]

        def linear(w: np.ndarray) -> np.ndarray:
            return _general_linear(A, w if wl is None else w * wl)[None]

    lo_steps = 3
    best_h = None
    best_score = math.inf
    best_r = None
    drawn = 0
    needed = float(max_iterations)
    while drawn < min(needed, max_iterations) or drawn < min_iterations:
        # after the first batch, draw what the stopping rule still asks for (up to 8 batches at once): fewer,
        # larger vectorised batches when the inlier ratio is low
        want = batch if drawn == 0 or not math.isfinite(needed) else math.ceil(needed) - drawn
        k = min(max(batch, min(want, 8 * batch)), max_iterations - drawn) if drawn < max_iterations else 0
        if k <= 0:
            break
        idx = _sample(gen, n, k, m) if method == "planar" else _sample_fast(gen, n, k, m)
        drawn += k
        H = minimal(idx)
        if H.shape[0] == 0:
            continue
        R2 = resid(H) ** 2
        scores = np.minimum(R2, th2).sum(axis=1)
        j = int(np.argmin(scores))
        if scores[j] < best_score:
            h, r2, score = H[j : j + 1], R2[j], float(scores[j])
            # local optimisation: weighted linear re-fit on the inliers, kept while it improves the score
            for _ in range(lo_steps):
                inl = r2 < th2
                if np.count_nonzero(inl) < m + 2:
                    break
                w = np.where(inl, 1.0 - r2 / th2, 0.0) + 1e-9
                hl = linear(w)
                r2l = resid(hl)[0] ** 2
                sl = float(np.minimum(r2l, th2).sum())
                if sl < score:
                    gain = score - sl
                    h, r2, score = hl, r2l, sl
                    if gain < 1e-3 * score:
                        break
                else:
                    break
            if score < best_score:
                best_h, best_r, best_score = h, r2, score
                ratio = float(np.count_nonzero(best_r < th2)) / n
                needed = _n_iterations(ratio, m, confidence)

    if best_h is None:
        return _degenerate_result(x1, x2, method, drawn)

    inl = best_r < th2
    # --------------------------------------------------------------- decomposition + refinement
    if method == "planar":
        phi, psi = _planar_decompose(best_h)
        state = (float(phi[0]), float(psi[0]))

        def residual_p(s: tuple[float, float], xa: np.ndarray, xb: np.ndarray,
                       wa: np.ndarray | None) -> np.ndarray:
            r = _planar_residuals(_planar_h(np.array([s[0]]), np.array([s[1]])), xa, xb)[0]
            return r if wa is None else r * wa

        if refine and np.count_nonzero(inl) >= 3:
            # At short baselines every direction of t fits the inliers almost equally well, so the sampled
            # hypothesis says little about t and the cost in psi has several local minima: scan psi globally
            # (rotation fixed, it is well determined), then refine both jointly.
            state = _planar_scan_psi(state[0], x1[inl], x2[inl], threshold, None if rw is None else rw[inl])
            for _ in range(2):
                xa, xb, wa = x1[inl], x2[inl], None if rw is None else rw[inl]
                r0 = residual_p(state, xa, xb, wa)
                scale = max(2.3849 * 1.4826 * _median(np.abs(r0)), threshold / 20)
                state = _lm(_planar_E, _planar_step, state, 2, xa, xb, scale, wa, iterations=20, rtol=1e-9)
                new = residual_p(state, x1, x2, rw) ** 2 < th2
                same = bool(np.array_equal(new, inl))
                inl = new
                if same:
                    break
        phi_f, psi_f = state
        R = _rz(phi_f)
        t = np.array([math.cos(psi_f), math.sin(psi_f), 0.0])
        if _cheirality(R, t, x1[inl], x2[inl]) < 0:
            t = -t
    else:
        E0 = best_h[0]
        cands = _decompose_essential(E0)
        xi1, xi2 = x1[inl], x2[inl]
        # (R, -t) flips every depth: its score is minus that of (R, t)
        s0, s2 = _cheirality(*cands[0], xi1, xi2), _cheirality(*cands[2], xi1, xi2)
        scores_c = [s0, -s0, s2, -s2]
        R, t = cands[int(np.argmax(scores_c))]

        def residual_g(s: tuple[np.ndarray, np.ndarray], xa: np.ndarray, xb: np.ndarray,
                       wa: np.ndarray | None) -> np.ndarray:
            r = sampson_residuals(_skew(s[1]) @ s[0], xa, xb)
            return r if wa is None else r * wa

        def E_g(s: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
            txR = _skew(s[1]) @ s[0]
            dE = np.empty((9, 5))
            dE[:, :3] = np.matmul(txR, _GENERATORS).reshape(3, 9).T  # R <- R exp([w]x)
            dE[:, 3:] = np.matmul((s[2] @ _GENERATORS.reshape(3, 9)).reshape(2, 3, 3), s[0]).reshape(2, 9).T
            return txR, dE

        def apply_g(s: tuple[np.ndarray, np.ndarray, np.ndarray],
                    d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            # s = (R, t, tangent basis of t (2, 3)); the basis is re-derived only when a step is taken
            Rn = s[0] @ _so3_exp(d[:3])
            tn = s[1] + d[3] * s[2][0] + d[4] * s[2][1]
            return Rn, tn / math.sqrt(float(tn @ tn)), s[2]

        def with_basis(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            a = np.array([1.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            b1 = _skew(t) @ a
            b1 /= math.sqrt(float(b1 @ b1))
            return R, t, np.stack([b1, _skew(t) @ b1])

        state_g = with_basis(R, t)
        if refine and np.count_nonzero(inl) >= 8:

            def final(st: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[tuple, float]:
                # M-estimate with a fixed loss: Cauchy with the inlier bound as its scale (``_FINAL_SCALE``),
                # over every correspondence within a gate (4 robust sigmas of the inliers' residuals, 1 to
                # ``_FINAL_GATE`` thresholds), re-gated until the gate settles. A loss that depends neither on
                # the winning sample's inlier set nor on a data-driven scale converges to one optimum
                # whatever the seed. Returns the state and its cost (Cauchy, truncated at the widest gate).
                gate = None
                for _ in range(3):
                    r2_all = residual_g(st, x1, x2, rw) ** 2
                    r2_in = r2_all[r2_all < th2]
                    sig = 1.4826 * math.sqrt(_median(r2_in)) if r2_in.size else threshold
                    g = min(_FINAL_GATE * threshold, max(threshold, _GATE_SIGMAS * sig))
                    new_gate = r2_all < g * g
                    if np.count_nonzero(new_gate) < 8 or (gate is not None and np.array_equal(new_gate,
                                                                                              gate)):
                        break
                    gate = new_gate
                    st = with_basis(st[0], st[1])
                    st = _lm(E_g, apply_g, st, 5, x1[gate], x2[gate], _FINAL_SCALE * threshold,
                             None if rw is None else rw[gate], iterations=20, rtol=1e-9)
                r2_all = np.minimum(residual_g(st, x1, x2, rw) ** 2, _FINAL_GATE**2 * th2)
                return st, float(np.sum(np.log1p(r2_all / (_FINAL_SCALE * threshold) ** 2)))

            state_g, cost_g = final(state_g)
            xr = x1[inl] @ state_g[0].T
            par = np.linalg.norm(np.cross(xr, x2[inl]), axis=1)
            if _median(par) < _SCAN_PARALLAX:
                # short baseline: the cost in t is flat with several local minima, the sample says little
                # about t. Scan t over a grid of the half sphere (R fixed, it is well determined) and refine
                # from the best direction too; keep the lower cost.
                t_scan = _scan_translation(state_g[0], x1[inl], x2[inl], threshold,
                                           None if rw is None else rw[inl])
                if abs(float(t_scan @ state_g[1])) < _SCAN_SAME:
                    cand, cost_c = final(with_basis(state_g[0], t_scan))
                    if cost_c < cost_g:
                        state_g, cost_g = cand, cost_c
            inl = residual_g(state_g, x1, x2, rw) ** 2 < th2
        R, t = state_g[0], state_g[1]
        # the refinement moves continuously from the chosen decomposition; check only the sign of t again
        if _cheirality(R, t, x1[inl], x2[inl]) < 0:
            t = -t
    return _finish(x1, x2, R, t, inl, method, drawn, threshold, min_inliers, short_baseline_parallax)


def _finish(x1: np.ndarray, x2: np.ndarray, R: np.ndarray, t: np.ndarray, inl: np.ndarray, method: str,
            drawn: int, threshold: float, min_inliers: int, short_parallax: float) -> RelativePose:
    t = t / np.linalg.norm(t)
    E = essential_from_pose(R, t)
    r = sampson_residuals(E, x1, x2)
    ni = int(np.count_nonzero(inl))
    ri = np.abs(r[inl])
    med = _median(ri) if ni else float("nan")
    rms = float(np.sqrt(np.mean(ri * ri))) if ni else float("nan")
    rx = x1[inl] @ R.T
    par = np.arctan2(np.linalg.norm(np.cross(rx, x2[inl]), axis=1), np.sum(rx * x2[inl], axis=1))
    par_med = _median(par) if ni else float("nan")
    quality = Quality.GOOD
    if ni < max(min_inliers, 8 if method == "general" else 3):
        quality = Quality.TOO_FEW_INLIERS
    else:
        A = _planar_design(x1[inl], x2[inl]) if method == "planar" else _general_design(x1[inl], x2[inl])
        s = _singular_values(A)
        if par_med < short_parallax:
            # rotation-compensated rays hardly move: any t fits (a second null direction of the design)
            quality = Quality.SHORT_BASELINE
        elif (method == "general" and (s[-3] < 10.0 * s[-1] or s[-3] <= 1e-6 * s[0])
              and _is_planar_scene(x1[inl], x2[inl], threshold)):
            # a plane leaves a 3-dimensional (near) null space of the 8-point system; confirm by a homography
            quality = Quality.PLANAR_SCENE
        elif s[0] <= 1e-12 or s[-2] <= 1e-6 * s[0] or s[-2] < 1.5 * s[-1]:
            # a second (near-)null direction with parallax: the rays do not pin E down (e.g. all of them in
            # the plane of motion, for the planar model)
            quality = Quality.DEGENERATE
    return RelativePose(
        E=E, R=R, t=t, inliers=inl.copy(), n_inliers=ni, e1=-(R.T @ t), e2=t.copy(), residual_median=med,
        residual_rms=rms, sigma=1.4826 * med, parallax_median=par_med, quality=quality, method=method,
        iterations=drawn,
    )


def _is_planar_scene(x1: np.ndarray, x2: np.ndarray, threshold: float) -> bool:
    """True when one homography ``x2 ~ H x1`` explains >= 90 % of the correspondences within ``threshold``
    (rad): the points lie on one plane (or the motion is a pure rotation), which leaves E ambiguous."""
    n = x1.shape[0]
    if n < 8:
        return False
    # DLT on the sphere: x2 x (H x1) = 0, three rows per point (two independent; all three keep it
    # isotropic for rays in any direction)
    M = np.zeros((n, 3, 9))
    M[:, 0, 3:6] = -x2[:, 2:3] * x1
    M[:, 0, 6:9] = x2[:, 1:2] * x1
    M[:, 1, 0:3] = x2[:, 2:3] * x1
    M[:, 1, 6:9] = -x2[:, 0:1] * x1
    M[:, 2, 0:3] = -x2[:, 1:2] * x1
    M[:, 2, 3:6] = x2[:, 0:1] * x1
    H = _null_vector(M.reshape(-1, 9)).reshape(3, 3)
    hx = x1 @ H.T
    hx /= np.maximum(np.linalg.norm(hx, axis=1, keepdims=True), 1e-300)
    # angle between x2 and the line through +-H x1 (the sign of H is arbitrary)
    c = np.abs(np.sum(hx * x2, axis=1))
    err = np.arccos(np.minimum(c, 1.0))
    return bool(np.mean(err < threshold) >= 0.9)


def _degenerate_result(x1: np.ndarray, x2: np.ndarray, method: str, drawn: int) -> RelativePose:
    nan3 = np.full(3, np.nan)
    return RelativePose(
        E=np.full((3, 3), np.nan), R=np.full((3, 3), np.nan), t=nan3, inliers=np.zeros(x1.shape[0], bool),
        n_inliers=0, e1=nan3, e2=nan3.copy(), residual_median=float("nan"), residual_rms=float("nan"),
        sigma=float("nan"), parallax_median=float("nan"), quality=Quality.DEGENERATE, method=method,
        iterations=drawn,
    )


# ------------------------------------------------------------------------------ poses and servo outputs
def relative_pose_from_poses(goal_pose: Any, current_pose: Any) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth ``(R, t)`` with ``x2 = R x1 + t`` between the body frames of two planar poses.

    Poses ``(x, y, theta)`` (m, m, rad) in the paper's world frame (the goal normally ``(0, 0, pi/2)``).
    ``R = Rz(theta)^T Rz(theta_goal) = Rz(theta_goal - theta)`` (it maps goal-frame coordinates into the
    current frame, so it turns the opposite way to the robot), ``t = Rz(theta)^T (p_goal - p)`` (metres, NOT
    normalised). For the goal at ``(0, 0, pi/2)``: ``R = Rz(pi/2 - theta)`` and ``t = -Rz(theta)^T p``, so
    ``e_goal = -R^T t / |t| = (y, -x, 0) / d`` and ``e_current = t / |t|``."""
    xg, yg, thg = (float(v) for v in goal_pose)
    x, y, th = (float(v) for v in current_pose)
    R = _rz(thg - th)
    t = _rz(th).T @ np.array([xg - x, yg - y, 0.0])
    return R, t


def geometric_outputs(x: float, y: float, theta: float) -> tuple[float, float]:
    """The servo outputs by their geometric meaning for the current pose ``(x, y, theta)`` (goal at
    ``(0, 0, pi/2)``): ``y2 = atan2(x, y)``, ``y1 = wrap(y2 + theta - pi/2)`` (rad, in (-pi, pi])."""
    y2 = math.atan2(x, y)
    return wrap_angle(y2 + theta - math.pi / 2), wrap_angle(y2)


def servo_outputs(e_goal: Any, e_current: Any) -> tuple[float, float]:
    """``(y1, y2)`` (rad) from the two epipoles.

    ``e_goal``: epipole in the GOAL body frame pointing toward the current position (``e1 = -R^T t``).
    ``e_current``: epipole in the CURRENT body frame pointing toward the goal (``e2 = +t``). Only their
    horizontal components are used (any positive scale).

    ``y2 = atan2(-e_goal_y, e_goal_x)`` and ``y1 = atan2(e_current_y, -e_current_x)``. Proof: with
    ``x = d sin y2``, ``y = d cos y2`` (d = |p|), ``e_goal = Rz(pi/2)^T p / d = (y, -x, 0) / d``, so
    ``atan2(-e_goal_y, e_goal_x) = atan2(x, y) = y2``. And ``e_current = -Rz(theta)^T p / d``:
    ``-e_current_x = (x cos(theta) + y sin(theta)) / d = sin(a)`` and
    ``e_current_y = (x sin(theta) - y cos(theta)) / d = -cos(a)`` with ``a = y2 + theta``, so
    ``atan2(e_current_y, -e_current_x) = a - pi/2 = y1`` (mod 2 pi). Pinned by a test over poses all around
    the goal."""
    eg = np.asarray(e_goal, dtype=np.float64).reshape(-1)
    ec = np.asarray(e_current, dtype=np.float64).reshape(-1)
    if eg.shape != (3,) or ec.shape != (3,) or not (np.all(np.isfinite(eg)) and np.all(np.isfinite(ec))):
        raise ValueError(f"servo_outputs: expected two finite 3-vectors, got {e_goal!r}, {e_current!r}")
    if math.hypot(eg[0], eg[1]) < 1e-12 or math.hypot(ec[0], ec[1]) < 1e-12:
        raise ValueError("servo_outputs: an epipole has no horizontal component (vertical baseline)")
    y2 = math.atan2(-eg[1], eg[0])
    y1 = math.atan2(ec[1], -ec[0])
    return wrap_angle(y1), wrap_angle(y2)


def servo_outputs_from_pose(pose: RelativePose) -> tuple[float, float]:
    """``servo_outputs(pose.e1, pose.e2)``."""
    return servo_outputs(pose.e1, pose.e2)


# --------------------------------------------------------------------------------- arcs and conics
def _unit_rows(x: Any, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (N, 3), got {np.shape(x)}")
    n = np.linalg.norm(a, axis=1)
    if not np.all(np.isfinite(n)) or np.any(n < 1e-12):
        raise ValueError(f"{name}: rays must be finite and non-zero")
    return a / n[:, None]


def arc_lengths(rays_goal: Any, rays_current: Any, R: Any, *, toward: Any = None) -> np.ndarray:
    """Arc lengths ``s_i`` (rad) between goal features and rotation-compensated current features.

    ``rays_goal`` (N, 3): view-1 (goal) body-frame rays; ``rays_current`` (N, 3): view-2 (current) rays of the
    same points; ``R``: the rotation of ``x2 = R x1 + t``. The current rays are brought into the goal's
    orientation (``R^T x2``); each then lies with its goal ray on their common epipolar great circle (through
    the epipoles) and ``s_i`` is the angle between the two along it (``>= 0``; zero at the goal).

    ``toward`` (optional 3-vector, goal body frame, e.g. ``(1, 0, 0)`` = the goal's forward axis): return
    SIGNED arcs, positive when the feature moved away from ``toward`` (i.e. the current position is displaced
    from the goal along ``+toward``), negative when it moved toward it. The sign needs only R, not the sign
    of t."""
    g = _unit_rows(rays_goal, "rays_goal")
    c = _unit_rows(rays_current, "rays_current")
    if g.shape != c.shape:
        raise ValueError(f"rays_goal and rays_current: expected the same shape, got {g.shape} and {c.shape}")
    Rm = np.asarray(R, dtype=np.float64)
    if Rm.shape != (3, 3) or not np.all(np.isfinite(Rm)):
        raise ValueError(f"R: expected a finite 3x3 rotation, got shape {Rm.shape}")
    cc = c @ Rm  # rows R^T x2
    s = np.arctan2(np.linalg.norm(np.cross(g, cc), axis=1), np.sum(g * cc, axis=1))
    if toward is None:
        return s
    e = _unit_rows(toward, "toward")[0]
    ang_c = np.arccos(np.clip(cc @ e, -1.0, 1.0))
    ang_g = np.arccos(np.clip(g @ e, -1.0, 1.0))
    return np.where(ang_c >= ang_g, s, -s)


def _slerp_arcs(g: np.ndarray, c: np.ndarray, n: int) -> np.ndarray:
    """(N, n, 3) points on the shorter great-circle arc from g to c (unit rows)."""
    omega = np.arctan2(np.linalg.norm(np.cross(g, c), axis=1), np.sum(g * c, axis=1))  # (N,)
    u = np.linspace(0.0, 1.0, n)[None, :]
    so = np.sin(omega)[:, None]
    small = so < 1e-12
    with np.errstate(invalid="ignore", divide="ignore"):
        wa = np.where(small, 1.0 - u, np.sin((1.0 - u) * omega[:, None]) / so)
        wb = np.where(small, u, np.sin(u * omega[:, None]) / so)
    P = wa[:, :, None] * g[:, None, :] + wb[:, :, None] * c[:, None, :]
    return P / np.linalg.norm(P, axis=2, keepdims=True)


def arc_lengths_px(rays_goal: Any, rays_current: Any, R: Any, camera: Any, *, n_samples: int = 16,
                   toward: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """The arcs of :func:`arc_lengths` measured in pixels along the epipolar conic of the GOAL image.

    The great-circle arc from each goal ray to its rotation-compensated current ray (body frame of view 1) is
    sampled at ``n_samples`` points, projected through ``camera`` (a :class:`vision.camera.UnifiedCamera`,
    mounting applied) and the polyline length summed. Returns ``(s_px (N,), valid (N,))``; invalid where a
    sample has no finite projection (NaN there). ``toward``: signed, as in :func:`arc_lengths`."""
    g = _unit_rows(rays_goal, "rays_goal")
    c = _unit_rows(rays_current, "rays_current") @ np.asarray(R, dtype=np.float64)
    if g.shape != c.shape:
        raise ValueError(f"rays_goal and rays_current: expected the same shape, got {g.shape} and {c.shape}")
    if n_samples < 2:
        raise ValueError(f"n_samples: expected >= 2, got {n_samples}")
    P = _slerp_arcs(g, c, n_samples)
    px, _ = camera.project_body(P.reshape(-1, 3))
    px = px.reshape(g.shape[0], n_samples, 2)
    seg = np.linalg.norm(np.diff(px, axis=1), axis=2)
    s_px = seg.sum(axis=1)
    valid = np.all(np.isfinite(px), axis=(1, 2))
    s_px = np.where(valid, s_px, np.nan)
    if toward is not None:
        s_sign = np.sign(arc_lengths(g, c, np.eye(3), toward=toward))
        s_px = np.where(s_sign < 0, -s_px, s_px)
    return s_px, valid


def epipolar_great_circle(epipole: Any, ray: Any, n: int = 181) -> np.ndarray:
    """Points (n, 3) on the great circle through ``epipole`` and ``ray`` (same frame): the epipolar plane
    cut with the unit sphere, starting at the epipole and passing through ``ray`` first.
    If ``ray`` is (anti)parallel to the epipole the plane is undefined: ``ValueError``."""
    e = _unit_rows(epipole, "epipole")[0]
    x = _unit_rows(ray, "ray")[0]
    nrm = np.cross(e, x)
    if np.linalg.norm(nrm) < 1e-12:
        raise ValueError("epipolar_great_circle: the ray is parallel to the epipole (no epipolar plane)")
    nrm /= np.linalg.norm(nrm)
    b = np.cross(nrm, e)
    a = np.linspace(0.0, 2.0 * np.pi, n)
    return np.cos(a)[:, None] * e[None, :] + np.sin(a)[:, None] * b[None, :]


def epipolar_conic_px(camera: Any, epipole: Any, ray: Any, n: int = 361) -> tuple[np.ndarray, np.ndarray]:
    """The epipolar conic in the image (body-frame inputs): pixels (n, 2) of :func:`epipolar_great_circle`
    through ``camera.project_body``, and their validity mask (inside the image and the annulus)."""
    return camera.project_body(epipolar_great_circle(epipole, ray, n))
