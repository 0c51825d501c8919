"""The valid annulus of a catadioptric image: the mirror's outer rim and the central blind spot.

A central catadioptric image is a ring: outside the mirror's rim the camera sees the mirror's housing
(dark, featureless), and at the centre it sees itself (the camera, or the robot below it) reflected in
the mirror: a blind spot. Both boundaries are circles about one centre (the mirror's axis), which for
a well-aligned camera is the principal point.

Method (:func:`find_annulus`):

1. levels: ``dark`` = the 5th percentile of the blurred image, ``bright`` = the 75th; a pixel is
   *content* when brighter than ``dark + 0.25 (bright - dark)``;
2. a first centre: the centroid of the content pixels (the blind spot is a hole in it, so a centred
   hole does not move it);
3. the image in polar coordinates about the centre (``cv2.warpPolar``, 1 px per radius step, 0.5° per
   azimuth); along each azimuth the content mask is closed over ``gap`` px (dark patches of the scene
   inside the ring are not boundaries); the innermost content pixel is an *inner* edge, the outermost
   one (when the ray leaves the mirror before the image border) an *outer* edge;
4. sub-pixel: each edge moves to where its profile crosses the level half-way between the means of the
   few pixels inside and outside it;
5. circles: each set of edge points gets a least-squares circle, points beyond 3 robust deviations
   (boards, dark objects touching the rim) are dropped and the circle fitted again; then both circles
   are fitted with one common centre;
6. steps 3-5 repeat about the new centre (twice), so the polar sampling is centred on the ring.

The result carries both radii, both separate centres (their distance says whether the blind spot and
the rim are concentric), the common centre, the fit residuals and the share of azimuths that gave an
edge. ``r_min = r_inner + margin`` and ``r_max = r_outer - margin`` keep the valid annulus off the
boundary pixels (which mix both sides); :func:`radii_about` gives the radii about another centre (the
calibrated principal point) that keep the annulus inside the detected ring.

Pure: arrays in, numbers out (numpy and OpenCV only).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["Annulus", "AnnulusError", "find_annulus", "radii_about"]


class AnnulusError(ValueError):
    """No ring could be found in the image (the message says what was missing)."""


@dataclass(frozen=True)
class Annulus:
    """A detected ring (pixels, OpenCV's convention: pixel centres at integers).

    ``cx, cy``: the common centre; ``r_inner``, ``r_outer``: the radii of the blind spot's edge and of
    the rim about it; ``inner_centre``, ``outer_centre``: the centres of the two circles fitted
    separately; ``inner_rms``, ``outer_rms``: residuals of the edge points about their circle (px);
    ``inner_support``, ``outer_support``: share of azimuths whose edge was used (0..1; a rim outside the
    image has little support); ``margin``: px kept off each boundary in ``r_min`` / ``r_max``.
    """

    cx: float
    cy: float
    r_inner: float
    r_outer: float
    inner_centre: tuple[float, float]
    outer_centre: tuple[float, float]
    inner_rms: float
    outer_rms: float
    inner_support: float
    outer_support: float
    margin: float = 2.0

    @property
    def r_min(self) -> float:
        """The valid annulus' inner radius about (cx, cy): the blind spot plus the margin."""
        return self.r_inner + self.margin

    @property
    def r_max(self) -> float:
        """The valid annulus' outer radius about (cx, cy): the rim minus the margin."""
        return self.r_outer - self.margin

    @property
    def concentricity(self) -> float:
        """Distance (px) between the separately fitted centres of the blind spot and the rim."""
        return math.dist(self.inner_centre, self.outer_centre)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(r_min=self.r_min, r_max=self.r_max, concentricity=self.concentricity)
        return d


def radii_about(annulus: Annulus, cx: float, cy: float) -> tuple[float, float]:
    """``(r_min, r_max)`` about another centre ``(cx, cy)`` (the calibrated principal point) such that
    the annulus stays inside the detected ring: a circle about a centre ``d`` px away from the ring's
    must grow by ``d`` to clear the blind spot and shrink by ``d`` to stay inside the rim. Raises
    :class:`AnnulusError` when nothing is left."""
    d = math.hypot(cx - annulus.cx, cy - annulus.cy)
    r_min, r_max = annulus.r_min + d, annulus.r_max - d
    if not r_max > r_min:
        raise AnnulusError(f"the centre ({cx:.1f}, {cy:.1f}) is {d:.1f} px from the ring's centre "
                           f"({annulus.cx:.1f}, {annulus.cy:.1f}): no annulus about it stays inside the "
                           f"ring {annulus.r_min:.1f}..{annulus.r_max:.1f} px")
    return r_min, r_max


def _gray(image: np.ndarray) -> np.ndarray:
    import cv2

    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2GRAY)
    if img.ndim != 2 or img.size == 0:
        raise AnnulusError(f"expected an H x W or H x W x 3 image, got shape {np.shape(image)}")
    if img.dtype != np.uint8:
        img = cv2.normalize(img.astype(np.float32), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return img


def _fit_circle(pts: np.ndarray) -> tuple[float, float, float]:
    """Algebraic least-squares circle (Kasa) through points (N, 2): (cx, cy, r)."""
    x, y = pts[:, 0], pts[:, 1]
    A = np.column_stack([x, y, np.ones_like(x)])
    b = x * x + y * y
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    return float(cx), float(cy), float(math.sqrt(max(sol[2] + cx * cx + cy * cy, 0.0)))


def _robust_circle(pts: np.ndarray, rounds: int = 3) -> tuple[float, float, float, np.ndarray]:
    """Circle with outlier trimming (3 robust deviations, at least 0.5 px): cx, cy, r, inlier mask."""
    keep = np.ones(len(pts), bool)
    cx = cy = r = float("nan")
    for _ in range(rounds):
        if keep.sum() < 8:
            break
        cx, cy, r = _fit_circle(pts[keep])
        res = np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) - r
        mad = 1.4826 * float(np.median(np.abs(res[keep])))
        new = np.abs(res) <= max(3.0 * mad, 0.5)
        if np.array_equal(new, keep):
            break
        keep = new
    return cx, cy, r, keep


