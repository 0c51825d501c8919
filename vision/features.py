"""Feature detection and goal matching on omnidirectional images.

An omnidirectional image rotates about its centre when the robot turns, so detectors and descriptors
must be rotation-invariant. Features are detected only inside the mirror's valid annulus (a mask), and
matched by descriptor with Lowe's ratio test and a mutual-best check.

The default detector is ORB with Harris scoring: on rotated omni images it is 10-20x faster than AKAZE
or SIFT at a similar number of correct matches (``benchmarks/vision.py`` measures all three). Pixel
coordinates follow OpenCV: the centre of the top-left pixel is (0, 0), u to the right, v down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

#: Detectors known by name. "orb" (binary, Hamming), "akaze" (binary MLDB, Hamming), "sift" (float, L2).
DETECTORS = ("orb", "akaze", "sift")

#: pyramid levels of the patch alignment in :func:`refine_matches`
PATCH_LEVELS = 0


@dataclass(frozen=True)
class FeatureConfig:
    """How features are detected and matched.

    ``max_features`` bounds the number of keypoints per image (ORB and SIFT; AKAZE keeps its strongest
    ``max_features``). ``ratio`` is Lowe's ratio between the best and the second-best descriptor distance;
    ``mutual`` keeps only matches that are each other's best. ``orientation_tolerance_deg`` rejects
    matches whose keypoint-orientation change differs from the dominant change by more than this (the
    image rotates as a whole with the heading; ``None`` disables the check).
    """

    detector: str = "orb"
    max_features: int = 1000
    fast_threshold: int = 12  #: ORB FAST threshold (grey levels)
    scale_factor: float = 1.2  #: ORB pyramid ratio
    n_levels: int = 8  #: ORB pyramid levels
    edge_threshold: int = 19  #: ORB border (px) without features
    patch_size: int = 19  #: ORB descriptor patch (px)
    ratio: float = 0.85
    mutual: bool = True
    orientation_tolerance_deg: float | None = 40.0

    def __post_init__(self) -> None:
        if self.detector not in DETECTORS:
            raise ValueError(f"feature detector {self.detector!r}: expected one of {', '.join(DETECTORS)}")
        if self.max_features < 8:
            raise ValueError(f"max_features = {self.max_features}: expected at least 8")
        if not 0.0 < self.ratio <= 1.0:
            raise ValueError(f"ratio = {self.ratio}: expected 0 < ratio <= 1")

    @classmethod
    def from_dict(cls, d: dict | None) -> FeatureConfig:
        """From a configuration mapping; unknown keys are an error naming them."""
        d = dict(d or {})
        known = set(cls.__dataclass_fields__)
        bad = sorted(set(d) - known)
        if bad:
            raise ValueError(f"features: unknown key(s) {', '.join(bad)}; known: {', '.join(sorted(known))}")
        return cls(**d)


@dataclass
class Features:
    """Keypoints of one image: ``pts`` (N, 2) float64 pixels, ``angles`` (N,) rad (keypoint orientation,
    image frame), ``sizes`` (N,) px, ``responses`` (N,), ``descriptors`` (N, D) uint8 or float32."""

    pts: np.ndarray
    angles: np.ndarray
    sizes: np.ndarray
    responses: np.ndarray
    descriptors: np.ndarray
    detector: str = "orb"

    def __len__(self) -> int:
        return int(self.pts.shape[0])

    def subset(self, idx: np.ndarray) -> Features:
        return Features(self.pts[idx], self.angles[idx], self.sizes[idx], self.responses[idx],
                        self.descriptors[idx], self.detector)


@dataclass
class Matches:
    """Descriptor matches: ``idx_a`` into the first feature set, ``idx_b`` into the second, ``distance``."""

    idx_a: np.ndarray
    idx_b: np.ndarray
    distance: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __len__(self) -> int:
        return int(self.idx_a.shape[0])


def to_gray(image: np.ndarray) -> np.ndarray:
    """A uint8 single-channel image from a uint8 grey, BGR or BGRA image (raises on anything else)."""
    if not isinstance(image, np.ndarray):
        raise TypeError(f"image: expected a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"image: expected dtype uint8, got {image.dtype}")
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 1:
        return image[:, :, 0]
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    raise ValueError(f"image: expected shape (H, W), (H, W, 1), (H, W, 3) or (H, W, 4), got {image.shape}")


def annulus_mask(width: int, height: int, cx: float, cy: float, r_min: float, r_max: float,
                 margin: float = 0.0) -> np.ndarray:
    """A uint8 mask (255 inside) of the pixels with ``r_min + margin <= |p - c| <= r_max - margin`` (px)."""
    if width <= 0 or height <= 0:
        raise ValueError(f"annulus mask: image size {width}x{height} must be positive")
    if not 0.0 <= r_min < r_max:
        raise ValueError(f"annulus mask: expected 0 <= r_min < r_max, got r_min={r_min}, r_max={r_max}")
    u = np.arange(width, dtype=np.float64)[None, :] - cx
    v = np.arange(height, dtype=np.float64)[:, None] - cy
    r = np.hypot(u, v)
    inside = (r >= r_min + margin) & (r <= r_max - margin)
    return (inside.astype(np.uint8)) * 255


def camera_mask(camera, margin: float = 0.0) -> np.ndarray:
    """The valid-annulus mask of a camera (an object with ``width``, ``height``, ``cx``, ``cy`` and
    ``r_min``, ``r_max``, or a ``valid_annulus`` pair/mapping), shrunk by ``margin`` px."""
    width, height = int(camera.width), int(camera.height)
    cx, cy = float(camera.cx), float(camera.cy)
    r_min, r_max = annulus_radii(camera)
    return annulus_mask(width, height, cx, cy, r_min, r_max, margin)


def annulus_radii(camera) -> tuple[float, float]:
    """(r_min, r_max) px of a camera's valid annulus, from whichever attribute it has."""
    for a, b in (("r_min", "r_max"), ("annulus_r_min", "annulus_r_max")):
        if hasattr(camera, a) and hasattr(camera, b):
            return float(getattr(camera, a)), float(getattr(camera, b))
    ann = getattr(camera, "valid_annulus", None)
    if isinstance(ann, dict):
        return float(ann["r_min"]), float(ann["r_max"])
    if ann is not None:
        if hasattr(ann, "r_min"):
            return float(ann.r_min), float(ann.r_max)
        a, b = ann
        return float(a), float(b)
    raise AttributeError(f"{type(camera).__name__}: no valid annulus (r_min, r_max) found")


