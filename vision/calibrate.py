"""Calibrating a central catadioptric camera from checkerboard views: Mei's unified model.

The steps, each a pure function (arrays in, arrays out):

* :func:`detect_board` finds the inner corners of a checkerboard in one image:
  ``cv2.findChessboardCornersSB`` with its exhaustive flag (then with the accuracy flag too, when the
  first finds no consistent grid) on the ring's bounding box; when that fails and a rough camera is
  known, on perspective views of the mirror image around the places that look like a board (saddle
  points; see :func:`board_candidates`), the corners then mapped back. Then every corner is refined
  with ``cv2.cornerSubPix`` (a window of 0.4 times the local corner spacing), corners whose refinement
  ran away and corners whose window reaches the valid annulus' edge are dropped, and a board whose
  grid is not consistent (folds, jumps, duplicates) is rejected.
* :func:`read_corner_file` reads corners found elsewhere: the project's corner file (YAML, below) or an
  OpenCV FileStorage (YAML or XML) with ``objectPoints`` / ``imagePoints`` / ``imageSize``, as written by
  OpenCV's omnidir sample; :func:`write_corner_file` writes the project's format.
* :func:`calibrate` fits the model with ``cv2.omnidir.calibrate``, drops outlier corners and views and
  fits again (saying what it dropped and why), chooses the distortion terms the corners support (a
  likelihood-ratio test of the simpler models against the full one), and computes standard errors
  from the Jacobian.
* :func:`check_calibration` lifts every corner to the sphere and projects it back, compares this
  project's projection with OpenCV's, measures how much of the annulus the corners cover, and warns
  about parameters at the edge of their plausible range.

Corner file (the project's format, YAML)::

    format: omniservo-corners/1
    board: {cols: 6, rows: 7, square: 0.04}   # inner corners per row, rows of them; square side (m)
    image_size: [1280, 960]                   # px (width, height)
    views:
      - image: img_000.png                    # a name (the image file, when there is one)
        corners: [[612.31, 80.02], ...]       # px, OpenCV's convention (pixel centres at integers)
        ids: [0, 1, 2, ...]                   # optional: grid index (row * cols + col) of each corner;
                                              # without it: all cols x rows corners, row by row

The object point of grid index ``k`` is ``((k % cols) * square, (k // cols) * square, 0)``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vision.camera import UnifiedCamera

__all__ = [
    "BoardSpec",
    "Calibration",
    "CalibrationFailed",
    "Checks",
    "CornerFileError",
    "CornerSet",
    "DISTORTION_MODELS",
    "Detection",
    "MIN_VIEWS",
    "ModelFit",
    "View",
    "ViewResult",
    "board_candidates",
    "calibrate",
    "check_calibration",
    "coverage",
    "detect_board",
    "distortion_flags",
    "p_text",
    "parse_board",
    "read_corner_file",
    "square_of",
    "write_corner_file",
]

#: Fewest views with a board that a calibration accepts (10 intrinsic parameters, 6 per view).
MIN_VIEWS = 4
#: cv2.omnidir.calibrate's termination criteria (the same as OpenCV's omnidir sample and tests).
CRITERIA = (3, 200, 1e-8)  # cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200 iterations, 1e-8
#: Outlier rules (see :func:`calibrate`).
CORNER_SIGMAS = 5.0  #: a corner is an outlier beyond this many robust standard deviations ...
CORNER_FLOOR = 0.5  #: ... and beyond this many px
VIEW_OUTLIER_SHARE = 0.3  #: a view with more outlier corners than this share is dropped whole
MAX_ROUNDS = 5  #: fits after the first
#: Coverage of the annulus: rings x sectors, and the share of cells below which a warning is given.
COVERAGE_RINGS, COVERAGE_SECTORS, COVERAGE_WARN = 4, 12, 0.5
#: A standard error of xi above this is reported: xi is then not determined by the corners.
XI_STD_WARN = 0.05
#: The distortion models (the terms of OpenCV's radial-tangential model each leaves free), in the order
#: ``distortion="auto"`` tries them: the simplest first, and tangential before radial terms because the
#: radial ones trade off against xi (see :func:`calibrate`).
DISTORTION_MODELS: dict[str, tuple[str, ...]] = {
    "none": (), "tangential": ("p1", "p2"), "radial": ("k1", "k2"), "full": ("k1", "k2", "p1", "p2")}
#: ``distortion="auto"`` keeps a simpler model unless the full one fits significantly better: a
#: likelihood-ratio p value below MODEL_ALPHA *and* an RMS at least MODEL_MIN_GAIN lower (thousands of
#: corners make any tiny systematic error "significant"; 1 % of the RMS is not worth an undetermined xi).
MODEL_ALPHA, MODEL_MIN_GAIN = 0.01, 0.01

#: The perspective-view fallback: board-like places tried per image, and the largest view (px; at most
#: 1.25 times the picture's larger side). On 19 rendered small boards (640 x 480) that the whole-image
#: detector misses, 2 places and 800 px find 17 (1 place: 10; 1400 px: 18, at twice the time).
VIEW_CANDIDATES, VIEW_MAX_PX = 2, 800

INTRINSICS = ("fx", "fy", "skew", "cx", "cy", "xi", "k1", "k2", "p1", "p2")


class CornerFileError(ValueError):
    """A corner file is unreadable or has the wrong shape; the message names the file and the field."""


class CalibrationFailed(RuntimeError):
    """The corners do not give a calibration (too few views, the solver failed); the message says why."""


# ----------------------------------------------------------------------------------------------- board
@dataclass(frozen=True)
class BoardSpec:
    """A checkerboard: ``cols`` inner corners per row, ``rows`` rows of them (OpenCV's count: a board
    of 7 x 8 squares is 6 x 7), squares of side ``square`` (m)."""

    cols: int
    rows: int
    square: float

    def __post_init__(self) -> None:
        if not (isinstance(self.cols, int) and isinstance(self.rows, int) and self.cols >= 2
                and self.rows >= 2):
            raise ValueError(f"board: expected at least 2 x 2 inner corners, got {self.cols} x {self.rows}")
        if not (math.isfinite(self.square) and self.square > 0):
            raise ValueError(f"board: expected a square side > 0 m, got {self.square}")

    @property
    def n(self) -> int:
        return self.cols * self.rows

    def object_points(self, ids: np.ndarray | None = None) -> np.ndarray:
        """Board coordinates (m, z = 0) of the corners with grid indices ``ids`` (default: all, row by
        row), (N, 3)."""
        k = np.arange(self.n) if ids is None else np.asarray(ids, int)
        return np.column_stack([(k % self.cols) * self.square, (k // self.cols) * self.square,
                                np.zeros(len(k))]).astype(np.float64)

    def label(self) -> str:
        return f"{self.cols}x{self.rows} inner corners, {self.square:g} m squares"


def parse_board(text: str) -> tuple[int, int]:
    """``"6x7"`` -> ``(6, 7)``: inner corners per row, rows. ``ValueError`` naming what was expected."""
    parts = str(text).lower().replace("×", "x").split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"--board {text!r}: expected COLSxROWS, the inner corners of the board (a board "
                         "of 7 x 8 squares is 6x7)")
    cols, rows = (int(p) for p in parts)
    if not (2 <= cols <= 200 and 2 <= rows <= 200):
        raise ValueError(f"--board {text!r}: expected 2..200 inner corners each way")
    return cols, rows


@dataclass
class View:
    """The corners of one image: ``image_points`` (N, 2) px, ``object_points`` (N, 3) board
    coordinates, ``ids`` (N,) grid indices (-1 when the file gave object points instead), ``source``:
    how they were found ("full image", "perspective view", "corner file")."""

    name: str
    image_points: np.ndarray
    object_points: np.ndarray
    ids: np.ndarray
    source: str = "corner file"


# ------------------------------------------------------------------------------------------- detection
@dataclass
class Detection:
    """What :func:`detect_board` found in one image.

    ``found``: a consistent board was found; ``corners`` (cols*rows, 2): its refined corners, row by
    row, or None; ``keep`` (cols*rows,): the corners used (the others ran away in refinement or lie too
    near the annulus' edge: counts in ``dropped``); ``method``: "full image" or "perspective view";
    ``reason``: why nothing usable was found; ``spacing``: median distance of neighbouring corners (px).
    """

    name: str
    found: bool
    corners: np.ndarray | None = None
    keep: np.ndarray | None = None
    method: str = ""
    reason: str = ""
    dropped: dict[str, int] = field(default_factory=dict)
    spacing: float = float("nan")

    def view(self, board: BoardSpec) -> View | None:
        if not self.found or self.corners is None or self.keep is None:
            return None
        ids = np.flatnonzero(self.keep)
        return View(self.name, self.corners[ids].astype(np.float64), board.object_points(ids), ids,
                    self.method)


def _gray(image: np.ndarray) -> np.ndarray:
    import cv2

    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(np.ascontiguousarray(img[:, :, :3]), cv2.COLOR_BGR2GRAY)
    if img.ndim != 2 or img.size == 0:
        raise ValueError(f"expected an H x W or H x W x 3 image, got shape {np.shape(image)}")
    if img.dtype != np.uint8:
        img = cv2.normalize(img.astype(np.float32), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return np.ascontiguousarray(img)


def _detector_flags() -> int:
    """Exhaustive search and accuracy (the image up-sampled): on 53 rendered mirror images this pair
    found 29 boards, exhaustive alone 24, and with OpenCV's image normalisation added 25."""
    import cv2

    return cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY


def _find_whole(gray: np.ndarray, cols: int, rows: int) -> np.ndarray | None:
    """``findChessboardCornersSB`` on a whole picture: exhaustive search alone first (a quarter of the
    cost), then with the accuracy flag (:func:`_detector_flags`) when that finds no consistent grid. On
    the benchmark's 80 rendered calibration views (640 x 480 and 1024 x 768) both ways find all 80
    boards with the same corners after refinement (median error 0.047 px, 99th percentile 0.127 px),
    this one at 0.088 instead of 0.185 s of CPU a picture; a picture without a board costs both
    searches (docs/benchmarks.md)."""
    import cv2

    found, c = cv2.findChessboardCornersSB(gray, (cols, rows), flags=cv2.CALIB_CB_EXHAUSTIVE)
    if found and not grid_problem(c.reshape(rows, cols, 2).astype(np.float64)):
        return c.reshape(-1, 2).astype(np.float64)
    found, c = cv2.findChessboardCornersSB(gray, (cols, rows), flags=_detector_flags())
    return c.reshape(-1, 2).astype(np.float64) if found else None


def _local_spacing(g: np.ndarray) -> np.ndarray:
    """(rows, cols, 2) grid -> (rows, cols) distance of each corner to its nearest grid neighbour."""
    rows, cols = g.shape[:2]
    best = np.full((rows, cols), np.inf)
    dh = np.linalg.norm(np.diff(g, axis=1), axis=2)
    dv = np.linalg.norm(np.diff(g, axis=0), axis=2)
    best[:, :-1] = np.minimum(best[:, :-1], dh)
    best[:, 1:] = np.minimum(best[:, 1:], dh)
    best[:-1, :] = np.minimum(best[:-1, :], dv)
    best[1:, :] = np.minimum(best[1:, :], dv)
    return best


def grid_problem(g: np.ndarray) -> str:
    """Why a (rows, cols, 2) corner grid is not a board seen through a smooth central camera, or ""."""
    if not np.all(np.isfinite(g)):
        return "corners that are not finite"
    sp = _local_spacing(g)
    med = float(np.median(sp))
    if not med > 0:
        return "corners on top of each other"
    flat = g.reshape(-1, 2)
    d = np.linalg.norm(flat[:, None, :] - flat[None, :, :], axis=2)
    d[np.diag_indices_from(d)] = np.inf
    if d.min() < 0.3 * med:
        return f"two corners {d.min():.1f} px apart (spacing {med:.1f} px)"
    a = g[:-1, 1:] - g[:-1, :-1]
    b = g[1:, :-1] - g[:-1, :-1]
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    if not (np.all(cross > 0) or np.all(cross < 0)):
        return "a folded grid (cells of both orientations)"
    for axis in (0, 1):
        if g.shape[axis] < 3:
            continue
        d1 = np.diff(g, axis=axis)
        d2 = np.diff(g, n=2, axis=axis)
        step = 0.5 * (np.linalg.norm(d1[:-1] if axis == 0 else d1[:, :-1], axis=-1)
                      + np.linalg.norm(d1[1:] if axis == 0 else d1[:, 1:], axis=-1))
        worst = float(np.max(np.linalg.norm(d2, axis=-1) / step))
        if worst > 0.6:
            return f"a jump in the grid (second difference {worst:.2f} of the spacing)"
    return ""


def _refine(gray: np.ndarray, corners: np.ndarray, cols: int, rows: int) -> tuple[np.ndarray, np.ndarray,
                                                                                    np.ndarray]:
    """cornerSubPix with a window of 0.4 x the local spacing (2..10 px half-width) per corner.
    Returns refined corners (N, 2), the half-widths used (N,) and how far each corner moved (N,)."""
    import cv2

    g = corners.reshape(rows, cols, 2)
    sp = _local_spacing(g).reshape(-1)
    win = np.clip((0.4 * sp).astype(int), 2, 10)
    out = corners.astype(np.float32).copy()
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    for w in np.unique(win):
        sel = np.flatnonzero(win == w)
        pts = np.ascontiguousarray(out[sel].reshape(-1, 1, 2))
        out[sel] = cv2.cornerSubPix(gray, pts, (int(w), int(w)), (-1, -1), crit).reshape(-1, 2)
    out64 = out.astype(np.float64)
    return out64, win, np.linalg.norm(out64 - corners, axis=1)


def board_candidates(gray: np.ndarray, mask: np.ndarray | None, n_corners: int,
                     max_candidates: int = 2) -> list[tuple[float, float, np.ndarray]]:
    """Places that look like a checkerboard: groups of strong saddle points (the X-junctions of a
    board, where the Hessian's determinant is strongly negative), over scales (Gaussian sigma 1.5 to 12
    px, scale-normalised) so that small and large squares both respond. A board's X-junctions are the
    strongest saddles of a picture (two black and two white quadrants), so the points kept are those
    within a quarter of the strongest response; a group is the strongest point and the ``n_corners``
    kept points nearest it. Returns up to ``max_candidates`` ``(u, v, points)``: the group's median
    position and its points (px)."""
    import cv2

    g0 = gray.astype(np.float32)
    best = np.zeros_like(g0)
    for sigma in (1.5, 3.0, 6.0, 12.0):
        g = cv2.GaussianBlur(g0, (0, 0), sigma)
        ixx = cv2.Sobel(g, cv2.CV_32F, 2, 0, ksize=3)
        iyy = cv2.Sobel(g, cv2.CV_32F, 0, 2, ksize=3)
        ixy = cv2.Sobel(g, cv2.CV_32F, 1, 1, ksize=3)
        np.maximum(best, (sigma**4) * (ixy * ixy - ixx * iyy), out=best)
    if mask is not None:
        best[~mask] = 0
    top = float(best.max())
    if not top > 0:
        return []
    peaks = (best == cv2.dilate(best, np.ones((7, 7), np.uint8))) & (best > 0.25 * top)
    pts = np.column_stack(np.nonzero(peaks)[::-1]).astype(np.float64)
    resp = best[peaks]
    out = []
    for _ in range(max_candidates):
        if len(pts) < 4:
            break
        seed = pts[int(np.argmax(resp))]
        d = np.hypot(pts[:, 0] - seed[0], pts[:, 1] - seed[1])
        order = np.argsort(d)[:n_corners]
        near = pts[order]
        u, v = (float(x) for x in np.median(near, axis=0))
        out.append((u, v, near))
        rest = np.ones(len(pts), bool)
        rest[order] = False
        pts, resp = pts[rest], resp[rest]
    return out


def _perspective_view(camera: UnifiedCamera, centre_ray: np.ndarray, half_fov: float, size: int):
    """Maps (size x size) of a pinhole view looking along ``centre_ray`` (camera frame) with half field
    of view ``half_fov`` (rad): (map_x, map_y) into the mirror image, and the view's basis."""
    d = centre_ray / np.linalg.norm(centre_ray)
    ref = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(ref, d)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    f = 0.5 * size / math.tan(half_fov)
    c = 0.5 * (size - 1)
    a = np.arange(size, dtype=np.float64) - c
    A, B = np.meshgrid(a, a)
    rays = d[None, None, :] * f + A[..., None] * e1 + B[..., None] * e2
    px, ok = camera.project(rays.reshape(-1, 3))
    px[~ok] = -10.0
    return (px[:, 0].reshape(size, size).astype(np.float32), px[:, 1].reshape(size, size).astype(np.float32),
            (d, e1, e2, f, c))


def _from_view(camera: UnifiedCamera, basis, pts: np.ndarray) -> np.ndarray:
    d, e1, e2, f, c = basis
    rays = d[None, :] * f + (pts[:, 0:1] - c) * e1 + (pts[:, 1:2] - c) * e2
    px, _ = camera.project(rays)
    return px


def _find_in_views(gray: np.ndarray, cols: int, rows: int, camera: UnifiedCamera,
                   mask: np.ndarray | None) -> np.ndarray | None:
    """The fallback: SB on perspective views about the saddle-point clusters; corners mapped back."""
    import cv2

    for _u, _v, pts in board_candidates(gray, mask, cols * rows, max_candidates=VIEW_CANDIDATES):
        rays, ok = camera.lift(pts)
        if ok.sum() < 4:
            continue
        rays = rays[ok]
        centre = rays.mean(axis=0)
        centre /= np.linalg.norm(centre)
        ang = np.arccos(np.clip(rays @ centre, -1.0, 1.0))
        half = float(np.clip(1.4 * np.percentile(ang, 90) + 0.1, math.radians(25), math.radians(75)))
        # the view's scale: twice the mirror image's at the board (small squares get enough pixels)
        ppr = float(camera.pixels_per_radian(centre[None, :])[0])
        cap = min(VIEW_MAX_PX, int(1.25 * max(gray.shape)))
        size = int(np.clip(4.0 * math.tan(half) * ppr, min(320, cap), cap))
        mx, my, basis = _perspective_view(camera, centre, half, size)
        view = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        found, c = cv2.findChessboardCornersSB(view, (cols, rows), flags=_detector_flags())
        if found:
            back = _from_view(camera, basis, c.reshape(-1, 2).astype(np.float64))
            if np.all(np.isfinite(back)):
                return back
    return None


def detect_board(image: np.ndarray, board: BoardSpec | tuple[int, int], *, name: str = "",
                 ring: tuple[float, float, float, float] | None = None,
                 guess: UnifiedCamera | None = None, whole_image: bool = True) -> Detection:
    """The inner corners of ``board`` in one image (see the module docstring).

    ``ring``: ``(cx, cy, r_inner, r_outer)``, the valid ring of the mirror image (px): corners whose
    refinement window reaches its boundary are dropped (the window would see the outside). ``guess``: a
    rough camera; with it, an image in which the whole-image detector finds nothing is searched again
    on perspective views around board-like places. ``whole_image=False`` skips the whole-image detector
    (a second pass over pictures in which it already found nothing: it would again, at the same cost)."""

    cols, rows = (board.cols, board.rows) if isinstance(board, BoardSpec) else board
    gray = _gray(image)
    h, w = gray.shape
    # the detector runs on the ring's bounding box (outside the rim there is nothing to find; a quarter
    # fewer pixels for a rim inscribed in a 4:3 picture)
    x0 = y0 = 0
    sub = gray
    if ring is not None:
        m = ring[3] + 4.0
        x0, y0 = max(0, int(ring[0] - m)), max(0, int(ring[1] - m))
        x1, y1 = min(w, int(math.ceil(ring[0] + m)) + 1), min(h, int(math.ceil(ring[1] + m)) + 1)
        if x1 - x0 > 16 and y1 - y0 > 16:
            sub = np.ascontiguousarray(gray[y0:y1, x0:x1])
        else:
            x0 = y0 = 0
    corners = _find_whole(sub, cols, rows) if whole_image else None
    method = "full image"
    if corners is not None:
        corners = corners + [x0, y0]
    if corners is None and guess is not None:
        mask = None
        if ring is not None:
            vv, uu = np.mgrid[0:h, 0:w]
            rr = np.hypot(uu - ring[0], vv - ring[1])
            mask = (rr > ring[2]) & (rr < ring[3])
        corners = _find_in_views(gray, cols, rows, guess, mask)
        method = "perspective view"
    if corners is None:
        return Detection(name, False, reason=f"no {cols}x{rows} board found")
    problem = grid_problem(corners.reshape(rows, cols, 2))
    if problem:
        return Detection(name, False, reason=f"board rejected before refinement: {problem}", method=method)
    refined, win, moved = _refine(gray, corners, cols, rows)
    sp = _local_spacing(refined.reshape(rows, cols, 2)).reshape(-1)
    keep = np.ones(len(refined), bool)
    dropped: dict[str, int] = {}
    ran = moved > np.maximum(1.0, 0.35 * sp)
    if ran.any():
        dropped["refinement ran away"] = int(ran.sum())
        keep &= ~ran
    margin = win + 2.0
    edge = ((refined[:, 0] < margin) | (refined[:, 1] < margin) | (refined[:, 0] > w - 1 - margin)
            | (refined[:, 1] > h - 1 - margin))
    if ring is not None:
        r = np.hypot(refined[:, 0] - ring[0], refined[:, 1] - ring[1])
        edge |= (r < ring[2] + margin) | (r > ring[3] - margin)
    edge &= keep
    if edge.any():
        dropped["too near the annulus' edge"] = int(edge.sum())
        keep &= ~edge
    problem = grid_problem(np.where(keep[:, None], refined, corners).reshape(rows, cols, 2))
    if problem:
        return Detection(name, False, reason=f"board rejected after refinement: {problem}", method=method)
    if keep.sum() < max(4, 0.5 * len(keep)):
        return Detection(name, False, corners=refined, keep=keep, method=method, dropped=dropped,
                         reason=f"only {int(keep.sum())} of {len(keep)} corners usable")
    return Detection(name, True, corners=refined, keep=keep, method=method, dropped=dropped,
                     spacing=float(np.median(sp)))


# ------------------------------------------------------------------------------------------ corner files
@dataclass
class CornerSet:
    """Corners read from a file: ``views``, ``image_size`` (w, h) or None, ``board`` or None (an OpenCV
    file gives object points, not a board), ``kind`` ("omniservo" or "opencv")."""

    path: str
    views: list[View]
    image_size: tuple[int, int] | None
    board: BoardSpec | None
    kind: str


def _finite_array(path: str, where: str, value: Any, width: int) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CornerFileError(f"{path}: {where}: expected a list of [{'u, v' if width == 2 else 'x, y, z'}] "
                              "numbers") from None
    if a.ndim != 2 or a.shape[1] != width:
        raise CornerFileError(f"{path}: {where}: expected a list of [{'u, v' if width == 2 else 'x, y, z'}]"
                              f" ({width} numbers each), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise CornerFileError(f"{path}: {where}: non-finite numbers")
    return a


def _read_project(path: str, d: Any) -> CornerSet:
    if not isinstance(d, dict):
        raise CornerFileError(f"{path}: expected a mapping with 'format: omniservo-corners/1'")
    if d.get("format") != "omniservo-corners/1":
        raise CornerFileError(f"{path}: field 'format': expected 'omniservo-corners/1', got "
                              f"{str(d.get('format'))[:40]!r}")
    b = d.get("board")
    if not isinstance(b, dict):
        raise CornerFileError(f"{path}: field 'board': expected {{cols, rows, square}}, got {str(b)[:60]}")
    try:
        cols, rows, square = b.get("cols"), b.get("rows"), b.get("square")
        ints = all(isinstance(v, int) and not isinstance(v, bool) for v in (cols, rows))
        if not ints or isinstance(square, bool) or not isinstance(square, int | float):
            raise ValueError
        board = BoardSpec(cols, rows, float(square))
    except (ValueError, TypeError):
        raise CornerFileError(f"{path}: field 'board': expected integer cols, rows >= 2 and a square side "
                              f"> 0 (m), got {str(b)[:60]}") from None
    size = d.get("image_size")
    if (not isinstance(size, list) or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and 0 < v <= 65535 for v in size)):
        raise CornerFileError(f"{path}: field 'image_size': expected [width, height] (positive integers, px),"
                              f" got {str(size)[:40]}")
    views_in = d.get("views")
    if not isinstance(views_in, list) or not views_in:
        raise CornerFileError(f"{path}: field 'views': expected a non-empty list of {{image, corners}}")
    views = []
    for i, v in enumerate(views_in):
        where = f"views[{i}]"
        if not isinstance(v, dict) or "corners" not in v:
            raise CornerFileError(f"{path}: {where}: expected a mapping {{image, corners[, ids]}}")
        pts = _finite_array(path, f"{where}.corners", v["corners"], 2)
        if "ids" in v and v["ids"] is not None:
            ids = v["ids"]
            if (not isinstance(ids, list)
                    or not all(isinstance(k, int) and not isinstance(k, bool) for k in ids)):
                raise CornerFileError(f"{path}: {where}.ids: expected a list of grid indices (integers)")
            ids = np.asarray(ids, int)
            if len(ids) != len(pts):
                raise CornerFileError(f"{path}: {where}: {len(pts)} corners but {len(ids)} ids; expected one "
                                      "id per corner")
            if ids.size and (ids.min() < 0 or ids.max() >= board.n or len(np.unique(ids)) != len(ids)):
                raise CornerFileError(f"{path}: {where}.ids: expected distinct grid indices 0..{board.n - 1}")
        else:
            if len(pts) != board.n:
                raise CornerFileError(f"{path}: {where}.corners: expected {board.n} corners ({board.cols} x "
                                      f"{board.rows}, row by row) or 'ids', got {len(pts)}")
            ids = np.arange(board.n)
        if len(pts) < 4:
            raise CornerFileError(f"{path}: {where}.corners: expected at least 4 corners, got {len(pts)}")
        name = str(v.get("image", f"view {i}"))
        views.append(View(name, pts, board.object_points(ids), ids, "corner file"))
    return CornerSet(path, views, (size[0], size[1]), board, "omniservo")


def _read_opencv(path: str) -> CornerSet:
    import cv2

    from vision.camera import CalibrationError, _opencv_matrix

    try:
        fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:
        raise CornerFileError(f"{path}: not a readable OpenCV FileStorage file: "
                              f"{str(exc).strip().splitlines()[-1][:120]}") from None
    if not fs.isOpened():
        raise CornerFileError(f"{path}: not a readable OpenCV FileStorage file")
    try:
        def seq(key: str, width: int) -> list[np.ndarray]:
            node = fs.getNode(key)
            if node.empty():
                raise CornerFileError(f"{path}: field {key!r} is missing (expected a list of matrices, one "
                                      "per view)")
            if not node.isSeq():
                raise CornerFileError(f"{path}: field {key!r}: expected a list of matrices, one per view")
            out = []
            for i in range(node.size()):
                try:
                    m = _opencv_matrix(node.at(i), Path(path), f"{key}[{i}]")
                except CalibrationError as exc:
                    raise CornerFileError(str(exc)) from None
                if m.size % width:
                    raise CornerFileError(f"{path}: {key}[{i}]: expected {width} numbers per point, got "
                                          f"shape {m.shape}")
                out.append(_finite_array(path, f"{key}[{i}]", m.reshape(-1, width), width))
            return out

        obj = seq("objectPoints", 3)
        img = seq("imagePoints", 2)
        size = None
        node = fs.getNode("imageSize")
        if not node.empty():
            vals = [node.at(i).real() for i in range(node.size())] if node.isSeq() else []
            if node.isMap():
                vals = list(_opencv_matrix(node, Path(path), "imageSize").ravel())
            if len(vals) != 2 or not all(v > 0 and float(v).is_integer() for v in vals):
                raise CornerFileError(f"{path}: field 'imageSize': expected [width, height] (px)")
            size = (int(vals[0]), int(vals[1]))
        else:
            wn, hn = fs.getNode("image_width"), fs.getNode("image_height")
            if not wn.empty() and not hn.empty():
                size = (int(wn.real()), int(hn.real()))
    except cv2.error as exc:
        raise CornerFileError(f"{path}: not an OpenCV corner file: {str(exc).strip()[:120]}") from None
    finally:
        fs.release()
    if len(obj) != len(img):
        raise CornerFileError(f"{path}: {len(obj)} objectPoints views but {len(img)} imagePoints views; "
                              "expected one of each per view")
    if not obj:
        raise CornerFileError(f"{path}: no views")
    views = []
    for i, (o, p) in enumerate(zip(obj, img, strict=True)):
        if len(o) != len(p):
            raise CornerFileError(f"{path}: imagePoints[{i}]: expected {len(o)} points (as "
                                  f"objectPoints[{i}]), got {len(p)}")
        if len(p) < 4:
            raise CornerFileError(f"{path}: imagePoints[{i}]: expected at least 4 points, got {len(p)}")
        if np.ptp(o[:, 2]) > 1e-9 * max(1.0, float(np.abs(o).max())):
            raise CornerFileError(f"{path}: objectPoints[{i}]: expected a planar board (z constant)")
        views.append(View(f"view {i}", p, o, np.full(len(p), -1), "corner file"))
    return CornerSet(path, views, size, None, "opencv")


def read_corner_file(path: str | os.PathLike[str], board: BoardSpec | tuple[int, int] | None = None
                     ) -> CornerSet:
    """Corners from the project's corner file or an OpenCV FileStorage (see the module docstring).

    ``board`` (from ``--board`` / ``--square``): checked against the file (corners per view, square
    side); a project file gives its own, an OpenCV file its object points."""
    import yaml

    from robot_driver.safe_yaml import load_yaml

    p = str(path)
    if not Path(p).is_file():
        raise CornerFileError(f"{p}: no such corner file")
    try:
        with open(p, "rb") as f:
            head = f.read(256).decode("utf-8", errors="replace").lstrip()
    except OSError as exc:
        raise CornerFileError(f"{p}: cannot read: {exc}") from None
    if head.startswith("%YAML") or head.startswith("<?xml") or head.startswith("<opencv_storage"):
        cs = _read_opencv(p)
    else:
        try:
            d = load_yaml(p, max_nodes=2_000_000)
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            first = str(exc).strip().splitlines()[0][:160]
            raise CornerFileError(f"{p}: not a corner file: {first}") from None
        cs = _read_project(p, d)
    if board is not None:
        cols, rows = (board.cols, board.rows) if isinstance(board, BoardSpec) else board
        for v in cs.views:
            if cs.kind == "opencv" and len(v.image_points) != cols * rows:
                raise CornerFileError(f"{p}: {v.name} has {len(v.image_points)} corners; --board "
                                      f"{cols}x{rows} means {cols * rows}")
        if cs.board is not None and (cs.board.cols, cs.board.rows) != (cols, rows):
            raise CornerFileError(f"{p}: the file's board is {cs.board.cols}x{cs.board.rows}; --board says "
                                  f"{cols}x{rows}")
        if isinstance(board, BoardSpec):
            side = cs.board.square if cs.board is not None else square_of(cs.views[0].object_points)
            if not math.isclose(side, board.square, rel_tol=1e-6):
                raise CornerFileError(f"{p}: the file's squares are {side:g} (board units); --square says "
                                      f"{board.square:g}")
    return cs


def square_of(obj: np.ndarray) -> float:
    """Smallest distance between two object points (the square side of a full grid)."""
    d = np.linalg.norm(obj[:, None, :] - obj[None, :, :], axis=2)
    d[np.diag_indices_from(d)] = np.inf
    return float(d.min())


def write_corner_file(path: str | os.PathLike[str], views: list[View], board: BoardSpec,
                      image_size: tuple[int, int]) -> None:
    """The project's corner file (module docstring) of views with grid ids (not from OpenCV files): one
    line per corner, so that a file can be read and edited by hand."""
    import json

    lines = ["format: omniservo-corners/1",
             f"board: {{cols: {board.cols}, rows: {board.rows}, square: {float(board.square)!r}}}",
             f"image_size: [{int(image_size[0])}, {int(image_size[1])}]", "views:"]
    for v in views:
        if np.any(v.ids < 0):
            raise ValueError(f"{v.name}: corners without grid ids cannot go into a project corner file")
        lines.append(f"  - image: {json.dumps(str(v.name))}")
        if len(v.ids) != board.n or not np.array_equal(v.ids, np.arange(board.n)):
            lines.append(f"    ids: [{', '.join(str(int(k)) for k in v.ids)}]")
        lines.append("    corners:")
        lines += [f"      - [{float(a):.6f}, {float(b):.6f}]" for a, b in v.image_points]
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


# ----------------------------------------------------------------------------------------- calibration
@dataclass
class ViewResult:
    """One view in the calibration: ``corners`` given, ``used`` corners in the final fit, its ``rms``
    (px, over the used corners; NaN when dropped), ``dropped``: why it or some of its corners were
    dropped (empty when nothing was)."""

    name: str
    corners: int
    used: int
    rms: float
    source: str
    dropped: str = ""


@dataclass
class Calibration:
    """The result of :func:`calibrate` (pixels; rotations as Rodrigues vectors, board -> camera)."""

    camera: UnifiedCamera
    rms: float
    first_rms: float  #: the first fit, on every corner given (what cv2.omnidir.calibrate gives on them)
    views: list[ViewResult]
    std: dict[str, float]  #: standard errors of the intrinsics (px; xi and distortion dimensionless)
    corr_xi_gamma: float  #: correlation of the xi and fx estimates
    rvecs: list[np.ndarray]  #: per used view (the order of ``used_views``)
    tvecs: list[np.ndarray]
    used_views: list[View]  #: the views of the final fit, with their used corners only
    dropped: list[str]  #: what was dropped, one line each
    rounds: int  #: fits after the first
    corners_used: int
    corners_given: int
    image_size: tuple[int, int]
    distortion: str = "full"  #: the distortion model of ``camera`` (a key of DISTORTION_MODELS)
    xi_fixed: bool = False
    models: list[ModelFit] = field(default_factory=list)  #: how the models compared ("auto"), or empty
    model_note: str = ""  #: one line on the chosen model ("auto")

    @property
    def fixed(self) -> tuple[str, ...]:
        """The intrinsics held fixed in the fit (xi with CALIB_FIX_XI; the distortion terms the model
        does not leave free, at 0)."""
        held = tuple(k for k in ("k1", "k2", "p1", "p2") if k not in DISTORTION_MODELS[self.distortion])
        return (("xi",) if self.xi_fixed else ()) + held


def _contig(a: np.ndarray, width: int) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape(-1, 1, width))