def _concentric(inner: np.ndarray, outer: np.ndarray) -> tuple[float, float, float, float]:
    """One centre, two radii, least squares over both point sets (Gauss-Newton from the Kasa fits)."""
    ci = _fit_circle(inner)
    co = _fit_circle(outer)
    ni, no = len(inner), len(outer)
    w = np.array([ni, no], float)
    c = (w[0] * np.array(ci[:2]) + w[1] * np.array(co[:2])) / w.sum()
    ri, ro = ci[2], co[2]
    pts = np.vstack([inner, outer])
    which = np.r_[np.zeros(ni, int), np.ones(no, int)]
    for _ in range(20):
        d = pts - c
        dist = np.hypot(d[:, 0], d[:, 1])
        rr = np.where(which == 0, ri, ro)
        res = dist - rr
        J = np.zeros((len(pts), 4))
        J[:, 0] = -d[:, 0] / dist
        J[:, 1] = -d[:, 1] / dist
        J[:, 2] = -(which == 0).astype(float)
        J[:, 3] = -(which == 1).astype(float)
        step, *_ = np.linalg.lstsq(J, -res, rcond=None)
        c = c + step[:2]
        ri, ro = ri + step[2], ro + step[3]
        if np.abs(step).max() < 1e-6:
            break
    return float(c[0]), float(c[1]), float(ri), float(ro)


