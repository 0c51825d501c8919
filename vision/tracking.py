"""Frame-to-frame feature tracks with pyramidal Lucas-Kanade (KLT) optical flow.

Each track carries the index of the goal feature it corresponds to, so that the correspondence with the
goal image survives from frame to frame without matching descriptors again. A forward-backward check
(track to the new frame and back, keep the tracks that come back within ``fb_max_px``) drops the tracks
that slid off their feature; tracks that leave the valid annulus are dropped too. Pixels are OpenCV's
(centre of the top-left pixel at (0, 0)).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class TrackerConfig:
    """Pyramidal KLT settings: window (px), pyramid levels, iteration stop, forward-backward limit (px)."""

    win_size: int = 15
    max_level: int | None = None  #: pyramid levels (None: 2, on the frame or its halved copy)
    max_iter: int = 30
    epsilon: float = 0.01
    min_eig_threshold: float = 1e-4
    fb_max_px: float = 1.0
    max_width: int = 800  #: wider frames are tracked on a halved copy first, then refined at full size
    forward_backward: bool = True

    def __post_init__(self) -> None:
        if self.win_size < 5 or self.win_size % 2 == 0:
            raise ValueError(f"tracker win_size = {self.win_size}: expected an odd number >= 5")
        if self.max_level is not None and not 0 <= self.max_level <= 8:
            raise ValueError(f"tracker max_level = {self.max_level}: expected 0..8")

    @classmethod
    def from_dict(cls, d: dict | None) -> TrackerConfig:
        d = dict(d or {})
        bad = sorted(set(d) - set(cls.__dataclass_fields__))
        if bad:
            raise ValueError(f"tracker: unknown key(s) {', '.join(bad)}; known: "
                             f"{', '.join(sorted(cls.__dataclass_fields__))}")
        return cls(**d)


class KLTTracker:
    """Tracks points from frame to frame; each point keeps an integer id (the goal feature's index).

    ``seed(gray, pts, ids)`` starts tracks in a frame; ``track(gray)`` moves them to the next frame and
    returns the surviving (pts, ids); ``keep(mask)`` drops tracks (e.g. outliers of the pose estimate).
    ``mask`` (uint8, non-zero = valid) bounds where tracks may live.
    """

    def __init__(self, config: TrackerConfig | None = None, mask: np.ndarray | None = None):
        self.config = config or TrackerConfig()
        self.mask = mask
        c = self.config
        self._win = (c.win_size, c.win_size)
        self._crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, c.max_iter, c.epsilon)
        self.reset()

    def reset(self) -> None:
        """Forget all tracks and the previous frame."""
        self._prev_img = None
        self._prev_small = None
        self._prev_shape = None
        self.pts = np.zeros((0, 2), np.float64)
        self.ids = np.zeros(0, np.int64)
        self.ages = np.zeros(0, np.int64)

    def __len__(self) -> int:
        return int(self.pts.shape[0])

    def downscale(self, width: int) -> int:
        """How many times (0, 1, ...) a ``width`` px wide frame is halved before coarse tracking."""
        if self.config.max_width <= 0:
            return 0
        return max(0, int(np.ceil(np.log2(max(width, 1) / self.config.max_width))))

    def levels(self, width: int) -> int:
        """Pyramid levels for tracking at ``width`` px (the configured number, or 2)."""
        return 2 if self.config.max_level is None else int(self.config.max_level)

    def _small(self, img: np.ndarray) -> np.ndarray:
        for _ in range(self.downscale(img.shape[1])):
            img = cv2.pyrDown(img)
        return img

    def _set_prev(self, img: np.ndarray) -> None:
        self._prev_img = img
        self._prev_small = self._small(img)
        self._prev_shape = img.shape

    def seed(self, gray: np.ndarray, pts: np.ndarray, ids: np.ndarray) -> None:
        """Replace the tracks by ``pts`` (N, 2) px in frame ``gray`` with goal ids ``ids`` (N,)."""
        pts = np.asarray(pts, np.float64).reshape(-1, 2)
        ids = np.asarray(ids, np.int64).reshape(-1)
        if pts.shape[0] != ids.shape[0]:
            raise ValueError(f"tracker seed: {pts.shape[0]} points but {ids.shape[0]} ids")
        self._set_prev(np.ascontiguousarray(gray))
        self.pts, self.ids = pts.copy(), ids.copy()
        self.ages = np.zeros(len(ids), np.int64)

    def track(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Move the tracks into ``gray``; returns (pts (M, 2) px, ids (M,)) of the surviving tracks.

        Frames wider than ``max_width`` are tracked coarse-to-fine on a half (quarter, ...) resolution
        copy, forward-backward checked there, then refined at full resolution (one pyramid level)."""
        if self._prev_img is not None and gray.shape != self._prev_shape:
            raise ValueError(f"tracker: frame shape {gray.shape} differs from the previous one "
                             f"{self._prev_shape}")
        img = np.ascontiguousarray(gray)
        if self._prev_img is None or len(self) == 0:
            self._set_prev(img)
            return self.pts, self.ids
        c = self.config
        k = self.downscale(img.shape[1])
        scale = float(2**k)
        small = self._small(img)
        levels = self.levels(small.shape[1])
        p0 = np.ascontiguousarray(self.pts / scale, np.float32).reshape(-1, 1, 2)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(
            self._prev_small, small, p0, None, winSize=self._win, maxLevel=levels, criteria=self._crit,
            minEigThreshold=c.min_eig_threshold,
        )
        ok = st.reshape(-1).astype(bool)
        if c.forward_backward:
            pb, stb, _ = cv2.calcOpticalFlowPyrLK(
                small, self._prev_small, p1, None, winSize=self._win, maxLevel=levels, criteria=self._crit,
                minEigThreshold=c.min_eig_threshold,
            )
            fb = np.linalg.norm(pb.reshape(-1, 2) - p0.reshape(-1, 2), axis=1) * scale
            ok &= stb.reshape(-1).astype(bool) & (fb <= c.fb_max_px * max(1.0, scale / 2))
        new = p1.reshape(-1, 2).astype(np.float64) * scale
        if k > 0:
            # full-resolution refinement from the coarse result (one level, small window)
            init = np.ascontiguousarray(new, np.float32).reshape(-1, 1, 2)
            p0f = np.ascontiguousarray(self.pts, np.float32).reshape(-1, 1, 2)
            pf, stf, _ = cv2.calcOpticalFlowPyrLK(
                self._prev_img, img, p0f, init.copy(), winSize=self._win, maxLevel=0, criteria=self._crit,
                flags=cv2.OPTFLOW_USE_INITIAL_FLOW, minEigThreshold=c.min_eig_threshold,
            )
            pf = pf.reshape(-1, 2).astype(np.float64)
            okf = stf.reshape(-1).astype(bool) & (np.linalg.norm(pf - new, axis=1) <= scale)
            new = np.where(okf[:, None], pf, new)
        ok &= np.isfinite(new).all(axis=1)
        ok &= self._inside(new)
        self.pts, self.ids, self.ages = new[ok], self.ids[ok], self.ages[ok] + 1
        self._set_prev(img)
        return self.pts, self.ids

    def _inside(self, pts: np.ndarray) -> np.ndarray:
        h, w = self._prev_shape if self.mask is None else self.mask.shape
        u = np.round(pts[:, 0]).astype(np.int64)
        v = np.round(pts[:, 1]).astype(np.int64)
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        if self.mask is not None:
            inside[inside] = self.mask[v[inside], u[inside]] > 0
        return inside

    def replace(self, pts: np.ndarray, ids: np.ndarray, ages: np.ndarray | None = None) -> None:
        """Replace the tracks in the frame last passed to :meth:`track`."""
        if self._prev_img is None:
            raise RuntimeError("tracker replace: no frame yet (call track or seed first)")
        pts = np.asarray(pts, np.float64).reshape(-1, 2)
        ids = np.asarray(ids, np.int64).reshape(-1)
        if pts.shape[0] != ids.shape[0]:
            raise ValueError(f"tracker replace: {pts.shape[0]} points but {ids.shape[0]} ids")
        self.pts, self.ids = pts.copy(), ids.copy()
        self.ages = np.zeros(len(ids), np.int64) if ages is None else np.asarray(ages, np.int64).copy()

    def keep(self, keep: np.ndarray) -> None:
        """Keep only the tracks where the boolean array ``keep`` (N,) is true."""
        keep = np.asarray(keep, bool).reshape(-1)
        if keep.shape[0] != len(self):
            raise ValueError(f"tracker keep: mask of {keep.shape[0]} for {len(self)} tracks")
        self.pts, self.ids, self.ages = self.pts[keep], self.ids[keep], self.ages[keep]