def _fit(views: list[View], size: tuple[int, int], flags: int, guess=None):
    import cv2

    obj = [_contig(v.object_points, 3) for v in views]
    img = [_contig(v.image_points, 2) for v in views]
    if guess is not None:
        K, xi, D = (np.ascontiguousarray(x, dtype=np.float64).copy() for x in guess)
        flags |= cv2.omnidir.CALIB_USE_GUESS
    else:
        K = xi = D = None
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, CRITERIA[1], CRITERIA[2])
    try:
        rms, K, xi, D, rvecs, tvecs, idx = cv2.omnidir.calibrate(obj, img, tuple(int(s) for s in size), K, xi,
                                                                 D, flags, crit)
    except cv2.error as exc:
        raise CalibrationFailed(f"cv2.omnidir.calibrate failed: {str(exc).strip().splitlines()[-1][:160]}"
                                ) from None
    idx = np.asarray(idx).ravel().astype(int) if idx is not None else np.arange(len(views))
    return float(rms), K, xi, D, list(rvecs), list(tvecs), idx


def _residuals(view: View, rvec, tvec, K, xi, D) -> np.ndarray:
    import cv2

    p, _ = cv2.omnidir.projectPoints(_contig(view.object_points, 3), np.ascontiguousarray(rvec, np.float64),
                                     np.ascontiguousarray(tvec, np.float64), K, float(np.ravel(xi)[0]),
                                     np.ascontiguousarray(D, np.float64))
    return np.linalg.norm(p.reshape(-1, 2) - view.image_points, axis=1)


