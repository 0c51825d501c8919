"""Pure helpers of the pipeline's quality flag: rotation from rays, parallax, epipole uncertainty."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from vision.pipeline import heading_of, parallax_angles, planar_epipole_std, rotation_only_heading, rz


def rays(n: int, rng) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    v[:, 2] = rng.uniform(-0.9, 0.4, n) * np.linalg.norm(v[:, :2], axis=1)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@settings(max_examples=60)
@given(phi=st.floats(-math.pi + 1e-3, math.pi - 1e-3), seed=st.integers(0, 2**16), frac=st.floats(0, 0.3))
def test_rotation_only_heading_recovers_the_rotation_despite_outliers(phi, seed, frac):
    rng = np.random.default_rng(seed)
    x1 = rays(200, rng)
    x2 = x1 @ rz(phi).T + rng.normal(0, 1e-3, x1.shape)
    n_out = int(frac * 200)
    x2[:n_out] = rays(n_out, rng)
    est = rotation_only_heading(x1, x2)
    assert abs(math.atan2(math.sin(est - phi), math.cos(est - phi))) < math.radians(0.2)
    assert abs(heading_of(rz(phi)) - phi) < 1e-9


@settings(max_examples=40)
@given(phi=st.floats(-3.0, 3.0), seed=st.integers(0, 2**16))
def test_parallax_is_zero_for_a_pure_rotation_and_grows_with_translation(phi, seed):
    rng = np.random.default_rng(seed)
    P = rng.uniform(-4, 4, (100, 3))
    P[:, 2] = rng.uniform(-0.5, 2.5, 100)
    x1 = P / np.linalg.norm(P, axis=1, keepdims=True)
    R = rz(phi)
    med = []
    for b in (0.0, 0.1, 0.5):
        X2 = P @ R.T + np.array([b, 0.0, 0.0])
        x2 = X2 / np.linalg.norm(X2, axis=1, keepdims=True)
        med.append(float(np.median(parallax_angles(x1, x2, R))))
    assert med[0] < 1e-9 < med[1] < med[2]


def test_epipole_uncertainty_falls_with_baseline_and_features():
    rng = np.random.default_rng(4)
    P = rng.uniform(-5, 5, (300, 3))
    P[:, 2] = rng.uniform(-0.5, 2.5, 300)
    x1 = P / np.linalg.norm(P, axis=1, keepdims=True)
    R = rz(0.4)
    std = {}
    for b in (0.05, 0.5, 2.0):
        t = np.array([0.6, 0.8, 0.0]) * b
        X2 = P @ R.T + t
        x2 = X2 / np.linalg.norm(X2, axis=1, keepdims=True) + rng.normal(0, 1e-3, X2.shape)
        x2 /= np.linalg.norm(x2, axis=1, keepdims=True)
        std[b] = planar_epipole_std(x1, x2, R, t / b)
    assert std[0.05] > std[0.5] > std[2.0] > 0
    assert math.isinf(planar_epipole_std(x1[:3], x1[:3], R, np.array([1.0, 0, 0])))