class FeatureDetector:
    """Detects and describes features with the configured OpenCV detector, inside a mask only."""

    def __init__(self, config: FeatureConfig | None = None):
        self.config = config or FeatureConfig()
        c = self.config
        if c.detector == "orb":
            self._det = cv2.ORB_create(
                nfeatures=c.max_features, scaleFactor=c.scale_factor, nlevels=c.n_levels,
                edgeThreshold=c.edge_threshold, patchSize=c.patch_size, fastThreshold=c.fast_threshold,
                scoreType=cv2.ORB_HARRIS_SCORE,
            )
            self.norm = cv2.NORM_HAMMING
        elif c.detector == "akaze":
            create = getattr(cv2, "AKAZE_create", None) or cv2.xfeatures2d.AKAZE_create
            self._det = create(threshold=0.0008)
            self.norm = cv2.NORM_HAMMING
        else:
            self._det = cv2.SIFT_create(nfeatures=c.max_features)
            self.norm = cv2.NORM_L2
        self._matcher = cv2.BFMatcher(self.norm)

    def detect(self, image: np.ndarray, mask: np.ndarray | None = None) -> Features:
        """Keypoints and descriptors of ``image`` (grey or BGR uint8) where ``mask`` is non-zero."""
        gray = to_gray(image)
        if mask is not None and mask.shape != gray.shape:
            raise ValueError(f"feature mask: shape {mask.shape} differs from the image's {gray.shape}")
        kps, desc = self._det.detectAndCompute(gray, mask)
        if desc is None or len(kps) == 0:
            dim = 32 if self.norm == cv2.NORM_HAMMING else 128
            dtype = np.uint8 if self.norm == cv2.NORM_HAMMING else np.float32
            return Features(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0),
                            np.zeros((0, dim), dtype), self.config.detector)
        if self.config.detector == "akaze" and len(kps) > self.config.max_features:
            order = np.argsort([-k.response for k in kps])[: self.config.max_features]
            kps = [kps[i] for i in order]
            desc = desc[order]
        pts = np.array([k.pt for k in kps], dtype=np.float64)
        angles = np.deg2rad(np.array([k.angle for k in kps], dtype=np.float64))
        sizes = np.array([k.size for k in kps], dtype=np.float64)
        resp = np.array([k.response for k in kps], dtype=np.float64)
        return Features(pts, angles, sizes, resp, desc, self.config.detector)

    def match(self, a: Features, b: Features) -> Matches:
        """Matches from ``a`` to ``b``: ratio test, optional mutual check and orientation consistency."""
        return match_features(a, b, self.config, self._matcher)