def _std_errors(views: list[View], rvecs, tvecs, K, xi, D, ssr: float, fixed: tuple[str, ...] = ()
                ) -> tuple[dict[str, float], float]:
    """Standard errors of the intrinsics from the Jacobian at the solution: ``s^2 (J^T J)^-1`` with
    ``s^2 = SSR / (2N - P)`` over the free parameters only (``fixed``: the intrinsics held, std 0);
    cv2.omnidir.projectPoints gives d(pixel)/d(om, T, fx, fy, s, cx, cy, xi, k1, k2, p1, p2)."""
    import cv2

    nv = len(views)
    rows = []
    for i, v in enumerate(views):
        _, J = cv2.omnidir.projectPoints(_contig(v.object_points, 3),
                                         np.ascontiguousarray(rvecs[i], np.float64),
                                         np.ascontiguousarray(tvecs[i], np.float64), K,
                                         float(np.ravel(xi)[0]), np.ascontiguousarray(D, np.float64))
        J = np.asarray(J, np.float64)
        full = np.zeros((J.shape[0], 10 + 6 * nv))
        # OpenCV's order fx, fy, s, cx, cy, xi, k1, k2, p1, p2 = INTRINSICS' order after (fx, fy, skew)
        full[:, :10] = J[:, 6:16]
        full[:, 10 + 6 * i: 16 + 6 * i] = J[:, 0:6]
        rows.append(full)
    J = np.vstack(rows)
    free = [i for i, k in enumerate(INTRINSICS) if k not in fixed]
    J = J[:, free + list(range(10, J.shape[1]))]
    dof = J.shape[0] - J.shape[1]
    nan = {k: float("nan") for k in INTRINSICS}
    if dof <= 0:
        return nan, float("nan")
    try:
        cov = np.linalg.inv(J.T @ J) * (ssr / dof)
    except np.linalg.LinAlgError:
        return nan, float("nan")
    d = np.sqrt(np.clip(np.diag(cov)[: len(free)], 0, None))
    std = dict(nan)
    std.update({INTRINSICS[i]: float(d[j]) for j, i in enumerate(free)})
    for k in fixed:
        std[k] = 0.0
    corr = math.nan
    if 5 in free and cov[0, 0] > 0:
        j = free.index(5)
        if cov[j, j] > 0:
            corr = float(cov[0, j] / math.sqrt(cov[0, 0] * cov[j, j]))
    return std, corr


