"""The fake omnicamera: renders what the configured parabolic-mirror camera sees from a true pose.

Each pixel's ray is traced physically, not through any camera-model code: the orthographic camera
sends a ray parallel to the mirror axis through the point ``(x_m, y_m) = a·(x_n, y_n)`` of the mirror's
image plane (``(x_n, y_n)`` the undistorted normalised pixel, ``K`` and radial-tangential distortion
from the camera YAML); the ray meets the paraboloid ``z + a/2 = (x² + y²)/(2a)`` and is reflected about
its normal. The reflected line passes through the mirror focus (checked at construction,
:attr:`OmniRenderer.central_error`), so scene intersections are computed from the focus.

Frames: mirror frame M (paraboloid axis z, up) → body (REP 103) by ``b = Rz(yaw)·(X, −Y, Z)``, which is
the camera YAML's ``R_body_camera = Rz(yaw)·diag(1, −1, −1)`` applied to the sphere frame (Xs, Ys, Zs)
= (X, Y, −Z). The focus is ``mounting.height`` m above the floor. Poses ``(x, y, θ)`` are in the world
frame of the paper (m, rad). Pixel coordinates: OpenCV's (column, row), pixel centres at integers.

Speed: the per-pixel rays are fixed per camera, so they are computed once (valid annulus only, sorted
by body azimuth). A frame rotates the horizontal ray directions by θ, intersects the room in closed
form over all pixels and each object over the contiguous range of pixels inside its azimuth window,
then samples the scene's texture atlas with one ``cv2.remap``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from robot_driver.safe_yaml import load_yaml
from sim_hw.scene import Board, Box, Cylinder, Scene

_F = np.float32


class CameraConfigError(ValueError):
    """The camera YAML is unusable for the renderer; the message names the file and the field."""


@dataclass(frozen=True)
class MirrorCamera:
    """A paraboloidal-mirror camera read from the project's camera YAML (pixels, metres, radians)."""

    fx: float
    fy: float
    skew: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float]  #: k1 k2 p1 p2
    width: int
    height: int
    r_min: float  #: px around (cx, cy)
    r_max: float  #: px around (cx, cy)
    yaw: float  #: rad, mounting yaw
    mount_height: float  #: m, mirror focus above the floor
    a: float  #: m, mirror parameter
    source: str = "<camera>"

    @classmethod
    def from_yaml(cls, obj: dict | str | Path) -> MirrorCamera:
        """From a mapping or a YAML file in the project's camera format (``model: unified``, ``xi: 1``)."""
        if isinstance(obj, dict):
            d, src = obj, "<camera dict>"
        else:
            src = str(obj)
            try:
                d = load_yaml(Path(obj))
            except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
                raise CameraConfigError(f"{src}: cannot read the camera YAML: {exc}") from exc
        if not isinstance(d, dict):
            raise CameraConfigError(f"{src}: expected a mapping of camera fields, got {type(d).__name__}")

        def num(key: str, default: float | None = None, sub: dict | None = None, where: str = "") -> float:
            m = d if sub is None else sub
            name = f"{where}{key}"
            if key not in m:
                if default is None:
                    raise CameraConfigError(f"{src}: field {name!r} is missing")
                return float(default)
            v = m[key]
            try:
                ok = not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(float(v))
            except OverflowError:
                ok = False
            if not ok:
                raise CameraConfigError(f"{src}: field {name!r}: expected a finite number, got {str(v)[:40]}")
            return float(v)

        model = d.get("model", "unified")
        if model != "unified":
            raise CameraConfigError(f"{src}: field 'model': the renderer needs 'unified', got {model!r}")
        xi = num("xi")
        if abs(xi - 1.0) > 1e-9:
            raise CameraConfigError(
                f"{src}: field 'xi': the renderer traces a parabolic mirror (xi = 1), got {xi!r}"
            )
        dist = d.get("distortion", [0.0, 0.0, 0.0, 0.0])
        dist_ok = isinstance(dist, list | tuple) and len(dist) == 4
        for e in dist if dist_ok else ():
            try:
                dist_ok &= not isinstance(e, bool) and isinstance(e, int | float) and math.isfinite(float(e))
            except OverflowError:
                dist_ok = False
        if not dist_ok:
            raise CameraConfigError(
                f"{src}: field 'distortion': expected [k1, k2, p1, p2] (finite numbers), got {str(dist)[:80]}"
            )
        w, h = d.get("width"), d.get("height")
        for key, v in (("width", w), ("height", h)):
            if isinstance(v, bool) or not isinstance(v, int) or not 0 < v <= 16384:
                raise CameraConfigError(
                    f"{src}: field {key!r}: expected a positive integer up to 16384 (px), got {str(v)[:40]}"
                )
        ann = d.get("valid_annulus")
        if not isinstance(ann, dict):
            raise CameraConfigError(
                f"{src}: field 'valid_annulus': expected {{r_min, r_max}} (px), got {ann!r}"
            )
        mnt = d.get("mounting")
        if not isinstance(mnt, dict):
            raise CameraConfigError(
                f"{src}: field 'mounting': expected {{yaw, height}} (rad, m), got {mnt!r}"
            )
        mir = d.get("mirror") or {"type": "paraboloid", "a": 0.0334}
        if not isinstance(mir, dict) or mir.get("type", "paraboloid") != "paraboloid":
            raise CameraConfigError(f"{src}: field 'mirror': expected {{type: paraboloid, a}}, got {mir!r}")
        cam = cls(
            fx=num("fx"),
            fy=num("fy"),
            skew=num("skew", 0.0),
            cx=num("cx"),
            cy=num("cy"),
            dist=tuple(float(e) for e in dist),
            width=w,
            height=h,
            r_min=num("r_min", sub=ann, where="valid_annulus."),
            r_max=num("r_max", sub=ann, where="valid_annulus."),
            yaw=num("yaw", 0.0, sub=mnt, where="mounting."),
            mount_height=num("height", sub=mnt, where="mounting."),
            a=num("a", 0.0334, sub=mir, where="mirror."),
            source=src,
        )
        for key in ("fx", "fy", "a", "mount_height"):
            if getattr(cam, key) <= 0:
                raise CameraConfigError(f"{src}: field {key!r} must be > 0, got {getattr(cam, key)!r}")
        if not 0 <= cam.r_min < cam.r_max:
            raise CameraConfigError(f"{src}: field 'valid_annulus': need 0 <= r_min < r_max, got {ann!r}")
        return cam

    # the lens: normalised coordinates <-> pixels (radial-tangential distortion, skew)

    def distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k1, k2, p1, p2 = self.dist
        r2 = x * x + y * y
        rad = 1 + k1 * r2 + k2 * r2 * r2
        return (
            x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y,
        )

    def undistort(self, xd: np.ndarray, yd: np.ndarray, iters: int = 30) -> tuple[np.ndarray, np.ndarray]:
        """Invert :meth:`distort` by fixed-point iteration (exact when the distortion is zero)."""
        if not any(self.dist):
            return xd.copy(), yd.copy()
        x, y = xd.copy(), yd.copy()
        k1, k2, p1, p2 = self.dist
        for _ in range(iters):
            r2 = x * x + y * y
            rad = 1 + k1 * r2 + k2 * r2 * r2
            x = (xd - (2 * p1 * x * y + p2 * (r2 + 2 * x * x))) / rad
            y = (yd - (p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)) / rad
        return x, y


