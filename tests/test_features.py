"""Features on omni-like images: only inside the valid annulus, rotation-invariant, sub-pixel refinement."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vision.features import (
    FeatureConfig,
    FeatureDetector,
    annulus_mask,
    match_features,
    orientation_consistent,
    refine_matches,
    to_gray,
)

W, H = 640, 480
CX, CY = (W - 1) / 2, (H - 1) / 2
R_MIN, R_MAX = 30.0, 238.0


def textured(seed: int = 0, w: int = W, h: int = H) -> np.ndarray:
    """A grey image of random discs and rectangles (corners and blobs at all scales)."""
    rng = np.random.default_rng(seed)
    img = np.full((h, w), 110, np.uint8)
    for _ in range(700):
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.circle(img, c, int(rng.integers(2, 14)), int(rng.integers(0, 256)), -1)
    for _ in range(250):
        p = rng.integers(0, [w, h])
        q = p + rng.integers(4, 30, 2)
        cv2.rectangle(img, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), int(rng.integers(0, 256)), -1)
    return cv2.GaussianBlur(img, (3, 3), 0.8)


def rotation(deg: float) -> np.ndarray:
    return cv2.getRotationMatrix2D((CX, CY), deg, 1.0)


def apply(M: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ M[:, :2].T + M[:, 2]


@pytest.fixture(scope="module")
def scene():
    img = textured(1)
    mask = annulus_mask(W, H, CX, CY, R_MIN, R_MAX)
    return img, mask


def test_annulus_mask_radii():
    m = annulus_mask(W, H, CX, CY, R_MIN, R_MAX)
    assert m.dtype == np.uint8 and m.shape == (H, W)
    assert m[int(CY), int(CX)] == 0  # nadir masked
    assert m[int(CY), int(CX + 100)] == 255
    assert m[0, 0] == 0  # outside the mirror
    m2 = annulus_mask(W, H, CX, CY, R_MIN, R_MAX, margin=5.0)
    v, u = int(round(CY)), int(round(CX + R_MAX - 2))
    assert m2[v, u] == 0 and m[v, u] == 255


@settings(max_examples=40)
@given(r_min=st.floats(0, 100), width=st.floats(5, 150), u=st.integers(0, W - 1), v=st.integers(0, H - 1))
def test_annulus_mask_is_the_ring(r_min, width, u, v):
    m = annulus_mask(W, H, CX, CY, r_min, r_min + width)
    r = np.hypot(u - CX, v - CY)
    assert (m[v, u] == 255) == (r_min <= r <= r_min + width)


def test_bad_inputs_name_the_problem():
    with pytest.raises(ValueError, match="detector 'surf'"):
        FeatureConfig(detector="surf")
    with pytest.raises(ValueError, match="unknown key"):
        FeatureConfig.from_dict({"detektor": "orb"})
    with pytest.raises(ValueError, match="dtype uint8"):
        to_gray(np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="shape"):
        to_gray(np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(ValueError, match="r_min < r_max"):
        annulus_mask(W, H, CX, CY, 50, 40)
    det = FeatureDetector()
    with pytest.raises(ValueError, match="mask"):
        det.detect(np.zeros((H, W), np.uint8), np.zeros((10, 10), np.uint8))


def test_features_only_inside_the_annulus(scene):
    img, mask = scene
    feats = FeatureDetector().detect(img, mask)
    assert len(feats) > 300
    r = np.hypot(feats.pts[:, 0] - CX, feats.pts[:, 1] - CY)
    assert r.min() >= R_MIN - 0.5 and r.max() <= R_MAX + 0.5
    assert feats.descriptors.shape == (len(feats), 32)


def test_blank_image_gives_no_features():
    feats = FeatureDetector().detect(np.zeros((H, W), np.uint8))
    assert len(feats) == 0
    m = match_features(feats, feats)
    assert len(m) == 0


@pytest.mark.parametrize("detector", ["orb", "akaze", "sift"])
@pytest.mark.parametrize("deg", [37.0, 180.0])
def test_rotation_invariant_matching(scene, detector, deg):
    """The omni image rotates with the heading: most matches must follow the rotation."""
    img, mask = scene
    M = rotation(deg)
    rot = cv2.warpAffine(img, M, (W, H), flags=cv2.INTER_LINEAR)
    det = FeatureDetector(FeatureConfig(detector=detector))
    a, b = det.detect(img, mask), det.detect(rot, mask)
    m = det.match(a, b)
    err = np.linalg.norm(apply(M, a.pts[m.idx_a]) - b.pts[m.idx_b], axis=1)
    # a keypoint found at a coarse pyramid level is located to a fraction of its size
    good = err < np.maximum(2.0, 0.1 * b.sizes[m.idx_b])
    assert good.sum() >= 150, (detector, deg, good.sum())
    assert good.mean() >= 0.9, (detector, deg, good.mean())
    # one current feature per goal feature
    assert len(np.unique(m.idx_b)) == len(m.idx_b)


def test_refinement_reaches_sub_pixel(scene):
    img, mask = scene
    M = rotation(63.0)
    rot = cv2.warpAffine(img, M, (W, H), flags=cv2.INTER_LINEAR)
    det = FeatureDetector()
    a, b = det.detect(img, mask), det.detect(rot, mask)
    m = det.match(a, b)
    truth = apply(M, a.pts[m.idx_a])
    raw = np.linalg.norm(truth - b.pts[m.idx_b], axis=1)
    refined, status = refine_matches(img, a.pts[m.idx_a], rot, b.pts[m.idx_b])
    ok = (status == 1) & (raw < 2.0)
    assert ok.sum() >= 150
    err = np.linalg.norm(truth - refined, axis=1)
    assert np.median(err[ok]) < 0.15 < np.median(raw[ok])
    # the points it did not touch are where they were
    untouched = status == 0
    np.testing.assert_array_equal(refined[untouched], b.pts[m.idx_b][untouched])


def test_refinement_refuses_wrong_matches(scene):
    img, mask = scene
    det = FeatureDetector()
    a = det.detect(img, mask)
    rng = np.random.default_rng(3)
    shifted = a.pts + rng.normal(0, 6.0, a.pts.shape)  # 6 px off: no patch fits within 2 px
    refined, status = refine_matches(img, a.pts, img, shifted, max_shift_px=2.0, max_residual_px=50.0)
    moved = np.linalg.norm(refined - shifted, axis=1)
    assert np.all(moved[status != 1] == 0)
    assert np.all(moved <= 2.0 + 1e-9)


@settings(max_examples=60)
@given(offset=st.floats(-np.pi, np.pi), n_out=st.integers(0, 30), seed=st.integers(0, 2**16))
def test_orientation_consistency_keeps_the_common_rotation(offset, n_out, seed):
    rng = np.random.default_rng(seed)
    n_in = 60
    a = rng.uniform(0, 2 * np.pi, n_in + n_out)
    b = a + offset + rng.normal(0, 0.05, a.size)
    b[n_in:] = rng.uniform(0, 2 * np.pi, n_out)
    keep = orientation_consistent(a, b, np.deg2rad(20))
    assert keep[:n_in].all()
    d = np.angle(np.exp(1j * (b[n_in:] - a[n_in:] - offset)))
    far = np.abs(d) > np.deg2rad(25)
    assert not keep[n_in:][far].any()