def distortion_flags(model: str) -> int:
    """``cv2.omnidir`` flags that hold the distortion terms ``model`` does not leave free at 0."""
    import cv2

    om = cv2.omnidir
    fix = {"k1": om.CALIB_FIX_K1, "k2": om.CALIB_FIX_K2, "p1": om.CALIB_FIX_P1, "p2": om.CALIB_FIX_P2}
    try:
        free = DISTORTION_MODELS[model]
    except KeyError:
        raise ValueError(f"distortion model {model!r}: expected one of auto, "
                         f"{', '.join(DISTORTION_MODELS)}") from None
    return sum(f for k, f in fix.items() if k not in free)


def _chi2_sf(x: float, q: int) -> float:
    """P(X > x) for X chi-square distributed with an even number ``q`` of degrees of freedom."""
    if q % 2 or q <= 0:
        raise ValueError(f"expected an even number of degrees of freedom, got {q}")
    if not x > 0:
        return 1.0
    h, term, total = 0.5 * x, 1.0, 1.0
    for k in range(1, q // 2):
        term *= h / k
        total += term
    return min(1.0, math.exp(-h) * total)


@dataclass
class _Fit:
    """One solution: intrinsics, the poses of ``used`` and the re-projection errors of their corners."""

    K: np.ndarray
    xi: np.ndarray
    D: np.ndarray
    rvecs: list
    tvecs: list
    used: list[View]
    errs: list[np.ndarray]

    @property
    def ssr(self) -> float:
        return float(sum(np.sum(e**2) for e in self.errs))

    @property
    def n(self) -> int:
        return int(sum(len(e) for e in self.errs))

    @property
    def rms(self) -> float:
        return math.sqrt(self.ssr / self.n)


def _solve(views: list[View], size, flags: int, guess=None) -> tuple[_Fit, np.ndarray]:
    """cv2.omnidir.calibrate on ``views``: the solution and the indices of the views it used."""
    _, K, xi, D, rvecs, tvecs, idx = _fit(views, size, flags, guess)
    used = [views[i] for i in idx]
    errs = [_residuals(v, rvecs[k], tvecs[k], K, xi, D) for k, v in enumerate(used)]
    return _Fit(K, xi, D, rvecs, tvecs, used, errs), idx


@dataclass
class ModelFit:
    """One distortion model fitted to the final corners (``distortion="auto"``): ``free``, its free
    distortion terms; ``rms`` (px); ``lr``: the likelihood-ratio statistic of the full model against it
    (the fall of the sum of squared errors over the noise variance; chi-square with ``q`` degrees of
    freedom when the terms are not needed) and its ``p`` value; ``gain``: the share by which the full
    model's RMS is lower; ``chosen``: the model chosen (the first one the full model does not beat,
    or the full one when it beats them all); ``camera`` and ``std`` (standard errors) of this fit;
    ``failed``: why it could not be fitted; ``corr_xi_fx``: the correlation of its xi and fx."""

    model: str
    free: tuple[str, ...]
    rms: float
    lr: float
    q: int
    p: float
    gain: float
    chosen: bool
    camera: UnifiedCamera | None
    std: dict[str, float]
    failed: str = ""
    corr_xi_fx: float = math.nan


def _camera_of(fit: _Fit, size) -> UnifiedCamera:
    xi_v = float(np.ravel(fit.xi)[0])
    Dv = [float(x) for x in np.ravel(fit.D)]
    if xi_v < 0:
        raise CalibrationFailed(f"the fit gave xi = {xi_v:.4f} < 0 (not a central catadioptric camera; more "
                                "views of the board over the whole annulus may help)")
    try:
        return UnifiedCamera(xi=xi_v, fx=float(fit.K[0, 0]), fy=float(fit.K[1, 1]), skew=float(fit.K[0, 1]),
                             cx=float(fit.K[0, 2]), cy=float(fit.K[1, 2]), k1=Dv[0], k2=Dv[1], p1=Dv[2],
                             p2=Dv[3], width=size[0], height=size[1])
    except ValueError as exc:
        raise CalibrationFailed(f"the fit gave an unusable camera: {exc}") from None


def _fixed(flags: int, model: str) -> tuple[str, ...]:
    import cv2

    out = tuple(k for k in ("k1", "k2", "p1", "p2") if k not in DISTORTION_MODELS[model])
    return (("xi",) if flags & cv2.omnidir.CALIB_FIX_XI else ()) + out


def _compare_models(full: _Fit, size, flags: int, progress=None) -> tuple[str, list[ModelFit], dict]:
    """The simpler distortion models on the corners of ``full``, in :data:`DISTORTION_MODELS`' order,
    each from ``full``'s solution with the terms it holds set to 0, until one is not beaten: the full
    model beats a simpler one when it is better by a likelihood-ratio test at :data:`MODEL_ALPHA` *and*
    has an RMS at least :data:`MODEL_MIN_GAIN` lower. Returns (the chosen model, a :class:`ModelFit` for
    each model tried and the full one, the fits by model)."""
    n_views = len(full.used)
    fits: dict[str, _Fit] = {"full": full}
    n_xi = 0 if "xi" in _fixed(flags, "full") else 1
    dof = 2 * full.n - (5 + n_xi + 4 + 6 * n_views)  # residuals less the full model's parameters
    s2 = full.ssr / dof if dof > 0 else math.nan
    full_std, full_corr = _std_errors(full.used, full.rvecs, full.tvecs, full.K, full.xi, full.D,
                                      full.ssr, _fixed(flags, "full"))
    rows: list[ModelFit] = []
    chosen = "full"
    for model, free in DISTORTION_MODELS.items():
        if model == "full":
            break
        q = 4 - len(free)
        nan = math.nan
        if progress:
            progress(f"comparing: distortion {model} ({', '.join(free) or 'no terms'} free)")
        D0 = np.array(full.D, np.float64).reshape(1, 4).copy()
        for j, k in enumerate(("k1", "k2", "p1", "p2")):
            if k not in free:
                D0[0, j] = 0.0
        try:
            fit, idx = _solve(full.used, size, flags | distortion_flags(model), (full.K, full.xi, D0))
            if len(idx) != n_views:
                raise CalibrationFailed("OpenCV's initialisation left views out")
            cam = _camera_of(fit, size)
        except CalibrationFailed as exc:
            rows.append(ModelFit(model, free, nan, nan, q, nan, nan, False, None, {}, failed=str(exc)))
            continue
        std, corr = _std_errors(fit.used, fit.rvecs, fit.tvecs, fit.K, fit.xi, fit.D, fit.ssr,
                                _fixed(flags, model))
        if math.isfinite(s2) and s2 > 0:
            lr = max(0.0, (fit.ssr - full.ssr) / s2)
            p = _chi2_sf(lr, q)
            gain = max(0.0, 1.0 - full.rms / fit.rms) if fit.rms > 0 else 0.0
        else:  # too few corners to tell the models apart: the simpler one
            lr, p, gain = nan, 1.0, 0.0
        good_enough = not (p < MODEL_ALPHA and gain >= MODEL_MIN_GAIN)
        rows.append(ModelFit(model, free, fit.rms, lr, q, p, gain, good_enough, cam, std, corr_xi_fx=corr))
        fits[model] = fit
        if good_enough:
            chosen = model
            break
    rows.append(ModelFit("full", DISTORTION_MODELS["full"], full.rms, 0.0, 0, 1.0, 0.0, chosen == "full",
                         _camera_of(full, size), full_std, corr_xi_fx=full_corr))
    return chosen, rows, fits


def p_text(p: float) -> str:
    """A p value for people: "p = 0.87" (two digits), "p < 1e-16" below that."""
    return "p n/a" if not math.isfinite(p) else (f"p = {p:.2g}" if p >= 1e-16 else "p < 1e-16")


def _model_note(chosen: str, rows: list[ModelFit]) -> str:
    """One line: which distortion model the corners support and why."""
    by = {r.model: r for r in rows}
    full = by["full"]
    if chosen == "full":
        worse = [f"{r.model}: {r.failed}" if r.failed else
                 f"{r.model}: RMS {100 * (r.rms / full.rms - 1):.1f} % higher, {p_text(r.p)}"
                 for r in rows if r.model != "full"]
        return ("distortion: full (k1, k2, p1, p2 free): every simpler model fits these corners "
                f"significantly worse ({'; '.join(worse)})")
    r = by[chosen]
    held = [k for k in ("k1", "k2", "p1", "p2") if k not in r.free]
    vals = ", ".join(f"{k} {getattr(full.camera, k):.2g} ± {full.std.get(k, math.nan):.2g}" for k in held)
    free = f" ({', '.join(r.free)} free)" if r.free else ""
    return (f"distortion: {chosen}{free}: {', '.join(held)} are not supported by these corners; with them "
            f"free the RMS is only {100 * r.gain:.2f} % lower (likelihood ratio {r.lr:.1f} for {r.q} terms, "
            f"{p_text(r.p)}) and they are {vals}: fitted with them at 0 (--distortion full keeps them)")


def calibrate(views: list[View], image_size: tuple[int, int], *, reject: bool = True, flags: int = 0,
              distortion: str = "auto", progress=None) -> Calibration:
    """Fit Mei's model (``cv2.omnidir.calibrate``: fx, fy, skew, cx, cy, xi, k1, k2, p1, p2; ``flags`` as
    OpenCV's, e.g. ``cv2.omnidir.CALIB_FIX_XI``, but not the distortion terms') to ``views``; then, with
    ``reject``, up to :data:`MAX_ROUNDS` times: drop outliers and fit again from the last solution.

    ``distortion``: which of the radial-tangential terms are free (:data:`DISTORTION_MODELS`), or
    ``"auto"``: the outlier rounds with all of them free, then the simpler models on the corners kept,
    and the simplest that the data do not reject (:func:`_compare_models`; ``Calibration.models`` and
    ``model_note`` say how they compared). The terms matter for xi: radial distortion (k1) and xi
    trade off almost exactly (xi + d, gamma (1 + d/2), k1 = d/2 image the sphere alike), so with k1
    free xi is not determined; held at 0 it is.

    Outliers: the threshold is :data:`CORNER_SIGMAS` robust standard deviations of the re-projection
    errors (the median error / 1.1774: the median length of a 2-D Gaussian error is 1.1774 sigma;
    robust, so that gross outliers cannot hide by inflating the RMS), at least :data:`CORNER_FLOOR` px.
    Each round drops the corners beyond both the threshold and half the largest error (the worst first:
    a few gross corners drag their view's pose, and the view's good corners would look bad too); a view
    that has lost more than :data:`VIEW_OUTLIER_SHARE` of its corners, or keeps fewer than 4, is dropped
    whole, and so is one that OpenCV's initialisation leaves out. It stops when no error is beyond the
    threshold, and never goes below :data:`MIN_VIEWS` views. ``progress(text)`` is told each fit."""
    import cv2

    om = cv2.omnidir
    if flags & (om.CALIB_FIX_K1 | om.CALIB_FIX_K2 | om.CALIB_FIX_P1 | om.CALIB_FIX_P2):
        raise ValueError("give the distortion terms with distortion=, not with flags")
    if distortion != "auto":
        distortion_flags(distortion)  # a known model
    if len(views) < MIN_VIEWS:
        raise CalibrationFailed(f"{len(views)} view(s) with a board; at least {MIN_VIEWS} are needed")
    first_model = "full" if distortion == "auto" else distortion
    fit_flags = flags | distortion_flags(first_model)
    size = (int(image_size[0]), int(image_size[1]))
    active = [View(v.name, v.image_points.copy(), v.object_points.copy(), v.ids.copy(), v.source)
              for v in views]
    why: dict[str, str] = {}
    lost: dict[str, int] = {}
    dropped: list[str] = []
    given = {v.name: len(v.image_points) for v in views}
    guess = None
    first_rms = float("nan")
    rounds = 0
    while True:
        if progress:
            progress(f"fitting {len(active)} views, {sum(len(v.image_points) for v in active)} corners")
        fit, idx = _solve(active, size, fit_flags, guess)
        if math.isnan(first_rms):
            first_rms = fit.rms
        in_fit = set(idx.tolist())
        for i, v in enumerate(active):
            if i not in in_fit:
                why[v.name] = "view dropped: left out by OpenCV's initialisation"
                dropped.append(f"{v.name}: {why[v.name]}")
        used, errs = fit.used, fit.errs
        if not reject:
            break
        alle = np.concatenate(errs)
        thr = max(CORNER_SIGMAS * float(np.median(alle)) / 1.1774, CORNER_FLOOR)
        cut = max(thr, 0.5 * float(alle.max()))
        if alle.max() <= thr and len(used) == len(active):
            break
        if rounds >= MAX_ROUNDS:
            dropped.append(f"stopped after {MAX_ROUNDS} rounds with errors up to {float(alle.max()):.2f} px "
                           f"(threshold {thr:.2f} px)")
            break
        new: list[View] = []
        for v, e in zip(used, errs, strict=True):
            bad = e > cut
            if not bad.any():
                new.append(v)
                continue
            lost[v.name] = lost.get(v.name, 0) + int(bad.sum())
            keep = ~bad
            if lost[v.name] > VIEW_OUTLIER_SHARE * given[v.name] or keep.sum() < 4:
                why[v.name] = (f"view dropped: {lost[v.name]} of its {given[v.name]} corners beyond "
                               f"{thr:.2f} px")
                dropped.append(f"{v.name}: {why[v.name]} (view RMS {float(np.sqrt(np.mean(e**2))):.2f} px)")
                continue
            worst = ", ".join(f"{float(x):.2f}" for x in np.sort(e[bad])[::-1][:3])
            dropped.append(f"{v.name}: {int(bad.sum())} corner(s) dropped beyond {cut:.2f} px ({worst} px)")
            why[v.name] = f"{lost[v.name]} corner(s) dropped as outliers"
            new.append(View(v.name, v.image_points[keep], v.object_points[keep], v.ids[keep], v.source))
        if len(new) < MIN_VIEWS:
            dropped.append(f"outliers would leave {len(new)} views (< {MIN_VIEWS}): kept the last fit")
            break
        active = new
        guess = (fit.K, fit.xi, fit.D)
        rounds += 1
    model, models, note = first_model, [], ""
    if distortion == "auto":
        model, models, fits = _compare_models(fit, size, flags, progress)
        note = _model_note(model, models)
        fit = fits[model]
    errs_by = {v.name: e for v, e in zip(fit.used, fit.errs, strict=True)}
    results = []
    for v in views:
        e = errs_by.get(v.name)
        results.append(ViewResult(v.name, given[v.name], 0 if e is None else len(e),
                                  float("nan") if e is None else float(np.sqrt(np.mean(e**2))), v.source,
                                  why.get(v.name, "")))
    std, corr = _std_errors(fit.used, fit.rvecs, fit.tvecs, fit.K, fit.xi, fit.D, fit.ssr,
                            _fixed(flags, model))
    cam = _camera_of(fit, size)
    return Calibration(camera=cam, rms=fit.rms, first_rms=first_rms, views=results, std=std,
                       corr_xi_gamma=corr, rvecs=[np.ravel(r).astype(float) for r in fit.rvecs],
                       tvecs=[np.ravel(t).astype(float) for t in fit.tvecs], used_views=fit.used,
                       dropped=dropped, rounds=rounds, corners_used=fit.n, corners_given=sum(given.values()),
                       image_size=size, distortion=model, xi_fixed=bool(flags & om.CALIB_FIX_XI),
                       models=models, model_note=note)


# ---------------------------------------------------------------------------------------------- checks
def coverage(points: np.ndarray, cx: float, cy: float, r_min: float, r_max: float,
             rings: int = COVERAGE_RINGS, sectors: int = COVERAGE_SECTORS) -> np.ndarray:
    """Corner counts (rings, sectors) over the annulus ``r_min..r_max`` about ``(cx, cy)``: rings of
    equal width (ring 0 innermost), sectors of equal angle (sector 0 from the +u axis, towards +v)."""
    p = np.asarray(points, np.float64).reshape(-1, 2)
    r = np.hypot(p[:, 0] - cx, p[:, 1] - cy)
    a = np.mod(np.arctan2(p[:, 1] - cy, p[:, 0] - cx), 2 * math.pi)
    ok = (r >= r_min) & (r <= r_max)
    ri = np.clip(((r[ok] - r_min) / (r_max - r_min) * rings).astype(int), 0, rings - 1)
    si = np.clip((a[ok] / (2 * math.pi) * sectors).astype(int), 0, sectors - 1)
    counts = np.zeros((rings, sectors), int)
    np.add.at(counts, (ri, si), 1)
    return counts


#: Plausible ranges of the parameters, (name, low, high): a value outside is reported "at a bound".
#: ``xi``: 0 is a pinhole, 1 a parabolic mirror, fisheye lenses reach 2-4; the principal point lies in
#: the image's central half; pixels are square within 10 %; lens distortion of a catadioptric camera
#: is small.
BOUNDS = (
    ("xi", 0.01, 5.0),
    ("fy/fx", 0.9, 1.1),
    ("skew/fx", -0.01, 0.01),
    ("cx/width", 0.25, 0.75),
    ("cy/height", 0.25, 0.75),
    ("k1", -1.0, 1.0),
    ("k2", -1.0, 1.0),
    ("p1", -0.05, 0.05),
    ("p2", -0.05, 0.05),
)


@dataclass
class Checks:
    """What :func:`check_calibration` measured and the warnings it gives (one line each)."""

    lift_max_px: float  #: largest |project(lift(p)) - p| over the corners that lift
    lift_failed: int  #: corners that do not lift (outside the valid annulus)
    opencv_max_px: float  #: largest difference between this project's projection and OpenCV's
    coverage: float  #: share of the annulus' cells with at least one corner
    coverage_rings: list[float]  #: the same per ring, innermost first
    counts: np.ndarray  #: corners per cell (rings, sectors)
    at_bound: list[str]
    warnings: list[str]


def check_calibration(cal: Calibration, camera: UnifiedCamera | None = None,
                      min_coverage: float = COVERAGE_WARN) -> Checks:
    """Check ``cal`` (its camera, or ``camera``: the same with its annulus): lift every used corner and
    re-project it; project every board point with this project's model and with OpenCV's; count corners
    over the annulus (:func:`coverage`); compare the parameters with :data:`BOUNDS` and their standard
    errors with their values."""
    import cv2

    cam = camera or cal.camera
    pts = np.vstack([v.image_points for v in cal.used_views])
    rays, ok = cam.lift(pts)
    back, okb = cam.project(rays[ok])
    good = okb
    lift_max = float(np.max(np.linalg.norm(back[good] - pts[ok][good], axis=1))) if good.any() else math.nan
    lift_failed = int((~ok).sum() + (~okb).sum())
    worst = 0.0
    K, D = cal.camera.K, cal.camera.distortion.reshape(1, 4)
    for v, rv, tv in zip(cal.used_views, cal.rvecs, cal.tvecs, strict=True):
        ref, _ = cv2.omnidir.projectPoints(_contig(v.object_points, 3), rv.reshape(3, 1), tv.reshape(3, 1), K,
                                           float(cal.camera.xi), np.ascontiguousarray(D))
        R, _ = cv2.Rodrigues(rv.reshape(3, 1))
        X = v.object_points @ R.T + tv.reshape(1, 3)
        mine, _ = cal.camera.project(X)
        worst = max(worst, float(np.nanmax(np.linalg.norm(mine - ref.reshape(-1, 2), axis=1))))
    r_min = cam.r_min
    if math.isfinite(cam.r_max):
        r_max = cam.r_max
    else:  # no annulus known: the largest circle about the principal point inside the image
        r_max = min(cam.cx, cam.cy, cam.width - 1 - cam.cx, cam.height - 1 - cam.cy)
    counts = coverage(pts, cam.cx, cam.cy, r_min, r_max)
    share = float(np.mean(counts > 0))
    ring_share = [float(np.mean(row > 0)) for row in counts]
    warnings: list[str] = []
    if share < min_coverage:
        warnings.append(f"the corners cover {100 * share:.0f} % of the annulus (less than "
                        f"{100 * min_coverage:.0f} %): add views of the board where the coverage picture is "
                        "empty")
    for i, s in enumerate(ring_share):
        if s == 0:
            where = "inner" if i == 0 else ("outer" if i == len(ring_share) - 1 else "middle")
            warnings.append(f"no corners in the {where} ring {i + 1} of {len(ring_share)} of the annulus: "
                            "the model is extrapolated there")
    c = cal.camera
    values = {"xi": c.xi, "fy/fx": c.fy / c.fx, "skew/fx": c.skew / c.fx, "cx/width": c.cx / c.width,
              "cy/height": c.cy / c.height, "k1": c.k1, "k2": c.k2, "p1": c.p1, "p2": c.p2}
    at_bound = []
    for name, lo, hi in BOUNDS:
        v = values[name]
        if not lo < v < hi:
            at_bound.append(name)
            warnings.append(f"{name} = {v:.4g} is at or beyond a bound of its plausible range "
                            f"[{lo:g}, {hi:g}]")
    sx = cal.std.get("xi", math.nan)
    if math.isfinite(sx) and sx > XI_STD_WARN:
        warnings.append(f"xi is not determined by these corners (standard error {sx:.3f}, correlation with "
                        f"fx {cal.corr_xi_gamma:+.4f}): with radial distortion free, xi, fx and k1 trade off "
                        "almost exactly (more of the annulus does not fix that); the projection itself is "
                        "still determined. If the lens has negligible distortion use --distortion none (or "
                        "tangential); for a parabolic mirror with a telecentric lens --parabolic (xi = 1)")
    if lift_failed:
        warnings.append(f"{lift_failed} corner(s) do not lift back to a ray (outside the valid annulus)")
    return Checks(lift_max_px=lift_max, lift_failed=lift_failed, opencv_max_px=worst, coverage=share,
                  coverage_rings=ring_share, counts=counts, at_bound=at_bound, warnings=warnings)