def _reflect(x_m: np.ndarray, y_m: np.ndarray, a: float) -> tuple[np.ndarray, ...]:
    """Component form of :func:`reflect_off_paraboloid`: (px, py, pz, dx, dy, dz)."""
    z_m = (x_m * x_m + y_m * y_m) / (2 * a) - a / 2
    # surface normal: the gradient of (x² + y²)/(2a) − a/2 − z
    nx, ny, nz = x_m / a, y_m / a, -1.0
    nn = nx * nx + ny * ny + nz * nz
    # incoming ray d0 = (0, 0, 1) (the orthographic camera looks up the mirror axis);
    # reflected d = d0 − 2 (d0·n) n / |n|²
    f = -2.0 * nz / nn
    dx, dy, dz = f * nx, f * ny, 1.0 + f * nz
    norm = np.sqrt(dx * dx + dy * dy + dz * dz)
    return x_m, y_m, z_m, dx / norm, dy / norm, dz / norm


def reflect_off_paraboloid(x_m: np.ndarray, y_m: np.ndarray, a: float) -> tuple[np.ndarray, np.ndarray]:
    """Trace orthographic camera rays (direction +z, at mirror-plane points (x_m, y_m), m) off the
    paraboloid ``z + a/2 = (x² + y²)/(2a)``. Returns the mirror points (N, 3) and the unit reflected
    directions (N, 3), mirror frame."""
    px, py, pz, dx, dy, dz = _reflect(np.asarray(x_m, float), np.asarray(y_m, float), a)
    return np.stack([px, py, pz], axis=-1), np.stack([dx, dy, dz], axis=-1)