def match_features(a: Features, b: Features, config: FeatureConfig | None = None, matcher=None) -> Matches:
    """Descriptor matches between two feature sets (see :class:`FeatureConfig` for the filters)."""
    config = config or FeatureConfig()
    empty = Matches(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    if len(a) < 2 or len(b) < 2:
        return empty
    if matcher is None:
        norm = cv2.NORM_HAMMING if a.descriptors.dtype == np.uint8 else cv2.NORM_L2
        matcher = cv2.BFMatcher(norm)
    knn = matcher.knnMatch(a.descriptors, b.descriptors, k=2)
    ia, ib, dist = [], [], []
    for m in knn:
        if len(m) < 2:
            continue
        best, second = m[0], m[1]
        if best.distance < config.ratio * second.distance:
            ia.append(best.queryIdx)
            ib.append(best.trainIdx)
            dist.append(best.distance)
    if not ia:
        return empty
    ia = np.asarray(ia, np.int64)
    ib = np.asarray(ib, np.int64)
    dist = np.asarray(dist, np.float64)
    if config.mutual:
        back = matcher.match(b.descriptors[ib], a.descriptors)
        back_idx = np.array([m.trainIdx for m in back], np.int64)
        keep = back_idx == ia
        ia, ib, dist = ia[keep], ib[keep], dist[keep]
    # one goal feature per current feature (the mutual check already implies it; the ratio test alone not)
    if ib.size:
        order = np.argsort(dist, kind="stable")
        _, first = np.unique(ib[order], return_index=True)
        keep = np.sort(order[first])
        ia, ib, dist = ia[keep], ib[keep], dist[keep]
    if config.orientation_tolerance_deg is not None and ia.size >= 4:
        tol = np.deg2rad(config.orientation_tolerance_deg)
        keep = orientation_consistent(a.angles[ia], b.angles[ib], tol)
        ia, ib, dist = ia[keep], ib[keep], dist[keep]
    return Matches(ia, ib, dist)


def refine_matches(goal_gray: np.ndarray, goal_pts: np.ndarray, cur_gray: np.ndarray, cur_pts: np.ndarray,
                   win_size: int = 15, max_shift_px: float = 2.0, max_residual_px: float = math.inf,
                   max_patch_error: float = math.inf,
                   max_patch_error_ratio: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel refinement of matched points: the current points that best match the goal points' patches.

    Detector keypoints sit on a pyramid grid (ORB: ±0.5 px at level 0, more at coarser levels), and KLT
    tracks drift by about 0.1 px per frame; either error would stay with a track. Around each goal point the
    goal image is resampled through the similarity that best maps the goal points onto the current points
    (on an omni image mostly the rotation about the centre that the heading change causes), and
    Lucas-Kanade aligns the current patch with it (small patches only: the cost does not grow with the
    image size). Only matches the similarity explains to within ``max_residual_px`` are tried; an alignment
    whose mean absolute grey-level difference stays above ``max_patch_error`` or above
    ``max_patch_error_ratio`` times the median (the patch looks different from the goal's: viewpoint,
    occlusion) is not applied. Returns (points (N, 2) px, status (N,) int8): 1 refined, 0 left as given,
    -1 alignment failed or moved further than ``max_shift_px`` (left as given; such matches are mostly
    wrong).
    """
    goal_pts = np.asarray(goal_pts, np.float64).reshape(-1, 2)
    cur_pts = np.asarray(cur_pts, np.float64).reshape(-1, 2)
    n = goal_pts.shape[0]
    status = np.zeros(n, np.int8)
    if n < 3:
        return cur_pts.copy(), status
    M, _ = cv2.estimateAffinePartial2D(goal_pts.astype(np.float32), cur_pts.astype(np.float32),
                                       method=cv2.RANSAC, ransacReprojThreshold=max_residual_px,
                                       maxIters=500, confidence=0.99, refineIters=5)
    if M is None:
        return cur_pts.copy(), status
    pred = goal_pts @ M[:, :2].T + M[:, 2]
    near = np.linalg.norm(pred - cur_pts, axis=1) <= max_residual_px
    if not near.any():
        return cur_pts.copy(), status
    idx = np.flatnonzero(near)
    shift, ok, err = _patch_flow(goal_gray, goal_pts[idx], M[:, :2], cur_gray, cur_pts[idx], win_size,
                                 max_shift_px)
    # a patch that still differs much after alignment looks different from the goal's (viewpoint, occlusion):
    # its alignment is not trusted, the point stays where it was
    similar = err <= max_patch_error
    if ok.any() and max_patch_error_ratio > 0:  # 0: no relative bound
        similar &= err <= max_patch_error_ratio * float(np.median(err[ok]))
    out = cur_pts.copy()
    use = ok & similar
    out[idx[use]] += shift[use]
    status[idx[use]] = 1
    status[idx[~ok]] = -1
    return out, status


def _patch_flow(goal_gray: np.ndarray, goal_pts: np.ndarray, A: np.ndarray, cur_gray: np.ndarray,
                cur_pts: np.ndarray, win_size: int, max_shift_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Lucas-Kanade between small patches only: around each goal point, the goal image resampled through
    the 2x2 linear map ``A`` (goal → current), and around each current point the current image; the
    patches are stacked into two strips so that one optical-flow call aligns them all. Cost grows with the
    number of points, not with the image size. Returns (shift (N, 2) px to add to the current points, ok).
    """
    n = goal_pts.shape[0]
    margin = int(math.ceil(max_shift_px)) + 3
    half = (win_size // 2) * (2**PATCH_LEVELS) + margin
    size = 2 * half + 1
    d = np.arange(-half, half + 1, dtype=np.float64)
    du, dv = np.meshgrid(d, d)  # (size, size): tile offsets, u to the right, v down
    offs = np.stack([du.ravel(), dv.ravel()], axis=1)  # (size*size, 2)
    Ainv = np.linalg.inv(A)
    g_off = offs @ Ainv.T  # where each offset of the current frame falls in the goal image
    gx = goal_pts[:, None, 0] + g_off[None, :, 0]
    gy = goal_pts[:, None, 1] + g_off[None, :, 1]
    cx = cur_pts[:, None, 0] + offs[None, :, 0]
    cy = cur_pts[:, None, 1] + offs[None, :, 1]
    shape = (n * size, size)
    g_strip = cv2.remap(goal_gray, gx.reshape(shape).astype(np.float32), gy.reshape(shape).astype(np.float32),
                        cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    c_strip = cv2.remap(cur_gray, cx.reshape(shape).astype(np.float32), cy.reshape(shape).astype(np.float32),
                        cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    centres = np.stack([np.full(n, float(half)), half + size * np.arange(n, dtype=np.float64)], axis=1)
    p0 = centres.astype(np.float32).reshape(-1, 1, 2)
    p1, st, err = cv2.calcOpticalFlowPyrLK(
        g_strip, c_strip, p0, p0.copy(), winSize=(win_size, win_size), maxLevel=PATCH_LEVELS,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.005),
        flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
    )
    shift = p1.reshape(-1, 2).astype(np.float64) - centres
    ok = st.reshape(-1).astype(bool) & np.isfinite(shift).all(axis=1)
    ok &= np.linalg.norm(shift, axis=1) <= max_shift_px
    return np.where(ok[:, None], shift, 0.0), ok, err.reshape(-1).astype(np.float64)


def orientation_consistent(angles_a: np.ndarray, angles_b: np.ndarray, tolerance_rad: float) -> np.ndarray:
    """Boolean mask of the pairs whose orientation change is within ``tolerance_rad`` of the dominant one.

    The dominant change is the circular mode of ``angles_b - angles_a`` (a 36-bin histogram, refined by
    the circular mean of its neighbourhood).
    """
    d = np.angle(np.exp(1j * (np.asarray(angles_b) - np.asarray(angles_a))))
    hist, edges = np.histogram(d, bins=36, range=(-np.pi, np.pi))
    smooth = hist + np.roll(hist, 1) + np.roll(hist, -1)
    k = int(np.argmax(smooth))
    mode = 0.5 * (edges[k] + edges[k + 1])
    near = np.abs(np.angle(np.exp(1j * (d - mode)))) < tolerance_rad
    if near.any():
        mode = float(np.angle(np.mean(np.exp(1j * d[near]))))
    return np.abs(np.angle(np.exp(1j * (d - mode)))) <= tolerance_rad