def _edges(gray: np.ndarray, centre: tuple[float, float], thresh: float, gap: int, n_az: int):
    """Inner and outer edge points (pixel coordinates) along ``n_az`` azimuths about ``centre``."""
    import cv2

    h, w = gray.shape
    cx, cy = centre
    rmax = int(math.ceil(max(math.hypot(x - cx, y - cy) for x in (0, w - 1) for y in (0, h - 1)))) + 2
    flags = cv2.WARP_POLAR_LINEAR + cv2.INTER_LINEAR + cv2.WARP_FILL_OUTLIERS
    polar = cv2.warpPolar(gray.astype(np.float32), (rmax, n_az), (cx, cy), rmax, flags)
    inside = cv2.warpPolar(np.ones_like(gray, np.float32), (rmax, n_az), (cx, cy), rmax, flags) > 0.999
    # the polar image's column r is radius r * rmax / rmax = r px (one px per column)
    content = (polar > thresh) & inside
    # close gaps shorter than `gap` px along each azimuth (dark patches of the scene are not edges)
    k = np.ones((1, 2 * (gap // 2) + 1), np.uint8)
    closed = cv2.morphologyEx(content.astype(np.uint8), cv2.MORPH_CLOSE, k).astype(bool) & inside
    # the longest run of content along each azimuth is the ring there (the first of equal ones); rows
    # with fewer than `gap` content pixels give no edge
    pad = np.zeros((n_az, rmax + 2), np.int8)
    pad[:, 1:-1] = closed
    step = np.diff(pad, axis=1)
    sr, sc = np.nonzero(step == 1)  # run starts (row-major: the runs of a row in order)
    er, ec = np.nonzero(step == -1)  # one past each run's end, in the same order
    length = ec - sc
    order = np.lexsort((sc, -length, sr))  # by row, longest first, then innermost
    rows, first = np.unique(sr[order], return_index=True)
    pick = order[first]
    r0, r1 = sc[pick], ec[pick] - 1
    ok = closed[rows].sum(axis=1) >= gap
    rows, r0, r1 = rows[ok], r0[ok], r1[ok]
    ang = rows * (2 * math.pi / n_az)
    # inner edge: content starts at r0 after a dark run from the centre (not at r = 0)
    sel = r0 > 2
    ei = _subpixel(polar[rows[sel]], r0[sel] - 0.5, inside[rows[sel]], +1)
    # outer edge: content ends at r1 and the ray goes on inside the image for a few px
    sel_o = (r1 + 4 < rmax) & inside[rows, np.minimum(r1 + 4, rmax - 1)]
    eo = _subpixel(polar[rows[sel_o]], r1[sel_o] + 0.5, inside[rows[sel_o]], -1)

    def points(e: np.ndarray, a: np.ndarray) -> np.ndarray:
        good = np.isfinite(e)
        return np.column_stack([cx + e[good] * np.cos(a[good]), cy + e[good] * np.sin(a[good])])

    return points(ei, ang[sel]), points(eo, ang[sel_o])


def _subpixel(prof: np.ndarray, r_edge: np.ndarray, inside: np.ndarray, direction: int, half: int = 4
              ) -> np.ndarray:
    """Where each profile (a row of ``prof``) crosses the level half-way between its means just before
    and after its edge ``r_edge`` (``direction`` +1: dark -> content with growing radius; -1: content ->
    dark); NaN where the window leaves the profile or the image, or nothing crosses."""
    m, n = prof.shape if prof.ndim == 2 else (0, 0)
    out = np.full(m, np.nan)
    if m == 0:
        return out
    e = np.rint(r_edge - 0.5 if direction > 0 else r_edge + 0.5).astype(int)
    lo = e - half - 2
    width = 2 * half + 5
    ok = (lo >= 0) & (lo + width <= n)
    idx = np.clip(lo[:, None] + np.arange(width)[None, :], 0, n - 1)
    rows = np.arange(m)[:, None]
    seg = prof[rows, idx].astype(np.float64)
    ok &= inside[rows, idx].all(axis=1)
    before = seg[:, :half].mean(axis=1)  # radii below the edge
    after = seg[:, -half:].mean(axis=1)  # radii above it
    level = 0.5 * (before + after)
    s = np.sign(seg - level[:, None])
    cross = s[:, :-1] * s[:, 1:] <= 0
    ok &= cross.any(axis=1)
    # the crossing nearest the coarse edge (the first of equally near ones)
    dist = np.abs(lo[:, None] + np.arange(width - 1)[None, :] + 0.5 - np.asarray(r_edge)[:, None])
    j = np.argmin(np.where(cross, dist, np.inf), axis=1)
    a = seg[np.arange(m), j]
    b = seg[np.arange(m), j + 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(b == a, 0.5, (level - a) / (b - a))
    res = lo + j + np.clip(t, 0.0, 1.0)
    out[ok] = res[ok]
    return out


def find_annulus(image: np.ndarray, *, centre: tuple[float, float] | None = None, margin: float = 2.0,
                 gap: int = 25, n_az: int = 720) -> Annulus:
    """The mirror's rim, the central blind spot and their common centre in one image (see the module
    docstring). ``centre``: a first guess (default: the centroid of the bright pixels). Raises
    :class:`AnnulusError` when the image has no dark outside or no blind spot to find."""
    import cv2

    gray = _gray(image)
    blur = cv2.GaussianBlur(gray, (0, 0), 1.0).astype(np.float32)
    dark, bright = (float(v) for v in np.percentile(blur, [5, 75]))
    if bright - dark < 8:
        raise AnnulusError(f"the image has no contrast between the ring and its outside (grey levels "
                           f"{dark:.0f}..{bright:.0f})")
    thresh = dark + 0.25 * (bright - dark)
    if centre is None:
        m = cv2.moments((blur > thresh).astype(np.uint8), binaryImage=True)
        if m["m00"] < 100:
            raise AnnulusError("the image has almost no bright pixels: no mirror image to find")
        centre = (m["m10"] / m["m00"], m["m01"] / m["m00"])
    c = (float(centre[0]), float(centre[1]))
    result = None
    for _ in range(3):
        inner, outer = _edges(blur, c, thresh, gap, n_az)
        if len(inner) < 0.25 * n_az:
            raise AnnulusError(f"no central blind spot: a dark disc about ({c[0]:.0f}, {c[1]:.0f}) was seen "
                               f"along {len(inner)} of {n_az} azimuths")
        if len(outer) < 0.1 * n_az:
            raise AnnulusError(f"no mirror rim: the ring's outer edge was seen along {len(outer)} of {n_az} "
                               "azimuths (does the mirror image end inside the picture?)")
        icx, icy, ir, ik = _robust_circle(inner)
        ocx, ocy, orr, ok_ = _robust_circle(outer)
        cx, cy, ri, ro = _concentric(inner[ik], outer[ok_])
        res_i = np.hypot(inner[ik, 0] - icx, inner[ik, 1] - icy) - ir
        res_o = np.hypot(outer[ok_, 0] - ocx, outer[ok_, 1] - ocy) - orr
        result = Annulus(cx=cx, cy=cy, r_inner=ri, r_outer=ro, inner_centre=(icx, icy),
                         outer_centre=(ocx, ocy), inner_rms=float(np.sqrt(np.mean(res_i**2))),
                         outer_rms=float(np.sqrt(np.mean(res_o**2))),
                         inner_support=float(ik.sum() / n_az), outer_support=float(ok_.sum() / n_az),
                         margin=float(margin))
        moved = math.hypot(cx - c[0], cy - c[1])
        c = (cx, cy)
        if moved < 0.05:
            break
    assert result is not None
    if not result.r_max > result.r_min:
        raise AnnulusError(f"the blind spot ({result.r_inner:.1f} px) is not inside the rim "
                           f"({result.r_outer:.1f} px)")
    return result