class OmniRenderer:
    """Renders grey-level (H, W) uint8 frames of ``scene`` seen by ``camera`` from a pose.

    ``camera``: a :class:`MirrorCamera`, a camera-YAML mapping or a path. Image effects (all
    deterministic in ``seed`` and the frame index): ``noise_std`` (grey levels, Gaussian),
    ``blur_sigma`` (px, Gaussian), ``exposure`` (gain), ``exposure_jitter`` (std of a per-frame gain
    factor). Pixels outside the valid annulus are 0.
    """

    def __init__(
        self,
        camera: MirrorCamera | dict | str | Path,
        scene: Scene,
        *,
        noise_std: float = 0.0,
        blur_sigma: float = 0.0,
        exposure: float = 1.0,
        exposure_jitter: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.camera = camera if isinstance(camera, MirrorCamera) else MirrorCamera.from_yaml(camera)
        if scene.mip_atlas is None:
            raise ValueError(
                f"OmniRenderer: scene {scene.source} was built without textures (textures=False)"
            )
        self.scene = scene
        for name, v in (
            ("noise_std", noise_std),
            ("blur_sigma", blur_sigma),
            ("exposure_jitter", exposure_jitter),
        ):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"OmniRenderer: {name} must be a finite number >= 0, got {v!r}")
        if not (math.isfinite(exposure) and exposure > 0):
            raise ValueError(f"OmniRenderer: exposure must be > 0, got {exposure!r}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"OmniRenderer: seed must be a non-negative integer, got {seed!r}")
        self.noise_std, self.blur_sigma = float(noise_std), float(blur_sigma)
        self.exposure, self.exposure_jitter, self.seed = float(exposure), float(exposure_jitter), int(seed)
        cam = self.camera
        self._precompute_rays()
        self._precompute_static()
        if self.noise_std > 0:
            rng = np.random.default_rng([self.seed, 0x5EED])
            n = cam.width * cam.height
            # two banks of N(0, σ²/2) in 1/16 grey levels; a frame adds windows of both at independent
            # random offsets, so its noise is not a shifted copy of another frame's
            sd = 16.0 * self.noise_std / math.sqrt(2.0)
            self._noise_banks = [
                np.clip(np.round(rng.normal(0.0, sd, n + self._BANK)), -16000, 16000).astype(np.int16)
                for _ in range(2)
            ]

    CHUNK = 32768  #: rays per chunk of work in :meth:`render` (a multiple of 1024)
    _BANK = 1 << 18  #: spare length of the noise banks (offsets are drawn in [0, _BANK))

    def for_scene(self, scene: Scene) -> OmniRenderer:
        """The same camera and image effects in another scene, reusing the per-pixel rays."""
        import copy

        if scene.mip_atlas is None:
            raise ValueError(
                f"OmniRenderer: scene {scene.source} was built without textures (textures=False)"
            )
        other = copy.copy(self)
        other.scene = scene
        other._precompute_static()
        return other

    # -- per camera -------------------------------------------------------------------------

    def _precompute_rays(self) -> None:
        cam = self.camera
        vv, uu = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64)
        r = np.hypot(uu - cam.cx, vv - cam.cy)
        self.valid_mask = (r >= cam.r_min) & (r <= cam.r_max)
        yd = (vv - cam.cy) / cam.fy
        xd = (uu - cam.cx - cam.skew * yd) / cam.fx
        xn, yn = cam.undistort(xd, yd)
        idx = np.flatnonzero(self.valid_mask)
        px, py, pz, dx, dy, dz = _reflect(cam.a * xn.ravel()[idx], cam.a * yn.ravel()[idx], cam.a)
        # angular size of each pixel (rad): the angle between the rays through its left and right edges
        # and through its top and bottom edges (equal for the conformal paraboloid without distortion)
        uf, vf = uu.ravel()[idx], vv.ravel()[idx]
        omega = np.zeros(len(idx))
        for du, dv in ((0.5, 0.0), (0.0, 0.5)):
            ends = []
            for sgn in (-1.0, 1.0):
                yd_ = (vf + sgn * dv - cam.cy) / cam.fy
                xd_ = (uf + sgn * du - cam.cx - cam.skew * yd_) / cam.fx
                xn_, yn_ = cam.undistort(xd_, yd_)
                ends.append(_reflect(cam.a * xn_, cam.a * yn_, cam.a)[3:])
            cosang = ends[0][0] * ends[1][0] + ends[0][1] * ends[1][1] + ends[0][2] * ends[1][2]
            omega = np.maximum(omega, np.arccos(np.clip(cosang, -1.0, 1.0)))
        # the reflected line passes through the focus: distance of the focus from it (m)
        along = px * dx + py * dy + pz * dz
        off = np.sqrt((px - along * dx) ** 2 + (py - along * dy) ** 2 + (pz - along * dz) ** 2)
        self.central_error = float(off.max()) if len(idx) else 0.0
        d = (dx, dy, dz)
        cy_, sy_ = math.cos(cam.yaw), math.sin(cam.yaw)
        bx0, by0, bz = d[0], -d[1], d[2]  # mirror frame -> body before the mounting yaw
        bx, by = cy_ * bx0 - sy_ * by0, sy_ * bx0 + cy_ * by0
        hn = np.maximum(np.hypot(bx, by), 1e-12)  # the nadir itself (r_min = 0) gets any azimuth
        alpha = np.arctan2(by, bx)
        order = np.argsort(alpha, kind="stable")
        self._pix = idx[order].astype(np.int64)  #: flat pixel index of each sorted ray
        self._omega = omega[order]  #: angular pixel size (rad)
        self._alpha = alpha[order]  #: body azimuth (rad), ascending
        with np.errstate(divide="ignore", invalid="ignore"):
            self._cb = (bx / hn)[order].astype(_F)
            self._sb = (by / hn)[order].astype(_F)
            k = (bz / hn)[order]
            self._k = k.astype(_F)  #: tan(elevation)
            self._ik = (1.0 / k).astype(_F)
        n = len(idx)
        self._n = n

    def _precompute_static(self) -> None:
        """Floor/ceiling distances and atlas offsets depend only on the pixel (and the fixed height)."""
        sc, h = self.scene, self.camera.mount_height
        rm, tx = sc.room, sc.texel
        if not 0 < h < rm.height:
            raise CameraConfigError(
                f"{self.camera.source}: field 'mounting.height' = {h} m is not inside the room's height "
                f"{rm.height} m ({sc.source})"
            )
        k = self._k.astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            rho = np.where(k > 0, (rm.height - h) / k, np.where(k < 0, -h / k, np.inf))
        self._rho_fc = rho.astype(_F)
        # texture footprint per metre of horizontal distance, in texels: a pixel of angular size Ω seen
        # at distance dist on a surface inclined by i spans dist·Ω/cos(i); dist = ρ·sqrt(1 + k²)
        self._S = ((1.0 + k * k) * self._omega / tx).astype(_F)
        with np.errstate(divide="ignore", invalid="ignore"):
            self._q_fc = np.minimum(rho * (1.0 + k * k) * self._omega / (tx * np.abs(k)), 1e6).astype(_F)
        up = k > 0
        fl, ce = sc.regions["floor"], sc.regions["ceiling"]
        self._fc_col0 = np.where(up, ce.col0, fl.col0).astype(_F) - _F(rm.x0 / tx + 0.5)
        self._fc_row0 = np.where(up, ce.row0, fl.row0).astype(_F) - _F(rm.y0 / tx + 0.5)
        self._img = np.zeros(self.camera.width * self.camera.height, np.uint8)

    # -- per frame --------------------------------------------------------------------------

    def _trace(
        self,
        ox: float,
        oy: float,
        ca: np.ndarray,
        sa: np.ndarray,
        k: np.ndarray,
        ik: np.ndarray,
        rho_fc: np.ndarray,
        fc_col0: np.ndarray,
        fc_row0: np.ndarray,
        windows: list[list[slice]] | None,
        S: np.ndarray | None = None,
        q_fc: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """Nearest hit of rays from (ox, oy, h) with world horizontal directions (ca, sa) and slope k.
        ``windows``: per object (boxes, then cylinders), the index ranges of the rays that may hit it
        (None: all rays). Returns (rho (m, horizontal distance), atlas column, atlas row, texture
        footprint (texels) or None when ``S`` is None) per ray."""
        sc, h = self.scene, self.camera.mount_height
        rm, tx = sc.room, sc.texel
        itx = _F(1.0 / tx)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            ic = _F(1.0) / ca
            is_ = _F(1.0) / sa
            rx = np.maximum(ic * _F(rm.x1 - ox), ic * _F(rm.x0 - ox))
            ry = np.maximum(is_ * _F(rm.y1 - oy), is_ * _F(rm.y0 - oy))
        isx = rx < ry
        rw = np.where(isx, rx, ry)
        W, D = rm.x1 - rm.x0, rm.y1 - rm.y0
        # perimeter coordinate (m): south y=y0 [0, W), east x=x1 [W, W+D), north, west
        tc = rw * ca
        ts = rw * sa
        east = ca > 0
        north = sa > 0
        p_x = np.where(east, ts + _F(W - rm.y0 + oy), _F(2 * W + D + rm.y1 - oy) - ts)
        p_y = np.where(north, _F(W + D + rm.x1 - ox) - tc, tc + _F(ox - rm.x0))
        p = np.where(isx, p_x, p_y)
        walls = sc.regions["walls"]
        col = p * itx + _F(walls.col0 - 0.5)
        row = (rw * k) * _F(-1.0 / tx) + _F(walls.row0 - 0.5 + (rm.height - h) / tx)
        fc = rho_fc < rw
        with np.errstate(invalid="ignore"):
            fcol = (rho_fc * ca) * itx + (fc_col0 + _F(ox / tx))
            frow = (rho_fc * sa) * itx + (fc_row0 + _F(oy / tx))
        np.copyto(col, fcol, where=fc)
        np.copyto(row, frow, where=fc)
        rho = np.minimum(rw, rho_fc)
        q = None
        if S is not None:
            with np.errstate(divide="ignore", over="ignore"):
                q = (rw * S) / np.abs(np.where(isx, ca, sa))
            np.copyto(q, q_fc, where=fc)
        for j, obj in enumerate([*sc.boxes, *sc.cylinders]):
            for sl in [slice(None)] if windows is None else windows[j]:
                if isinstance(obj, Box):
                    self._hit_box(j, obj, ox, oy, h, sl, ca, sa, ic, is_, k, ik, rho, col, row, S, q)
                else:
                    self._hit_cylinder(
                        j - len(sc.boxes), obj, ox, oy, h, sl, ca, sa, k, ik, rho, col, row, S, q
                    )
        return rho, col, row, q

    def _windows(self, obj: Box | Cylinder, ox: float, oy: float, theta: float) -> list[tuple[int, int]]:
        """Index ranges [i0, i1) of the (body-azimuth-sorted) rays that can see ``obj`` from (ox, oy)."""
        alpha = self._alpha
        everything = [(0, len(alpha))]
        if isinstance(obj, Box):
            if obj.x0 <= ox <= obj.x1 and obj.y0 <= oy <= obj.y1:
                return everything
            phis = [math.atan2(y - oy, x - ox) for x in (obj.x0, obj.x1) for y in (obj.y0, obj.y1)]
            half = 0.0
        else:
            dist = math.hypot(obj.cx - ox, obj.cy - oy)
            if dist <= obj.r * 1.0001:
                return everything
            phis = [math.atan2(obj.cy - oy, obj.cx - ox)]
            half = math.asin(obj.r / dist)
        p0 = phis[0]
        rel = [math.remainder(p - p0, 2 * math.pi) for p in phis]
        margin = 2e-3
        lo = p0 + min(rel) - half - margin - theta
        hi = p0 + max(rel) + half + margin - theta
        width = hi - lo
        lo = math.remainder(lo, 2 * math.pi)
        hi = lo + width
        out = []
        ranges = [(lo, hi)] if hi <= math.pi else [(lo, math.pi), (-math.pi, hi - 2 * math.pi)]
        for a0, a1 in ranges:
            i0, i1 = np.searchsorted(alpha, [a0, a1])
            if i1 > i0:
                out.append((int(i0), int(i1)))
        return out

    def _hit_box(self, j, b: Box, ox, oy, h, sl, ca, sa, ic, is_, k, ik, rho, col, row, S, q) -> None:
        sc, tx = self.scene, self.scene.texel
        c, s, kk, icc, iss, ikk = ca[sl], sa[sl], k[sl], ic[sl], is_[sl], ik[sl]
        with np.errstate(invalid="ignore", over="ignore"):
            ax, bx = icc * _F(b.x0 - ox), icc * _F(b.x1 - ox)
            ay, by = iss * _F(b.y0 - oy), iss * _F(b.y1 - oy)
            az, bz = ikk * _F(b.z0 - h), ikk * _F(b.z1 - h)
        txn, tyn, tzn = np.minimum(ax, bx), np.minimum(ay, by), np.minimum(az, bz)
        far = np.minimum(np.minimum(np.maximum(ax, bx), np.maximum(ay, by)), np.maximum(az, bz))
        near = np.maximum(np.maximum(txn, tyn), tzn)
        r = rho[sl]
        hit = (near <= far) & (near > 0) & (near < r)
        if not hit.any():
            return
        ii = np.flatnonzero(hit)
        nr = near[ii]
        ci, si, ki = c[ii], s[ii], kk[ii]
        X = _F(ox) + nr * ci
        Y = _F(oy) + nr * si
        Z = _F(h) + nr * ki
        cap = nr == tzn[ii]
        xface = (nr == txn[ii]) & ~cap
        wx, wy = b.x1 - b.x0, b.y1 - b.y0
        side_s = np.where(
            xface,
            np.where(ci > 0, _F(2 * wx + wy + b.y1) - Y, Y + _F(wx - b.y0)),
            np.where(si > 0, X - _F(b.x0), _F(wx + wy + b.x1) - X),
        )
        side, top, bot = (sc.regions[f"box{j}.{n}"] for n in ("side", "top", "bottom"))
        ccol = side.col0 - 0.5 + side_s / tx
        crow = side.row0 - 0.5 + (b.z1 - Z) / tx
        is_top = ki < 0
        capc = np.where(is_top, top.col0, bot.col0) - 0.5 + (X - b.x0) / tx
        capr = np.where(is_top, top.row0, bot.row0) - 0.5 + (Y - b.y0) / tx
        r[ii] = nr
        col[sl][ii] = np.where(cap, capc, ccol)
        row[sl][ii] = np.where(cap, capr, crow)
        if q is not None:
            den = np.where(cap, ki, np.where(xface, ci, si))
            with np.errstate(divide="ignore", over="ignore"):
                q[sl][ii] = nr * S[sl][ii] / np.abs(den)

    def _hit_cylinder(self, j, cy: Cylinder, ox, oy, h, sl, ca, sa, k, ik, rho, col, row, S, q) -> None:
        sc, tx = self.scene, self.scene.texel
        c, s, kk, ikk = ca[sl], sa[sl], k[sl], ik[sl]
        dx, dy = _F(ox - cy.cx), _F(oy - cy.cy)
        b = dx * c + dy * s
        disc = b * b - _F(dx * dx + dy * dy - cy.r * cy.r)
        with np.errstate(invalid="ignore"):
            rs = -b - np.sqrt(disc)
        zs = _F(h) + rs * kk
        near = np.where((disc >= 0) & (rs > 0) & (zs >= cy.z0) & (zs <= cy.z1), rs, _F(np.inf))
        capz = cy.z1 if h > cy.z1 else (cy.z0 if h < cy.z0 else None)
        capped = np.zeros(near.shape, bool)
        if capz is not None:
            with np.errstate(invalid="ignore", over="ignore"):
                rt = ikk * _F(capz - h)
            inside = ((dx + rt * c) ** 2 + (dy + rt * s) ** 2 <= cy.r * cy.r) & (rt > 0) & (rt < near)
            near = np.where(inside, rt, near)
            capped = inside
        r = rho[sl]
        hit = near < r
        if not hit.any():
            return
        ii = np.flatnonzero(hit)
        nr = near[ii]
        ci, si, ki = c[ii], s[ii], kk[ii]
        X = _F(ox) + nr * ci
        Y = _F(oy) + nr * si
        Z = _F(h) + nr * ki
        side = sc.regions[f"cyl{j}.side"]
        nx, ny = (X - _F(cy.cx)) / _F(cy.r), (Y - _F(cy.cy)) / _F(cy.r)
        phi = np.mod(np.arctan2(ny, nx), _F(2 * np.pi))
        ccol = side.col0 - 0.5 + cy.r * phi / tx
        crow = side.row0 - 0.5 + (cy.z1 - Z) / tx
        den = ci * nx + si * ny
        if capz is not None:
            cap = sc.regions[f"cyl{j}.top" if capz == cy.z1 else f"cyl{j}.bottom"]
            cc = capped[ii]
            ccol = np.where(cc, cap.col0 - 0.5 + (X - cy.cx + cy.r) / tx, ccol)
            crow = np.where(cc, cap.row0 - 0.5 + (Y - cy.cy + cy.r) / tx, crow)
            den = np.where(cc, ki, den)
        r[ii] = nr
        col[sl][ii] = ccol
        row[sl][ii] = crow
        if q is not None:
            with np.errstate(divide="ignore", over="ignore"):
                q[sl][ii] = nr * S[sl][ii] / np.abs(den)

    def render(
        self, pose: tuple[float, float, float], frame_index: int = 0, *, bgr: bool = False
    ) -> np.ndarray:
        """The image seen from ``pose`` = (x, y, θ) (m, m, rad, world frame): (H, W) uint8, or
        (H, W, 3) BGR (grey in three channels) if ``bgr``. Noise and exposure jitter are a
        deterministic function of ``(seed, frame_index)``."""
        x, y, th = (float(v) for v in pose)
        if not all(math.isfinite(v) for v in (x, y, th)):
            raise ValueError(f"OmniRenderer.render: pose must be finite (x, y, theta), got {pose!r}")
        if not self.scene.contains_free(x, y):
            raise ValueError(f"OmniRenderer.render: pose {pose!r} is outside the room or inside an object")
        c, s = _F(math.cos(th)), _F(math.sin(th))
        sc = self.scene
        wins = [self._windows(obj, x, y, th) for obj in [*sc.boxes, *sc.cylinders]]
        n = self._n
        vals = np.empty(n, np.uint8)
        # chunks of rays small enough for the CPU caches; rays are sorted by azimuth, so an object's
        # window is a contiguous range in every chunk
        for i0 in range(0, n, self.CHUNK):
            i1 = min(n, i0 + self.CHUNK)
            sl = slice(i0, i1)
            cw = [
                [slice(max(a, i0) - i0, min(b, i1) - i0) for a, b in ws if a < i1 and b > i0] for ws in wins
            ]
            cb, sb = self._cb[sl], self._sb[sl]
            ca = cb * c - sb * s
            sa = sb * c + cb * s
            rho, col, row, q = self._trace(
                x,
                y,
                ca,
                sa,
                self._k[sl],
                self._ik[sl],
                self._rho_fc[sl],
                self._fc_col0[sl],
                self._fc_row0[sl],
                cw,
                self._S[sl],
                self._q_fc[sl],
            )
            vals[sl] = self._sample(col, row, q)
            for board in sc.boards:
                self._shade_board(board, x, y, ca, sa, self._k[sl], self._omega[sl], rho, vals[sl])
        img = self._img.copy()
        img[self._pix] = vals
        img = img.reshape(self.camera.height, self.camera.width)
        img = self._effects(img, frame_index)
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if bgr else img

    def _board_hit(
        self, b: Board, ox: float, oy: float, ca: np.ndarray, sa: np.ndarray, k: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Rays from (ox, oy, h) with world directions (ca, sa, k) (horizontal unit vector, slope)
        against the board's plane: horizontal distance rho (inf where the ray misses the board's
        outline or runs away from its plane), board coordinates (s, t) (m, from inner corner (0, 0))
        and n·d (< 0: the printed front is seen)."""
        R = b.R
        n = R[:, 2]
        o = b.origin
        ca, sa, k = ca.astype(np.float64), sa.astype(np.float64), k.astype(np.float64)
        rel = o - np.array([ox, oy, self.camera.mount_height])
        nd = n[0] * ca + n[1] * sa + n[2] * k
        with np.errstate(divide="ignore", invalid="ignore"):
            rho = float(n @ rel) / nd
        # the hit point relative to inner corner (0, 0)
        px, py, pz = rho * ca - rel[0], rho * sa - rel[1], rho * k - rel[2]
        s = R[0, 0] * px + R[1, 0] * py + R[2, 0] * pz
        t = R[0, 1] * px + R[1, 1] * py + R[2, 1] * pz
        s0, s1, t0, t1 = b.extent
        inside = (rho > 0) & (s >= s0) & (s <= s1) & (t >= t0) & (t <= t1) & np.isfinite(rho)
        return np.where(inside, rho, np.inf), s, t, nd

    def _shade_board(self, b: Board, ox, oy, ca, sa, k, omega, rho, vals) -> None:
        """Paint ``b`` over ``vals`` (uint8, in place) where it is nearer than ``rho`` (updated).

        The checkerboard is shaded analytically: the pattern is a product of two square waves in the
        board coordinates (s, t), each box-filtered over the pixel's footprint on the board (distance ×
        angular pixel size, divided by the root of the cosine of incidence: the isotropic width of the
        same area). A box filter is symmetric, so corners are not displaced; the square waves' filtered
        values are closed-form (differences of their integrals, triangle waves)."""
        hit_rho, s, t, nd = self._board_hit(b, ox, oy, ca, sa, k)
        near = hit_rho < rho
        if not near.any():
            return
        ii = np.flatnonzero(near)
        kk = k[ii].astype(np.float64)
        dist = hit_rho[ii] * np.sqrt(1.0 + kk * kk)
        cos_inc = np.abs(nd[ii]) / np.sqrt(1.0 + kk * kk)
        w = np.maximum(dist * omega[ii] / np.sqrt(np.maximum(cos_inc, 0.02)), 1e-9)
        si, ti = s[ii], t[ii]
        a = b.square

        def tri(u: np.ndarray) -> np.ndarray:  # the integral of the square wave +1 on [0, 1), -1 on [1, 2)
            m = np.mod(u, 2.0)
            return np.where(m < 1.0, m, 2.0 - m)

        def wave(u: np.ndarray) -> np.ndarray:  # box-filtered square wave (period 2a) at u (m)
            return a * (tri((u + 0.5 * w) / a) - tri((u - 0.5 * w) / a)) / w

        def cover(u: np.ndarray, lo: float, hi: float) -> np.ndarray:  # share of the footprint in [lo, hi]
            return np.clip((np.minimum(u + 0.5 * w, hi) - np.maximum(u - 0.5 * w, lo)) / w, 0.0, 1.0)

        # inner corner (0, 0) is the (+s, +t) corner of a black square: the black squares are those where
        # both coordinates have the same sign of the wave shifted by one square
        checker = wave(si + a) * wave(ti + a)  # +1 on black squares
        mid, amp = 0.5 * (b.white + b.black), 0.5 * (b.white - b.black)
        inner = cover(si, -a, b.cols * a) * cover(ti, -a, b.rows * a)
        front = b.white + inner * ((mid - amp * checker) - b.white)
        s0, s1, t0, t1 = b.extent
        on = cover(si, s0, s1) * cover(ti, t0, t1)  # anti-aliased outline against what is behind it
        shade = np.where(nd[ii] < 0, front, float(b.back))
        old = vals[ii].astype(np.float64)
        vals[ii] = np.clip(np.round(old + on * (shade - old)), 0, 255).astype(np.uint8)
        rho[ii] = hit_rho[ii]

    def _sample(self, col: np.ndarray, row: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Trilinear texture lookup: bilinear in the two pyramid levels around log2(footprint), blended."""
        n = len(col)
        npad = -(-n // 1024) * 1024
        L = self.scene.MIP_LEVELS
        R2 = _F(2 * self.scene.atlas.shape[0])
        qq = np.clip(q, _F(1.0), _F(2.0**L * 0.99999))
        bits = qq.view(np.int32)
        lev = (bits >> 23) - 127  # floor(log2 q), 0 .. L-1
        frac = (bits & 0x7FFFFF).astype(_F) * _F(2.0**-23)  # position inside the octave (≈ log2 fraction)
        scale0 = ((127 - lev) << 23).view(_F)  # 2**-lev
        out = []
        for sc_ in (scale0, scale0 * _F(0.5)):
            bc, br = self.scene.black_texel
            mx = np.full(npad, bc, _F)
            my = np.full(npad, br, _F)
            # level-L coordinates: c_L = (c + 0.5)·2**-L − 0.5, r_L = (r + 0.5 − 2R)·2**-L + 2R − 0.5
            mx[:n] = (col + _F(0.5)) * sc_ - _F(0.5)
            my[:n] = (row + (_F(0.5) - R2)) * sc_ + (R2 - _F(0.5))
            v = cv2.remap(
                self.scene.mip_atlas,
                mx.reshape(-1, 1024),
                my.reshape(-1, 1024),
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0,
            )
            out.append(v.reshape(-1)[:n])
        v0 = out[0].astype(_F)
        res = v0 + frac * (out[1].astype(_F) - v0)
        return (res + _F(0.5)).astype(np.uint8)

    def _effects(self, img: np.ndarray, frame_index: int) -> np.ndarray:
        gain = self.exposure
        if self.exposure_jitter > 0:
            rng = np.random.default_rng([self.seed, int(frame_index), 1])
            gain *= float(np.exp(rng.normal(0.0, self.exposure_jitter)))
        if gain != 1.0:
            img = cv2.convertScaleAbs(img, alpha=gain)
        if self.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.blur_sigma)
        if self.noise_std > 0:
            rng = np.random.default_rng([self.seed, int(frame_index), 2])
            o1, o2 = (int(v) for v in rng.integers(0, self._BANK, 2))
            n = img.size
            b1, b2 = self._noise_banks
            acc = (img.reshape(-1).astype(np.int32) << 4) + 8  # 1/16 grey levels, +0.5 for rounding
            acc += b1[o1 : o1 + n]
            acc += b2[o2 : o2 + n]
            acc >>= 4
            img = np.clip(acc, 0, 255).astype(np.uint8).reshape(img.shape)
        if self.blur_sigma > 0 or self.noise_std > 0:
            img[~self.valid_mask] = 0
        return img

    # -- points -----------------------------------------------------------------------------

    def project_landmarks(
        self, pose: tuple[float, float, float], points: Any
    ) -> tuple[np.ndarray, np.ndarray]:
        """The scene's landmark points (or ``points``) seen from ``pose``: see :meth:`project_points`."""
        return self.project_points(pose, self.scene.landmarks if points is None else points)

    def project_points(self, pose: tuple[float, float, float], points: Any) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) of world points (N, 3) (m) seen from ``pose``, traced through the mirror (the
        point on the paraboloid along the focus ray, then orthographic projection and the lens), and a
        visibility mask: inside the valid annulus and not occluded by the scene."""
        cam = self.camera
        P = np.asarray(points, np.float64).reshape(-1, 3)
        x, y, th = (float(v) for v in pose)
        dw = P - np.array([x, y, cam.mount_height])
        c, s = math.cos(th), math.sin(th)
        bx, by = c * dw[:, 0] + s * dw[:, 1], -s * dw[:, 0] + c * dw[:, 1]
        cyw, syw = math.cos(cam.yaw), math.sin(cam.yaw)
        X, Y, Z = cyw * bx + syw * by, -(-syw * bx + cyw * by), dw[:, 2]  # body -> mirror frame
        nrm = np.sqrt(X * X + Y * Y + Z * Z)
        X, Y, Z = X / nrm, Y / nrm, Z / nrm
        # the focus ray λ(X, Y, Z) meets z + a/2 = (x²+y²)/(2a): λ²(1 − Z²) − 2aλZ − a² = 0
        a = cam.a
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = a / (1.0 - Z)
            xn, yn = lam * X / a, lam * Y / a
            xd, yd = cam.distort(xn, yn)
            uv = np.stack([cam.fx * xd + cam.skew * yd + cam.cx, cam.fy * yd + cam.cy], axis=1)
            r = np.hypot(uv[:, 0] - cam.cx, uv[:, 1] - cam.cy)
        vis = np.isfinite(r) & (r >= cam.r_min) & (r <= cam.r_max)
        # occlusion: trace the same world rays through the scene
        hdist = np.hypot(dw[:, 0], dw[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            ca = (dw[:, 0] / hdist).astype(_F)
            sa = (dw[:, 1] / hdist).astype(_F)
            k = (dw[:, 2] / hdist).astype(np.float64)
            rm = self.scene.room
            rfc = np.where(
                k > 0, (rm.height - cam.mount_height) / k, np.where(k < 0, -cam.mount_height / k, np.inf)
            ).astype(_F)
            ik = (1.0 / k).astype(_F)
        zeros = np.zeros(len(P), _F)
        rho, _, _, _ = self._trace(x, y, ca, sa, k.astype(_F), ik, rfc, zeros, zeros, None)
        for board in self.scene.boards:
            rho = np.minimum(rho, self._board_hit(board, x, y, ca, sa, k)[0])
        vis &= rho >= hdist * (1 - 1e-4) - 1e-4
        return uv, vis

    def board_corners(self, pose: tuple[float, float, float], board: Board) -> tuple[np.ndarray, np.ndarray]:
        """The inner corners of ``board`` (row by row, :meth:`Board.corners_world`) seen from ``pose``:
        pixels (N, 2) and a mask, true where the corner is visible (:meth:`project_points`) and the
        board's printed front faces the camera."""
        P = board.corners_world()
        uv, vis = self.project_points(pose, P)
        focus = np.array([pose[0], pose[1], self.camera.mount_height])
        vis &= (focus - P) @ board.R[:, 2] > 0
        return uv, vis


