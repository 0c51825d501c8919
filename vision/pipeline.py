"""From omnidirectional frames to servo measurements: track, match to the goal, estimate, flag.

Per frame (:meth:`VisionPipeline.process`):

1. **track**: the previous frame's features are moved into this frame by pyramidal KLT; each track keeps
   the index of its goal feature, so the correspondence with the goal survives without matching again;
2. **match** (only when the tracks thin out, and on the first frame): features are detected in the
   valid annulus and matched to the goal's features by descriptor; the matches seed new tracks. On
   every frame the tracks are re-aligned on their goal patches (sub-pixel, see
   :func:`vision.features.refine_matches`), so neither detector quantisation nor KLT drift builds up.
   When enough tracks are left to measure this frame (``deferred_match``), the matching is *deferred*:
   it runs on this frame's image after this frame's measurement is out, and its matches join the tracks
   at the next frame, moved into it by KLT like every other track. A process calls
   :meth:`VisionPipeline.start_background` once it has published the measurement: the matching then
   runs on a worker thread while the process waits for the next frame (``match_in_background``);
   without that call the next :meth:`~VisionPipeline.process` does it first. A re-match then costs no
   frame its latency (it took about 3x a tracked frame's time). The numbers do not depend on the
   thread's timing: the matches of frame k always join at frame k + 1;
3. **estimate**: the tracked pixels are lifted to unit rays in the robot BODY frame and the relative pose
   goal → current (``x2 = R x1 + t``, view 1 = goal, view 2 = current) is estimated robustly; the
   epipoles give y1, y2; the features' arc lengths on their epipolar great circles give s;
4. **flag**: the quality says how far the numbers can be trusted: ``good``; ``short_baseline`` (near the
   goal: the epipoles are unreliable, y1/y2 are reported but must not be used for step 1; s and the
   heading change still are, both then computed with the rotation fitted to the rays alone);
   ``too_few_features`` (an estimate from fewer inliers than configured, or from features that do not
   determine it); ``lost`` (no estimate: y1, y2, e_goal, e_current, s are NaN).

s is signed: positive when the current position is ahead of the goal along the goal's forward axis.

Outlier tracks of a ``good`` estimate are dropped, so the tracks left are the goal's inliers.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from vision.features import FeatureConfig, FeatureDetector, Features, refine_matches, to_gray
from vision.tracking import KLTTracker, TrackerConfig

QUALITIES = ("good", "short_baseline", "too_few_features", "lost")


@dataclass(frozen=True)
class PipelineConfig:
    """Settings of the vision pipeline (counts are features; angles in degrees; px in pixels)."""

    features: FeatureConfig = field(default_factory=FeatureConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    method: str = "planar"  #: relative-pose estimator: "planar" (flat floor) or "general"
    inlier_threshold_px: float = 0.75  #: inlier bound of the estimator (Sampson, on the sphere) = this / fx
    min_tracks: int = 60  #: re-detect and re-match when fewer tracks survive
    redetect_fraction: float = 0.6  #: ... or fewer than this fraction of the tracks seeded last time
    max_track_age: int = 0  #: re-detect at least every this many frames (0: never on age alone)
    min_correspondences: int = 8  #: fewer tracked goal correspondences: "lost"
    min_inliers: int = 20  #: fewer inliers: "too_few_features"
    min_parallax_deg: float = 1.0  #: median de-rotated parallax below this: "short_baseline"
    max_epipole_std_deg: float = 1.5  #: estimated epipole azimuth std above this: "short_baseline"
    mask_margin_px: float = 4.0  #: features kept this far inside the valid annulus
    refine: bool = True  #: sub-pixel refinement of new matches against the (rotated) goal image
    refine_win_px: int = 15  #: its Lucas-Kanade window (px)
    refine_max_shift_px: float = 3.0  #: a refinement moving a point further than this is refused
    refine_max_residual_px: float = 15.0  #: refine only matches the image similarity explains this well (px)
    refine_max_patch_error: float = math.inf  #: ... and whose aligned patches differ less (mean grey levels)
    refine_max_patch_error_ratio: float = 0.0  #: ... and less than this times the median difference (0: off)
    drop_unrefined: bool = True  #: drop the new matches whose refinement failed (mostly outliers)
    reanchor_every: int = 1  #: refine the tracks against the goal image every this many frames (0: never)
    deferred_match: bool = True  #: re-match after the measurement, joining at the next frame (see above)
    match_in_background: bool = True  #: ... on a worker thread, see start_background (same numbers)
    seed: int = 0  #: random seed of the robust estimator (reproducible runs)

    def __post_init__(self) -> None:
        if self.method not in ("planar", "general"):
            raise ValueError(f"pipeline method {self.method!r}: expected 'planar' or 'general'")
        if self.min_correspondences < 3:
            raise ValueError(f"min_correspondences = {self.min_correspondences}: expected at least 3")
        if not self.inlier_threshold_px > 0:
            raise ValueError(f"inlier_threshold_px = {self.inlier_threshold_px}: expected > 0")

    @classmethod
    def from_dict(cls, d: dict | None) -> PipelineConfig:
        """From a mapping (e.g. a YAML section): nested ``features`` and ``tracker``; unknown keys raise."""
        d = dict(d or {})
        feats = FeatureConfig.from_dict(d.pop("features", None))
        trk = TrackerConfig.from_dict(d.pop("tracker", None))
        bad = sorted(set(d) - set(cls.__dataclass_fields__))
        if bad:
            raise ValueError(f"vision pipeline: unknown key(s) {', '.join(bad)}; known: "
                             f"{', '.join(sorted(cls.__dataclass_fields__))}")
        return cls(features=feats, tracker=trk, **d)


@dataclass
class VisionMeasurement:
    """One frame's measurement (field names fixed by the design; angles in rad, frames in the docstring).

    ``e_goal``: unit 3-vector in the goal BODY frame pointing from the goal to the current position;
    ``e_current``: unit 3-vector in the current BODY frame pointing from the current position to the goal;
    ``y1``, ``y2``: the servo outputs (rad); ``s``: robust (Huber) mean of the features' arc lengths on
    their epipolar great circles (rad on the unit sphere), ``s_px`` the same in pixels along the goal image's
    epipolar conics; both SIGNED: positive when the current position is displaced from the goal along the
    goal's forward axis (+x of the goal body frame), negative behind it (the sign needs only the rotation,
    not the sign of t); ``R``, ``t``: relative
    pose goal → current (``x2 = R x1 + t``, |t| = 1, body frames); ``heading_change_rad``: the robot's
    rotation about the vertical (mirror) axis from goal to current, counter-clockwise positive (θ − π/2
    in the world frame; R itself is Rz(π/2 − θ), since it maps goal-frame rays into the current frame);
    ``timings_s``: seconds per stage ("track", "match", "estimate", "total");
    ``goal_px``/``current_px``/``s_i``: the inlier correspondences used, for logs and pictures.
    """

    stamp_ns: int
    y1: float
    y2: float
    e_goal: np.ndarray
    e_current: np.ndarray
    s: float
    s_px: float
    inliers: int
    quality: str
    latency_s: float
    R: np.ndarray
    t: np.ndarray
    heading_change_rad: float
    timings_s: dict[str, float]
    n_tracks: int = 0
    redetected: bool = False
    parallax_deg: float = float("nan")
    epipole_std_deg: float = float("nan")
    goal_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    current_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    s_i: np.ndarray = field(default_factory=lambda: np.zeros(0))
    s_i_px: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def valid(self) -> bool:
        """True when step 1 may use y1, y2 (quality "good")."""
        return self.quality == "good"

    def to_dict(self, matches: bool = False) -> dict:
        """A JSON-ready mapping (NaN becomes None); with ``matches`` the per-feature arrays too."""

        def num(x):
            x = float(x)
            return None if not math.isfinite(x) else x

        def vec(a):
            return [num(v) for v in np.asarray(a, np.float64).reshape(-1)]

        d = {
            "stamp_ns": int(self.stamp_ns), "y1": num(self.y1), "y2": num(self.y2),
            "e_goal": vec(self.e_goal), "e_current": vec(self.e_current),
            "s": num(self.s), "s_mean": num(self.s), "s_px": num(self.s_px), "inliers": int(self.inliers),
            "quality": self.quality, "latency_s": num(self.latency_s),
            "R": [vec(r) for r in np.asarray(self.R, np.float64).reshape(3, 3)], "t": vec(self.t),
            "heading_change_rad": num(self.heading_change_rad),
            "timings_s": {k: num(v) for k, v in self.timings_s.items()},
            "n_tracks": int(self.n_tracks), "redetected": bool(self.redetected),
            "parallax_deg": num(self.parallax_deg), "epipole_std_deg": num(self.epipole_std_deg),
        }
        if matches:
            d["goal_px"] = [vec(p) for p in self.goal_px]
            d["current_px"] = [vec(p) for p in self.current_px]
            d["s_i"] = vec(self.s_i)
            d["s_i_px"] = vec(self.s_i_px)
        return d


# ----------------------------------------------------------------------------------------------------
# camera helpers (the camera model lives in vision.camera; these only adapt its outputs)


def valid_mask(camera, margin_px: float = 0.0) -> np.ndarray:
    """uint8 mask (255 = usable) of the pixels inside the camera's valid annulus, eroded by ``margin_px``."""
    w, h = int(camera.width), int(camera.height)
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pix = np.stack([uu.ravel(), vv.ravel()], axis=1)
    inside = np.asarray(camera.in_annulus(pix), bool).reshape(h, w)
    mask = inside.astype(np.uint8) * 255
    m = int(math.ceil(margin_px))
    if m > 0:
        mask = cv2.erode(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * m + 1, 2 * m + 1)))
    return mask


