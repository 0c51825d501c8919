"""KLT tracks: follow sub-pixel motion and rotation, keep goal ids, drop lost and out-of-annulus tracks."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vision.features import FeatureDetector, annulus_mask
from vision.tracking import KLTTracker, TrackerConfig

W, H = 640, 480
CX, CY = (W - 1) / 2, (H - 1) / 2


def textured(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.full((H, W), 110, np.uint8)
    for _ in range(700):
        c = (int(rng.integers(0, W)), int(rng.integers(0, H)))
        cv2.circle(img, c, int(rng.integers(2, 14)), int(rng.integers(0, 256)), -1)
    for _ in range(250):
        p = rng.integers(0, [W, H])
        q = p + rng.integers(4, 30, 2)
        cv2.rectangle(img, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), int(rng.integers(0, 256)), -1)
    return cv2.GaussianBlur(img, (3, 3), 0.8)


@pytest.fixture(scope="module")
def base():
    img = textured(5)
    mask = annulus_mask(W, H, CX, CY, 30.0, 238.0)
    feats = FeatureDetector().detect(img, annulus_mask(W, H, CX, CY, 40.0, 200.0))
    return img, mask, feats.pts


def warp(img, M):
    return cv2.warpAffine(img, M, (W, H), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


def test_tracks_follow_a_sequence_of_rotations_and_keep_their_ids(base):
    """10 frames turning 1.5 deg per frame about the image centre (the robot turning in place): the
    features move 50-150 px in all; the tracks stay on them, drifting about 0.1 px per frame (hence the
    pipeline re-anchors its tracks on the goal image every few frames)."""
    img, mask, pts = base
    ids = np.arange(len(pts)) * 7 + 3  # arbitrary goal ids
    trk = KLTTracker(TrackerConfig(), mask)
    trk.seed(img, pts, ids)
    for k in range(1, 11):
        M = cv2.getRotationMatrix2D((CX, CY), 1.5 * k, 1.0)
        p, i = trk.track(warp(img, M))
        if k == 1:
            err1 = np.linalg.norm(p - (pts @ M[:, :2].T + M[:, 2])[(i - 3) // 7], axis=1)
            assert np.median(err1) < 0.2
    truth = pts @ M[:, :2].T + M[:, 2]
    assert len(i) >= 0.9 * len(pts)
    rows = (i - 3) // 7
    err = np.linalg.norm(p - truth[rows], axis=1)
    assert np.median(err) < 1.5 and np.percentile(err, 95) < 3.0
    assert np.all(trk.ages == 10)


def test_sub_pixel_translation(base):
    img, mask, pts = base
    M = np.array([[1.0, 0.0, 2.3], [0.0, 1.0, -1.7]])
    trk = KLTTracker(TrackerConfig(), None)
    trk.seed(img, pts, np.arange(len(pts)))
    p, i = trk.track(warp(img, M))
    err = np.linalg.norm(p - (pts[i] + [2.3, -1.7]), axis=1)
    assert len(i) >= 0.9 * len(pts)
    assert np.median(err) < 0.1


def test_forward_backward_check_drops_tracks_on_changed_content(base):
    img, mask, pts = base
    changed = img.copy()
    left = pts[:, 0] < CX - 20
    changed[:, : int(CX)] = textured(99)[:, : int(CX)]  # the left half now shows something else
    trk = KLTTracker(TrackerConfig(fb_max_px=0.5), mask)
    trk.seed(img, pts, np.arange(len(pts)))
    p, i = trk.track(changed)
    survived = np.zeros(len(pts), bool)
    survived[i] = True
    assert survived[~left].mean() > 0.9
    assert survived[left].mean() < 0.2


def test_tracks_leaving_the_annulus_are_dropped(base):
    img, mask, pts = base
    small = annulus_mask(W, H, CX, CY, 30.0, 120.0)
    inside = np.hypot(pts[:, 0] - CX, pts[:, 1] - CY) < 110
    trk = KLTTracker(TrackerConfig(), small)
    trk.seed(img, pts[inside], np.arange(inside.sum()))
    M = np.array([[1.0, 0.0, 25.0], [0.0, 1.0, 0.0]])  # shift right: some leave the r < 120 disc
    p, _ = trk.track(warp(img, M))
    r = np.hypot(p[:, 0] - CX, p[:, 1] - CY)
    assert r.max() <= 120.5
    assert 0 < len(p) < inside.sum()


def test_keep_replace_reset_and_errors(base):
    img, mask, pts = base
    trk = KLTTracker(TrackerConfig(), mask)
    with pytest.raises(RuntimeError, match="no frame"):
        trk.replace(pts, np.arange(len(pts)))
    p, i = trk.track(img)  # first frame: nothing to track yet
    assert len(p) == 0
    trk.replace(pts[:10], np.arange(10))
    assert len(trk) == 10
    trk.keep(np.arange(10) % 2 == 0)
    np.testing.assert_array_equal(trk.ids, [0, 2, 4, 6, 8])
    with pytest.raises(ValueError, match="mask of 3 for 5"):
        trk.keep(np.ones(3, bool))
    with pytest.raises(ValueError, match="differs from the previous"):
        trk.track(img[:100])
    with pytest.raises(ValueError, match="2 points but 3 ids"):
        trk.seed(img, pts[:2], np.arange(3))
    with pytest.raises(ValueError, match="odd"):
        TrackerConfig(win_size=20)
    trk.reset()
    assert len(trk) == 0