def calibration_boards(
    count: int,
    *,
    cols: int = 8,
    rows: int = 6,
    square: float = 0.04,
    camera_height: float = 0.5,
    distance: tuple[float, float] = (0.35, 0.5),
    seed: int = 0,
) -> Iterator[Board]:
    """An endless, deterministic sequence of checkerboards posed as a person calibrating an omnicamera
    holds them: all around the camera (golden-angle azimuths), from the floor below it to above its
    horizon (elevations cycling over -43°, -23°, -3° and +14° seen from the focus), at ``distance`` m
    from the mirror's focus, tilted away from facing it (by up to about 27°) and turned about their
    normal (up to ±29°). The first ``count`` are spread evenly over the azimuths; pass ``count`` = the
    number you intend to keep. Boards may fall outside a room or the valid annulus: keep those that
    :meth:`OmniRenderer.board_corners` sees whole."""
    rng = np.random.default_rng(seed)
    d0, d1 = distance
    k = 0
    while True:
        az = 2.399963 * k + float(rng.uniform(-0.15, 0.15))  # golden angle
        el = (-0.75, -0.4, -0.05, 0.25)[k % 4]
        dist = d0 + (d1 - d0) * ((k * 0.618034 + 0.5 * (k // max(count, 1))) % 1.0)
        c = np.array([dist * math.cos(az) * math.cos(el), dist * math.sin(az) * math.cos(el),
                      camera_height + dist * math.sin(el)])
        side = np.array([-math.sin(az), math.cos(az), 0.0])
        up = np.array([0.0, 0.0, 1.0])
        toward = np.array([0.0, 0.0, camera_height]) + 0.5 * dist * (math.cos(1.7 * k) * side
                                                                     + math.sin(1.7 * k) * up)
        yield Board.facing(cols, rows, square, c, toward, 0.5 * math.sin(2.3 * k), name=f"board{k}")
        k += 1


def render_calibration_views(
    renderer: OmniRenderer,
    count: int,
    *,
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
    max_tries: int = 2000,
    **board_kw: Any,
) -> list[tuple[Board, np.ndarray, np.ndarray]]:
    """``count`` rendered views of single checkerboards from :func:`calibration_boards`, each seen
    whole from ``pose``: ``(board, image, corners)`` with the true pixels of the inner corners (row by
    row). Frame ``i`` gets frame index ``i`` (its own noise)."""
    out: list[tuple[Board, np.ndarray, np.ndarray]] = []
    gen = calibration_boards(count, camera_height=renderer.camera.mount_height, **board_kw)
    for _ in range(max_tries):
        if len(out) >= count:
            break
        b = next(gen)
        try:
            r = renderer.for_scene(renderer.scene.with_boards([b]))
        except ValueError:  # outside the room (SceneConfigError)
            continue
        uv, vis = r.board_corners(pose, b)
        if not vis.all():
            continue
        out.append((b, r.render(pose, frame_index=len(out)), uv))
    if len(out) < count:
        raise ValueError(f"render_calibration_views: only {len(out)} of {count} boards are seen whole")
    return out