def lift_body(camera, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit rays (N, 3) in the robot BODY frame and a validity mask (N,) for pixels (N, 2)."""
    pixels = np.ascontiguousarray(pixels, np.float64).reshape(-1, 2)
    if pixels.shape[0] == 0:
        return np.zeros((0, 3)), np.zeros(0, bool)
    out = camera.lift_body(pixels)
    if isinstance(out, tuple):
        rays, valid = out
    else:
        rays, valid = out, np.isfinite(out).all(axis=1)
    rays = np.asarray(rays, np.float64).reshape(-1, 3)
    valid = np.asarray(valid, bool).reshape(-1) & np.isfinite(rays).all(axis=1)
    n = np.linalg.norm(rays, axis=1, keepdims=True)
    rays = np.where(n > 0, rays / np.where(n > 0, n, 1.0), rays)
    return rays, valid


# ----------------------------------------------------------------------------------------------------
# pure geometry helpers used for the quality flag (rays are unit 3-vectors, body frames)


def rz(phi: float) -> np.ndarray:
    """Rotation by ``phi`` rad about z."""
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def heading_of(R: np.ndarray) -> float:
    """The rotation angle about z (rad) of a rotation matrix (its planar part)."""
    return float(math.atan2(R[1, 0] - R[0, 1], R[0, 0] + R[1, 1]))


def rotation_only_heading(rays1: np.ndarray, rays2: np.ndarray, iterations: int = 3) -> float:
    """The z rotation φ (rad) that best maps rays1 onto rays2 (``x2 ≈ Rz(φ) x1``), ignoring translation.

    Closed-form planar Procrustes on the horizontal components, re-solved on the pairs whose residual is
    below 2.5 times the median (robust to a minority of outliers). Exact at zero baseline; near the goal
    it is a better rotation than the one from a noisy essential matrix.
    """
    a = np.asarray(rays1, np.float64)[:, :2]
    b = np.asarray(rays2, np.float64)[:, :2]
    if a.shape[0] == 0:
        return float("nan")
    keep = np.ones(a.shape[0], bool)
    phi = 0.0
    for _ in range(iterations):
        ca = a[keep, 0] + 1j * a[keep, 1]
        cb = b[keep, 0] + 1j * b[keep, 1]
        phi = float(np.angle(np.sum(cb * np.conj(ca))))
        rot = np.exp(1j * phi) * (a[:, 0] + 1j * a[:, 1])
        res = np.abs(rot - (b[:, 0] + 1j * b[:, 1]))
        med = float(np.median(res))
        keep = res <= max(2.5 * med, 1e-9)
        if keep.sum() < 3:
            break
    return phi


def parallax_angles(rays1: np.ndarray, rays2: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Angles (rad) between ``R x1`` and ``x2``: what translation alone moved each feature on the sphere."""
    r1 = np.asarray(rays1, np.float64) @ np.asarray(R, np.float64).T
    c = np.clip(np.sum(r1 * rays2, axis=1), -1.0, 1.0)
    cr = np.linalg.norm(np.cross(r1, rays2), axis=1)
    return np.arctan2(cr, c)


def planar_epipole_std(rays1: np.ndarray, rays2: np.ndarray, R: np.ndarray, t: np.ndarray) -> float:
    """Estimated standard deviation (rad) of the azimuth of t under planar motion, from the inliers.

    Residuals r_i = x2ᵀ (t × R x1) / |t × R x1| (sine of the distance of x2 from its epipolar plane);
    σ² from their median absolute deviation; the covariance of (azimuth of t, rotation angle) is
    σ² (JᵀJ)⁻¹ with J by central differences. Large when the baseline is short or the features few.
    """
    rays1 = np.asarray(rays1, np.float64)
    rays2 = np.asarray(rays2, np.float64)
    if rays1.shape[0] < 4:
        return float("inf")
    a0 = math.atan2(float(t[1]), float(t[0]))
    p0 = heading_of(R)

    def res(a: float, p: float) -> np.ndarray:
        tt = np.array([math.cos(a), math.sin(a), 0.0])
        n = np.cross(tt[None, :], rays1 @ rz(p).T)
        nn = np.linalg.norm(n, axis=1)
        nn = np.where(nn > 1e-12, nn, 1e-12)
        return np.sum(rays2 * n, axis=1) / nn

    r = res(a0, p0)
    sigma = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    sigma = max(sigma, 1e-6)
    h = 1e-5
    ja = (res(a0 + h, p0) - res(a0 - h, p0)) / (2 * h)
    jp = (res(a0, p0 + h) - res(a0, p0 - h)) / (2 * h)
    J = np.stack([ja, jp], axis=1)
    JtJ = J.T @ J
    try:
        cov = np.linalg.inv(JtJ) * sigma**2
    except np.linalg.LinAlgError:
        return float("inf")
    v = float(cov[0, 0])
    return math.sqrt(v) if v > 0 and math.isfinite(v) else float("inf")


# ----------------------------------------------------------------------------------------------------


@dataclass
class GoalImage:
    """The goal image with its features detected once (inside the valid annulus) and lifted to rays.

    ``features``: the goal features that lift to valid rays; ``rays``: (N, 3) unit rays in the goal BODY
    frame, one per feature.
    """

    image: np.ndarray
    camera: object
    features: Features
    rays: np.ndarray
    mask: np.ndarray
    gray: np.ndarray

    @classmethod
    def from_image(cls, image: np.ndarray, camera, config: PipelineConfig | FeatureConfig | None = None,
                   detector: FeatureDetector | None = None) -> GoalImage:
        """Detect the goal features of ``image`` (uint8 grey/BGR, the camera's size) once."""
        pcfg = config if isinstance(config, PipelineConfig) else PipelineConfig(
            features=config if isinstance(config, FeatureConfig) else FeatureConfig())
        gray = to_gray(image)
        if not int(camera.width) or not int(camera.height):  # calibration files may omit the size
            import dataclasses

            camera = dataclasses.replace(camera, width=gray.shape[1], height=gray.shape[0])
        _check_size(gray, camera, "goal image")
        mask = valid_mask(camera, pcfg.mask_margin_px)
        det = detector or FeatureDetector(pcfg.features)
        feats = det.detect(gray, mask)
        rays, valid = lift_body(camera, feats.pts)
        idx = np.flatnonzero(valid)
        return cls(image=image, camera=camera, features=feats.subset(idx), rays=rays[idx], mask=mask,
                   gray=gray)

    def __len__(self) -> int:
        return len(self.features)


def _check_size(gray: np.ndarray, camera, what: str) -> None:
    h, w = gray.shape[:2]
    if (w, h) != (int(camera.width), int(camera.height)):
        raise ValueError(f"{what}: size {w}x{h} differs from the calibration's {int(camera.width)}x"
                         f"{int(camera.height)}")


class VisionPipeline:
    """Turns frames into :class:`VisionMeasurement` s against one goal image (see the module docstring)."""

    def __init__(self, camera, goal: GoalImage, config: PipelineConfig | None = None):
        if not int(camera.width) or not int(camera.height):
            camera = goal.camera  # the goal filled in the image size
        self.camera = camera
        self.goal = goal
        self.config = config or PipelineConfig()
        self.detector = FeatureDetector(self.config.features)
        self.mask = goal.mask if goal.mask is not None else valid_mask(camera, self.config.mask_margin_px)
        self.tracker = KLTTracker(self.config.tracker, self.mask)
        self._rng = np.random.default_rng(self.config.seed)
        self._n_seeded = 0
        self._frames_since_seed = 0
        self.frames = 0
        self.redetections = 0
        self._pending: Future | None = None  #: a deferred re-match of the previous frame, started
        self._deferred: np.ndarray | None = None  #: the frame of a deferred re-match not started yet
        self._executor: ThreadPoolExecutor | None = None
        #: the clock of the stage timings (wall clock; a benchmark may set ``time.thread_time`` for CPU time)
        self.clock = time.perf_counter

    def reset(self) -> None:
        """Forget the tracks: the next frame is matched to the goal afresh."""
        self._drop_pending()
        self.tracker.reset()
        self._n_seeded = 0
        self._frames_since_seed = 0

    def close(self) -> None:
        """Stop the worker thread of the deferred re-match (a later frame starts it again)."""
        self._drop_pending()
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None

    def __enter__(self) -> VisionPipeline:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _drop_pending(self) -> None:
        self._deferred = None
        if self._pending is not None:
            self._pending.cancel()
            try:
                self._pending.result()
            except Exception:  # noqa: BLE001 - a result being thrown away
                pass
            self._pending = None

    def _match_goal(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Goal matches in ``gray``: (goal feature indices (M,), their pixels (M, 2)), refined.

        Reads only the goal, the detector and the configuration, so it may run on a worker thread while
        the tracker moves on.
        """
        c = self.config
        feats = self.detector.detect(gray, self.mask)
        m = self.detector.match(self.goal.features, feats)
        new_ids = m.idx_a
        new_pts = feats.pts[m.idx_b]
        if c.refine and new_ids.size >= 3:
            new_pts, status = refine_matches(
                self.goal.gray, self.goal.features.pts[new_ids], gray, new_pts, c.refine_win_px,
                c.refine_max_shift_px, c.refine_max_residual_px, c.refine_max_patch_error,
                c.refine_max_patch_error_ratio)
            if c.drop_unrefined:
                keep = status >= 0
                new_ids, new_pts = new_ids[keep], new_pts[keep]
        return new_ids, new_pts

    def _seed(self, new_ids: np.ndarray, new_pts: np.ndarray) -> None:
        """Join goal matches (pixels in the tracker's current image) with the surviving tracks."""
        pts, ids = self.tracker.pts, self.tracker.ids
        # keep the surviving tracks of goal features that were not re-matched
        old = ~np.isin(ids, new_ids)
        pts = np.concatenate([np.asarray(new_pts, np.float64).reshape(-1, 2), pts[old]], axis=0)
        ids = np.concatenate([np.asarray(new_ids, ids.dtype), ids[old]], axis=0)
        self.tracker.replace(pts, ids)
        self._n_seeded = len(ids)
        self._frames_since_seed = 0

    def _join_pending(self) -> bool:
        """Join the previous frame's deferred re-match, if there is one (waits for it). True if joined."""
        if self._pending is not None:
            fut, self._pending = self._pending, None
            new_ids, new_pts = fut.result()
        elif self._deferred is not None:
            gray, self._deferred = self._deferred, None
            new_ids, new_pts = self._match_goal(gray)
        else:
            return False
        self._seed(new_ids, new_pts)
        return True

    def start_background(self) -> bool:
        """Start the deferred re-match of the last frame on the worker thread, if there is one.

        Call it when the last measurement has been used (published): the matching then overlaps the wait
        for the next frame. True if it started. Without ``match_in_background`` it does nothing and the
        next :meth:`process` does the matching first; the measurements are the same either way.
        """
        if self._deferred is None or not self.config.match_in_background:
            return False
        gray, self._deferred = self._deferred, None
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="goal-match")
        self._pending = self._executor.submit(self._match_goal, gray)
        return True

    def wait_background(self, timeout: float | None = None) -> None:
        """Wait until a re-match started by :meth:`start_background` has finished (benchmarks, tests)."""
        if self._pending is not None:
            self._pending.exception(timeout=timeout)

    def _need_redetect(self) -> bool:
        c = self.config
        n = len(self.tracker)
        if self._n_seeded == 0 or n < c.min_tracks or n < c.redetect_fraction * self._n_seeded:
            return True
        return c.max_track_age > 0 and self._frames_since_seed >= c.max_track_age

    def process(self, image: np.ndarray, stamp_ns: int) -> VisionMeasurement:
        """The measurement for one frame (uint8 grey/BGR of the camera's size) taken at ``stamp_ns``."""
        from vision import epipolar as ep

        clock = self.clock
        t0 = clock()
        gray = to_gray(image)
        _check_size(gray, self.camera, "frame")
        c = self.config
        self.frames += 1

        # 1. track (the previous frame's deferred matches join first: they are pixels of that frame)
        joined = self._join_pending()
        pts, ids = self.tracker.track(gray)
        t1 = clock()

        # 2. match to the goal when the tracks thin out (now, or deferred until after the measurement)
        redetected = joined
        defer = matched_now = False
        if not joined and self._need_redetect():
            self.redetections += 1
            if c.deferred_match and self._n_seeded > 0 and len(ids) >= c.min_inliers:
                defer = True  # enough tracks to measure this frame: match after it
            else:
                redetected = matched_now = True
                self._seed(*self._match_goal(gray))  # new matches are refined already
                pts, ids = self.tracker.pts, self.tracker.ids
        if not matched_now:
            self._frames_since_seed += 1
            if c.reanchor_every > 0 and self._frames_since_seed % c.reanchor_every == 0 and len(ids) >= 3:
                # KLT drifts ~0.1 px per frame: pull the tracks back onto the goal features' patches
                pts, status = refine_matches(
                    self.goal.gray, self.goal.features.pts[ids], gray, pts, c.refine_win_px,
                    c.refine_max_shift_px, c.refine_max_residual_px, c.refine_max_patch_error,
                    c.refine_max_patch_error_ratio)
                keep = status >= 0
                self.tracker.replace(pts[keep], ids[keep], ages=self.tracker.ages[keep])
                pts, ids = self.tracker.pts, self.tracker.ids
        t2 = clock()

        # 3. estimate
        n_tracks = len(ids)
        rays_c, valid = lift_body(self.camera, pts)
        rays_g = self.goal.rays[ids] if n_tracks else np.zeros((0, 3))
        sel = np.flatnonzero(valid)
        meas = self._lost(stamp_ns, n_tracks, redetected)
        if sel.size >= c.min_correspondences:
            try:
                pose = ep.estimate_relative_pose(rays_g[sel], rays_c[sel], method=c.method, rng=self._rng,
                                                 threshold=c.inlier_threshold_px / float(self.camera.fx))
            except (ValueError, np.linalg.LinAlgError, RuntimeError):
                pose = None
            if pose is not None and pose.n_inliers >= 3 and np.all(np.isfinite(pose.t)):
                meas = self._measure(stamp_ns, pose, rays_g, rays_c, sel, pts, ids, n_tracks, redetected, ep)
        t3 = clock()
        meas.timings_s = {"track": t1 - t0, "match": t2 - t1, "estimate": t3 - t2, "total": t3 - t0}
        meas.latency_s = t3 - t0
        if defer:
            self._deferred = gray  # matched after this measurement (start_background), joins at the next
        return meas

    def _lost(self, stamp_ns: int, n_tracks: int, redetected: bool) -> VisionMeasurement:
        nan3 = np.full(3, np.nan)
        return VisionMeasurement(
            stamp_ns=int(stamp_ns), y1=float("nan"), y2=float("nan"), e_goal=nan3, e_current=nan3.copy(),
            s=float("nan"), s_px=float("nan"), inliers=0, quality="lost", latency_s=0.0,
            R=np.full((3, 3), np.nan), t=nan3.copy(), heading_change_rad=float("nan"), timings_s={},
            n_tracks=n_tracks, redetected=redetected,
        )

    def _measure(self, stamp_ns, pose, rays_g, rays_c, sel, pts, ids, n_tracks, redetected,
                 ep) -> VisionMeasurement:
        c = self.config
        inl_local = np.asarray(pose.inliers, bool).reshape(-1)
        inl = sel[inl_local]
        R = np.asarray(pose.R, np.float64)
        t = np.asarray(pose.t, np.float64)
        t = t / max(float(np.linalg.norm(t)), 1e-300)
        e_goal = np.asarray(pose.e1, np.float64)
        e_cur = np.asarray(pose.e2, np.float64)
        try:
            y1, y2 = ep.servo_outputs(e_goal, e_cur)
        except ValueError:
            y1 = y2 = float("nan")

        # how much did translation move the features? how well is the epipole pinned down?
        g_in, c_in = rays_g[inl], rays_c[inl]
        parallax = parallax_angles(g_in, c_in, R)
        parallax_deg = float(np.degrees(np.median(parallax))) if parallax.size else 0.0
        ep_std_deg = float(np.degrees(planar_epipole_std(g_in, c_in, R, t)))
        n_inl = int(inl.size)
        est_q = getattr(pose.quality, "value", str(pose.quality))
        short = (parallax_deg < c.min_parallax_deg or not ep_std_deg <= c.max_epipole_std_deg
                 or est_q == "short_baseline")
        if n_inl < c.min_inliers or est_q == "too_few_inliers":
            quality = "too_few_features"
        elif short:
            quality = "short_baseline"
        elif est_q != "good" or not (math.isfinite(y1) and math.isfinite(y2)):
            # degenerate or planar-scene data: the epipoles are not determined by these features
            quality = "too_few_features"
        else:
            quality = "good"

        # x2 = R x1 + t with R = Rz(theta_goal - theta): the robot's own rotation is minus R's angle
        heading = -heading_of(R)
        R_s = R
        idx_s = inl
        if quality != "good":
            # E (and its R) is unreliable: the rotation from the rays alone (exact at zero baseline)
            phi = rotation_only_heading(rays_g[sel], rays_c[sel])
            heading = -phi
            R_s = rz(phi)
            idx_s = sel
        g_s, c_s = rays_g[idx_s], rays_c[idx_s]
        toward = np.array([1.0, 0.0, 0.0])
        s_i = np.asarray(ep.arc_lengths(g_s, c_s, R_s, toward=toward), np.float64).reshape(-1)
        s = ep.robust_mean(s_i)
        s_i_px, _ = ep.arc_lengths_px(g_s, c_s, R_s, self.camera, toward=toward)
        s_i_px = np.asarray(s_i_px, np.float64).reshape(-1)
        s_px = ep.robust_mean(s_i_px)

        if quality == "good" and inl_local.size:
            # drop the estimate's outliers from the tracks (only when the estimate can be trusted)
            keep = np.ones(len(self.tracker), bool)
            keep[sel[~inl_local]] = False
            self.tracker.keep(keep)

        return VisionMeasurement(
            stamp_ns=int(stamp_ns), y1=float(y1), y2=float(y2), e_goal=e_goal, e_current=e_cur,
            s=float(s), s_px=float(s_px), inliers=n_inl, quality=quality, latency_s=0.0, R=R, t=t,
            heading_change_rad=float(heading), timings_s={}, n_tracks=n_tracks, redetected=redetected,
            parallax_deg=parallax_deg, epipole_std_deg=ep_std_deg,
            goal_px=self.goal.features.pts[ids[idx_s]], current_px=pts[idx_s], s_i=s_i, s_i_px=s_i_px,
        )
