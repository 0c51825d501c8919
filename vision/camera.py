"""Central catadioptric cameras: the unified (Mei sphere) model, its mounting on the robot, calibration files.

Frames
------
* CAMERA (sphere) frame: Mei's. A unit ray ``(Xs, Ys, Zs)`` projects to the normalised image point
  ``(Xs, Ys) / (Zs + xi)``, then radial-tangential distortion ``(k1, k2, p1, p2)``, then
  ``u = fx * xd + skew * yd + cx``, ``v = fy * yd + cy`` (pixels; OpenCV's ``camera_matrix`` layout).
* BODY frame: the robot's, REP 103 (x forward, y left, z up). ``ray_body = R_body_camera @ ray_camera`` with
  ``R_body_camera = Rz(yaw) @ diag(1, -1, -1)``: the camera z axis points DOWN along the vertical mirror axis,
  so the nadir (the robot itself) is at the image centre and, for ``xi = 1``, the horizon is the circle of
  radius ``gamma = fx`` around ``(cx, cy)``.

Nothing here divides by a ray's z: rays may point anywhere on the sphere (a parabolic mirror sees above its
horizon, i.e. camera ``z < 0``).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "CalibrationError",
    "Mirror",
    "Mounting",
    "UnifiedCamera",
    "load_calibration",
    "save_calibration",
]


class CalibrationError(ValueError):
    """A calibration file is missing, unreadable, or has a missing / malformed field (named in the text)."""


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Mounting:
    """Fixed camera-to-body mounting.

    ``yaw`` (rad): rotation of the camera about the vertical axis, counter-clockwise seen from above.
    ``height`` (m): height of the mirror's focus (the single viewpoint) above the floor.
    """

    yaw: float = 0.0
    height: float = 0.5

    @property
    def R_body_camera(self) -> np.ndarray:  # noqa: N802 (the name is the math)
        """3x3 rotation, camera (sphere) frame -> body frame: ``Rz(yaw) @ diag(1, -1, -1)``."""
        return _rz(self.yaw) @ np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class Mirror:
    """The physical mirror (optional; for renderers). ``type`` "paraboloid": ``z + a/2 = (x^2 + y^2)/(2a)``,
    ``a`` in metres (the paper's experiment: 0.0334)."""

    type: str = "paraboloid"
    a: float = 0.0334


def _as_rays(rays: Any, name: str = "rays") -> np.ndarray:
    r = np.asarray(rays, dtype=np.float64)
    if r.ndim == 1 and r.shape[0] == 3:
        r = r[None, :]
    if r.ndim != 2 or r.shape[1] != 3:
        raise ValueError(f"{name}: expected an array of shape (N, 3), got shape {np.shape(rays)}")
    return r


def _as_pixels(pixels: Any, name: str = "pixels") -> np.ndarray:
    p = np.asarray(pixels, dtype=np.float64)
    if p.ndim == 1 and p.shape[0] == 2:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"{name}: expected an array of shape (N, 2), got shape {np.shape(pixels)}")
    return p


@dataclass(frozen=True)
class UnifiedCamera:
    """The unified (Mei sphere) camera model with radial-tangential distortion and a valid annulus.

    Parameters (pixels unless stated): ``xi`` (dimensionless, mirror parameter; 1 for a parabola with an
    orthographic camera), ``fx, fy, skew, cx, cy`` (the generalised camera matrix
    ``[[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``), ``k1, k2, p1, p2`` (radial-tangential distortion of the
    normalised point), ``width, height`` (image size; 0 = unknown, no bound check), ``r_min, r_max``: the
    valid annulus of radii around ``(cx, cy)`` (``r_max = inf``: no outer bound), ``mounting`` on the robot,
    ``mirror`` (optional physical mirror).
    """

    xi: float
    fx: float
    fy: float
    skew: float = 0.0
    cx: float = 0.0
    cy: float = 0.0
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    width: int = 0
    height: int = 0
    r_min: float = 0.0
    r_max: float = math.inf
    mounting: Mounting = field(default_factory=Mounting)
    mirror: Mirror | None = None

    def __post_init__(self) -> None:
        for name in ("xi", "fx", "fy", "skew", "cx", "cy", "k1", "k2", "p1", "p2", "r_min"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(float(v)):
                raise ValueError(f"UnifiedCamera.{name}: expected a finite number, got {v!r}")
        if self.xi < 0:
            raise ValueError(f"UnifiedCamera.xi: expected >= 0, got {self.xi}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"UnifiedCamera.fx/fy: expected > 0, got fx={self.fx}, fy={self.fy}")
        if self.width < 0 or self.height < 0:
            raise ValueError(f"UnifiedCamera.width/height: expected >= 0, got {self.width}x{self.height}")
        if not (0 <= self.r_min < self.r_max):
            raise ValueError(f"UnifiedCamera.r_min/r_max: expected 0 <= r_min < r_max, got {self.r_min}, "
                             f"{self.r_max}")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def paraboloid(
        cls,
        a: float,
        f: float,
        cx: float,
        cy: float,
        width: int,
        height: int,
        *,
        f_y: float | None = None,
        skew: float = 0.0,
        r_min: float = 0.0,
        r_max: float = math.inf,
        mounting: Mounting | None = None,
    ) -> UnifiedCamera:
        """The paper's camera: parabolic mirror ``z + a/2 = (x^2 + y^2)/(2a)`` (``a`` in m) seen by an
        orthographic camera of scale ``f`` (px per metre on the mirror's image plane; ``f_y`` if the pixels
        are not square). It is the unified model with ``xi = 1``, ``fx = f * a``, ``fy = f_y * a``; the
        sphere's z axis is the opposite of the paraboloid's (a ray ``(X, Y, Z)`` from the focus, paraboloid
        frame, meets the mirror at ``a / (1 - Z)`` and images at ``f * a * (X, Y) / (1 - Z)``)."""
        if not (a > 0 and f > 0):
            raise ValueError(f"paraboloid: expected a > 0 and f > 0, got a={a}, f={f}")
        fy = f if f_y is None else f_y
        return cls(
            xi=1.0, fx=f * a, fy=fy * a, skew=skew, cx=cx, cy=cy, width=int(width), height=int(height),
            r_min=r_min, r_max=r_max, mounting=mounting or Mounting(), mirror=Mirror("paraboloid", a),
        )

    def with_mounting(self, mounting: Mounting) -> UnifiedCamera:
        """A copy mounted differently."""
        return replace(self, mounting=mounting)

    @property
    def K(self) -> np.ndarray:  # noqa: N802
        """The 3x3 generalised camera matrix (px)."""
        return np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> np.ndarray:
        """``(k1, k2, p1, p2)``."""
        return np.array([self.k1, self.k2, self.p1, self.p2])

    @property
    def has_distortion(self) -> bool:
        return bool(self.k1 or self.k2 or self.p1 or self.p2)

    # ------------------------------------------------------------------ image-plane helpers
    def in_annulus(self, pixels: Any) -> np.ndarray:
        """Bool mask (N,): inside the image (when its size is known) and ``r_min <= |p - c| <= r_max``."""
        p = _as_pixels(pixels)
        du = p[:, 0] - self.cx
        dv = p[:, 1] - self.cy
        r2 = du * du + dv * dv
        ok = np.isfinite(r2) & (r2 >= self.r_min**2)
        if math.isfinite(self.r_max):
            ok &= r2 <= self.r_max**2
        if self.width > 0 and self.height > 0:
            ok &= (p[:, 0] >= -0.5) & (p[:, 0] <= self.width - 0.5)
            ok &= (p[:, 1] >= -0.5) & (p[:, 1] <= self.height - 0.5)
        return ok

    def _distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r2 = x * x + y * y
        radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2
        xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x)
        yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y
        return xd, yd

    def _undistort(self, xd: np.ndarray, yd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Newton iterations on the distortion map (vectorised). Returns x, y and a converged mask."""
        x, y = xd.copy(), yd.copy()
        k1, k2, p1, p2 = self.k1, self.k2, self.p1, self.p2
        for _ in range(20):
            r2 = x * x + y * y
            radial = 1.0 + k1 * r2 + k2 * r2 * r2
            dradial = 2.0 * k1 + 4.0 * k2 * r2  # d radial / d(r2) * 2
            fx_ = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
            fy_ = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
            j11 = radial + x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
            j12 = x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
            j21 = x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
            j22 = radial + y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
            det = j11 * j22 - j12 * j21
            with np.errstate(divide="ignore", invalid="ignore"):
                dx = (j22 * fx_ - j12 * fy_) / det
                dy = (-j21 * fx_ + j11 * fy_) / det
            x = x - dx
            y = y - dy
            if np.all(np.abs(dx) + np.abs(dy) < 1e-15):
                break
        ex, ey = self._distort(x, y)
        ok = np.isfinite(x) & np.isfinite(y) & (np.hypot(ex - xd, ey - yd) < 1e-9 * (1.0 + np.hypot(xd, yd)))
        return x, y, ok

    # ------------------------------------------------------------------ the model
    def lift(self, pixels: Any) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) -> unit rays (N, 3) in the CAMERA (sphere) frame, and a validity mask (N,).

        Invalid: non-finite pixel, outside the image / valid annulus, distortion not invertible, or (for
        ``xi > 1``) outside the image of the sphere. Invalid rows hold NaN."""
        p = _as_pixels(pixels)
        ok = self.in_annulus(p)
        yd = (p[:, 1] - self.cy) / self.fy
        xd = (p[:, 0] - self.cx - self.skew * yd) / self.fx
        if self.has_distortion:
            x, y, conv = self._undistort(xd, yd)
            ok &= conv
        else:
            x, y = xd, yd
        r2 = x * x + y * y
        xi = self.xi
        disc = 1.0 + (1.0 - xi * xi) * r2
        ok &= np.isfinite(disc) & (disc >= 0.0)
        with np.errstate(invalid="ignore"):
            eta = (xi + np.sqrt(np.where(disc >= 0.0, disc, np.nan))) / (r2 + 1.0)
        rays = np.stack([eta * x, eta * y, eta - xi], axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            n = np.linalg.norm(rays, axis=1)
            rays = rays / n[:, None]
        ok &= np.isfinite(n) & (n > 0)
        rays[~ok] = np.nan
        return rays, ok

    def project(self, rays: Any) -> tuple[np.ndarray, np.ndarray]:
        """Rays (N, 3) in the CAMERA (sphere) frame (any length > 0) -> pixels (N, 2), validity mask (N,).

        Valid: the ray is finite and non-zero, lies in the part of the sphere the model maps one-to-one
        (``Zs > -min(xi, 1/xi)``), and its pixel is inside the image and the valid annulus. Pixels are
        computed wherever the formula is defined (NaN elsewhere)."""
        r = _as_rays(rays)
        n = np.linalg.norm(r, axis=1)
        ok = np.isfinite(n) & (n > 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = r / n[:, None]
            xi = self.xi
            zlim = -min(xi, 1.0 / xi) if xi > 0 else 0.0
            ok &= s[:, 2] > zlim
            den = s[:, 2] + xi
            den = np.where(den > 0, den, np.nan)
            x = s[:, 0] / den
            y = s[:, 1] / den
        if self.has_distortion:
            x, y = self._distort(x, y)
        u = self.fx * x + self.skew * y + self.cx
        v = self.fy * y + self.cy
        px = np.stack([u, v], axis=1)
        ok &= np.isfinite(u) & np.isfinite(v)
        ok &= self.in_annulus(px)
        return px, ok

    def lift_body(self, pixels: Any) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) -> unit rays (N, 3) in the robot BODY frame (mounting applied), validity mask."""
        rays, ok = self.lift(pixels)
        return rays @ self.mounting.R_body_camera.T, ok

    def project_body(self, rays_body: Any) -> tuple[np.ndarray, np.ndarray]:
        """Rays (N, 3) in the robot BODY frame -> pixels (N, 2), validity mask (mounting applied)."""
        r = _as_rays(rays_body, "rays_body")
        return self.project(r @ self.mounting.R_body_camera)

    def pixels_per_radian(self, rays: Any) -> np.ndarray:
        """Local image scale (N,) at rays in the CAMERA frame: pixels per radian on the unit sphere, the
        root of the area magnification of the projection (exact for any direction when xi = 1 without
        distortion, a conformal map: ``fx / (1 + z)``). NaN where the ray does not project."""
        r = _as_rays(rays)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = r / np.linalg.norm(r, axis=1, keepdims=True)
            a = np.where(np.abs(s[:, 0:1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
            u = np.cross(s, a)
            u /= np.linalg.norm(u, axis=1, keepdims=True)
            v = np.cross(s, u)
            h = 1e-6
            p0, _ = self.project(s)
            pu, _ = self.project(s + h * u)
            pv, _ = self.project(s + h * v)
            ju, jv = (pu - p0) / h, (pv - p0) / h
            det = np.abs(ju[:, 0] * jv[:, 1] - ju[:, 1] * jv[:, 0])
            return np.sqrt(det)

    def pixels_per_radian_body(self, rays_body: Any) -> np.ndarray:
        """:meth:`pixels_per_radian` for rays in the robot BODY frame."""
        return self.pixels_per_radian(_as_rays(rays_body, "rays_body") @ self.mounting.R_body_camera)

    def to_dict(self) -> dict[str, Any]:
        """The project's YAML layout (see ``load_calibration``)."""
        d: dict[str, Any] = {
            "model": "unified",
            "xi": float(self.xi),
            "fx": float(self.fx),
            "fy": float(self.fy),
            "skew": float(self.skew),
            "cx": float(self.cx),
            "cy": float(self.cy),
            "distortion": [float(self.k1), float(self.k2), float(self.p1), float(self.p2)],
            "width": int(self.width),
            "height": int(self.height),
            "valid_annulus": {"r_min": float(self.r_min),
                              "r_max": float(self.r_max) if math.isfinite(self.r_max) else None},
            "mounting": {"yaw": float(self.mounting.yaw), "height": float(self.mounting.height)},
        }
        if self.mirror is not None:
            d["mirror"] = {"type": self.mirror.type, "a": float(self.mirror.a)}
        return d


# ---------------------------------------------------------------------------------------------- files
def _num(path: Path, where: str, value: Any, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CalibrationError(f"{path}: field {where!r}: expected a number, got {value!r}")
    try:
        v = float(value)
    except OverflowError:
        raise CalibrationError(f"{path}: field {where!r}: expected a finite number, got an integer of "
                               f"{len(str(abs(value)))} digits") from None
    if not math.isfinite(v):
        raise CalibrationError(f"{path}: field {where!r}: expected a finite number, got {value!r}")
    if positive and v <= 0:
        raise CalibrationError(f"{path}: field {where!r}: expected a positive number, got {value!r}")
    if nonneg and v < 0:
        raise CalibrationError(f"{path}: field {where!r}: expected a number >= 0, got {value!r}")
    return v


def _int(path: Path, where: str, value: Any) -> int:
    whole = isinstance(value, int) or (isinstance(value, float) and value.is_integer())
    if isinstance(value, bool) or not whole or not 0 <= value < 2**31:
        shown = f"an integer of {len(str(abs(value)))} digits" if isinstance(value, int) and value >= 2**31 \
            else repr(value)
        raise CalibrationError(f"{path}: field {where!r}: expected a non-negative integer (below 2^31), "
                               f"got {shown}")
    return int(value)


def _req(path: Path, d: dict, key: str, prefix: str = "") -> Any:
    if key not in d or d[key] is None:
        raise CalibrationError(f"{path}: field {prefix + key!r} is missing")
    return d[key]


def _from_project_yaml(path: Path, d: dict) -> UnifiedCamera:
    model = d.get("model")
    if model != "unified":
        raise CalibrationError(f"{path}: field 'model': expected 'unified', got {model!r}")
    xi = _num(path, "xi", _req(path, d, "xi"), nonneg=True)
    fx = _num(path, "fx", _req(path, d, "fx"), positive=True)
    fy = _num(path, "fy", _req(path, d, "fy"), positive=True)
    skew = _num(path, "skew", d.get("skew", 0.0))
    cx = _num(path, "cx", _req(path, d, "cx"))
    cy = _num(path, "cy", _req(path, d, "cy"))
    dist = d.get("distortion", [0.0, 0.0, 0.0, 0.0])
    if not isinstance(dist, (list, tuple)) or len(dist) != 4:
        raise CalibrationError(f"{path}: field 'distortion': expected a list [k1, k2, p1, p2], got {dist!r}")
    k = [_num(path, f"distortion[{i}]", v) for i, v in enumerate(dist)]
    width = _int(path, "width", _req(path, d, "width"))
    height = _int(path, "height", _req(path, d, "height"))
    ann = d.get("valid_annulus")
    ann = {} if ann is None else ann  # absent or empty (null): the whole image; [], 0, false: an error
    if not isinstance(ann, dict):
        raise CalibrationError(f"{path}: field 'valid_annulus': expected a mapping {{r_min, r_max}}, "
                               f"got {ann!r}")
    r_min = _num(path, "valid_annulus.r_min", ann.get("r_min", 0.0), nonneg=True)
    r_max_raw = ann.get("r_max")
    r_max = math.inf if r_max_raw is None else _num(path, "valid_annulus.r_max", r_max_raw, positive=True)
    if r_max <= r_min:
        raise CalibrationError(f"{path}: field 'valid_annulus.r_max': expected > r_min ({r_min}), "
                               f"got {r_max}")
    m = d.get("mounting")
    m = {} if m is None else m
    if not isinstance(m, dict):
        raise CalibrationError(f"{path}: field 'mounting': expected a mapping {{yaw, height}}, got {m!r}")
    mounting = Mounting(yaw=_num(path, "mounting.yaw", m.get("yaw", 0.0)),
                        height=_num(path, "mounting.height", m.get("height", 0.5), nonneg=True))
    mirror = None
    if d.get("mirror") is not None:
        mi = d["mirror"]
        if not isinstance(mi, dict):
            raise CalibrationError(f"{path}: field 'mirror': expected a mapping {{type, a}}, got {mi!r}")
        mtype = mi.get("type")
        if mtype != "paraboloid":
            raise CalibrationError(f"{path}: field 'mirror.type': expected 'paraboloid', got {mtype!r}")
        mirror = Mirror("paraboloid", _num(path, "mirror.a", _req(path, mi, "a", "mirror."), positive=True))
    return UnifiedCamera(xi=xi, fx=fx, fy=fy, skew=skew, cx=cx, cy=cy, k1=k[0], k2=k[1], p1=k[2], p2=k[3],
                         width=width, height=height, r_min=r_min, r_max=r_max, mounting=mounting,
                         mirror=mirror)


def _from_kalibr(path: Path, d: dict, camera: str | None) -> UnifiedCamera:
    if camera is None:
        cams = sorted(k for k, v in d.items() if isinstance(v, dict) and "camera_model" in v)
        if cams:
            camera = cams[0]
    if camera is not None:
        if camera not in d or not isinstance(d[camera], dict):
            raise CalibrationError(f"{path}: camera {camera!r} is missing")
        c, pre = d[camera], f"{camera}."
    else:
        c, pre = d, ""
    model = _req(path, c, "camera_model", pre)
    if model != "omni":
        raise CalibrationError(f"{path}: field {pre + 'camera_model'!r}: expected 'omni', got {model!r}")
    intr = _req(path, c, "intrinsics", pre)
    if not isinstance(intr, (list, tuple)) or len(intr) != 5:
        raise CalibrationError(f"{path}: field {pre + 'intrinsics'!r}: expected [xi, fu, fv, pu, pv], "
                               f"got {intr!r}")
    xi = _num(path, pre + "intrinsics[0]", intr[0], nonneg=True)
    fu = _num(path, pre + "intrinsics[1]", intr[1], positive=True)
    fv = _num(path, pre + "intrinsics[2]", intr[2], positive=True)
    pu = _num(path, pre + "intrinsics[3]", intr[3])
    pv = _num(path, pre + "intrinsics[4]", intr[4])
    dmodel = c.get("distortion_model", "radtan")
    if dmodel not in ("radtan", "none"):
        raise CalibrationError(f"{path}: field {pre + 'distortion_model'!r}: expected 'radtan', "
                               f"got {dmodel!r}")
    coeffs = c.get("distortion_coeffs", [0.0, 0.0, 0.0, 0.0]) if dmodel == "radtan" else [0.0] * 4
    if not isinstance(coeffs, (list, tuple)) or len(coeffs) != 4:
        raise CalibrationError(f"{path}: field {pre + 'distortion_coeffs'!r}: expected [k1, k2, p1, p2], "
                               f"got {coeffs!r}")
    k = [_num(path, f"{pre}distortion_coeffs[{i}]", v) for i, v in enumerate(coeffs)]
    res = c.get("resolution", [0, 0])
    if not isinstance(res, (list, tuple)) or len(res) != 2:
        raise CalibrationError(f"{path}: field {pre + 'resolution'!r}: expected [width, height], got {res!r}")
    w = _int(path, pre + "resolution[0]", res[0])
    h = _int(path, pre + "resolution[1]", res[1])
    return UnifiedCamera(xi=xi, fx=fu, fy=fv, cx=pu, cy=pv, k1=k[0], k2=k[1], p1=k[2], p2=k[3],
                         width=w, height=h)


def _opencv_matrix(node: Any, path: Path, key: str) -> np.ndarray:
    """An ``!!opencv-matrix`` node (``rows``, ``cols``, ``dt``, ``data``), read value by value.

    Not ``FileNode.mat()``: OpenCV 5.1's writes past its buffer when ``cols`` is missing (heap
    corruption, then an abort of the process), so the shape is checked here before any value is read.
    """
    if not node.isMap():
        raise CalibrationError(f"{path}: field {key!r}: expected an OpenCV matrix (rows, cols, dt, data)")
    rows, cols, dt, data = (node.getNode(n) for n in ("rows", "cols", "dt", "data"))
    single = data.isReal() or data.isInt()  # XML writes a 1 x 1 matrix's data as a bare number
    if not (rows.isInt() and cols.isInt() and dt.isString() and (data.isSeq() or single)):
        raise CalibrationError(f"{path}: field {key!r}: expected an OpenCV matrix with integer 'rows' and "
                               "'cols', a 'dt' and a 'data' list")
    r, c, n = int(rows.real()), int(cols.real()), 1 if single else data.size()
    try:
        code = dt.string()
    except UnicodeDecodeError:
        raise CalibrationError(f"{path}: field {key!r}: 'dt' is not UTF-8 text") from None
    channels = int(code[:-1]) if code[:-1].isdigit() else 1
    if r < 0 or c < 0 or r * c * channels != n:
        raise CalibrationError(f"{path}: field {key!r}: rows x cols ({r} x {c}, {channels} channel(s)) "
                               f"does not match the {n} values of 'data'")
    values = []
    for i in range(n):
        v = data if single else data.at(i)
        if not (v.isReal() or v.isInt()):
            raise CalibrationError(f"{path}: field {key!r}: data[{i}] is not a number")
        values.append(v.real())
    return np.array(values, dtype=np.float64).reshape(r, c * channels)


def _from_opencv(path: Path) -> UnifiedCamera:
    import cv2

    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # the parser's error; SystemError on a NUL byte
        # OpenCV's own reason (file, line, what it expected) is the cause of the binding's SystemError
        raise CalibrationError(f"{path}: not a readable OpenCV FileStorage file: "
                               f"{str(exc.__cause__ or exc).strip()}") from exc
    if not fs.isOpened():
        raise CalibrationError(f"{path}: not a readable OpenCV FileStorage file")
    try:
        def mat(key: str, shape: tuple[int, ...] | None, alt: tuple[str, ...] = ()) -> np.ndarray:
            for k in (key, *alt):
                node = fs.getNode(k)
                if not node.empty():
                    break
            else:
                raise CalibrationError(f"{path}: field {key!r} is missing")
            if node.isReal() or node.isInt():
                m = np.array([[node.real()]])
            else:
                m = _opencv_matrix(node, path, k)
            m = np.asarray(m, dtype=np.float64)
            if shape is not None and m.size != int(np.prod(shape)):
                raise CalibrationError(f"{path}: field {k!r}: expected {int(np.prod(shape))} values "
                                       f"({'x'.join(map(str, shape))}), got shape {m.shape}")
            if not np.all(np.isfinite(m)):
                raise CalibrationError(f"{path}: field {k!r}: non-finite values")
            return m.reshape(shape) if shape is not None else m

        K = mat("camera_matrix", (3, 3), ("K",))
        D = mat("distortion_coefficients", (4,), ("D",))
        xi = float(mat("xi", (1,), ("Xi",))[0])

        def size(key: str) -> int:
            node = fs.getNode(key)
            if node.empty():
                return 0
            if not (node.isInt() or node.isReal()):
                raise CalibrationError(f"{path}: field {key!r}: expected an integer")
            return _int(path, key, node.real())

        w, h = size("image_width"), size("image_height")
    except cv2.error as exc:  # a node of the wrong kind (a sequence where a map is expected, ...)
        raise CalibrationError(f"{path}: not an OpenCV omnidir calibration: {exc}") from exc
    finally:
        fs.release()
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CalibrationError(f"{path}: field 'camera_matrix': expected positive fx, fy, "
                               f"got {K[0, 0]}, {K[1, 1]}")
    if xi < 0:
        raise CalibrationError(f"{path}: field 'xi': expected >= 0, got {xi}")
    return UnifiedCamera(xi=xi, fx=K[0, 0], fy=K[1, 1], skew=K[0, 1], cx=K[0, 2], cy=K[1, 2],
                         k1=D[0], k2=D[1], p1=D[2], p2=D[3], width=w, height=h)


def load_calibration(path: str | os.PathLike[str], *, camera: str | None = None) -> UnifiedCamera:
    """Read a camera calibration file into a :class:`UnifiedCamera`.

    Formats (detected from the contents):

    * the project's YAML (``model: unified``, see ``config/cameras/*.yaml``);
    * OpenCV omnidir FileStorage, YAML (``%YAML:1.0``) or XML: ``camera_matrix`` (3x3),
      ``distortion_coefficients`` (k1 k2 p1 p2), ``xi``, and ``image_width`` / ``image_height`` if present;
    * Kalibr camchain YAML (``camera_model: omni``, ``intrinsics: [xi, fu, fv, pu, pv]``, ``distortion_model:
      radtan``, ``distortion_coeffs``, ``resolution``); ``camera`` selects ``camN`` (default: the first).

    OpenCV and Kalibr files carry no mounting or annulus: the defaults apply (yaw 0, height 0.5 m, no
    annulus).
    Raises :class:`CalibrationError` naming the file and the field.
    """
    p = Path(path)
    if not p.is_file():
        raise CalibrationError(f"{p}: no such calibration file")
    import yaml

    from robot_driver.safe_yaml import MAX_BYTES, load_yaml

    try:
        with open(p, "rb") as f:
            raw = f.read(MAX_BYTES + 1)  # no more than the YAML loader accepts
    except OSError as exc:
        raise CalibrationError(f"{p}: cannot read: {exc}") from exc
    head = raw.decode("utf-8", errors="replace").lstrip()[:64]
    if head.startswith("%YAML") or head.startswith("<?xml") or head.startswith("<opencv_storage"):
        return _from_opencv(p)
    try:
        d = load_yaml(p, text=raw)
    except yaml.YAMLError as exc:
        raise CalibrationError(f"{p}: not valid YAML: {exc}") from exc
    if not isinstance(d, dict):
        raise CalibrationError(f"{p}: expected a YAML mapping at the top level, got {type(d).__name__}")
    if "model" in d:
        return _from_project_yaml(p, d)
    if "camera_model" in d or any(isinstance(v, dict) and "camera_model" in v for v in d.values()):
        return _from_kalibr(p, d, camera)
    if "camera_matrix" in d:
        return _from_opencv(p)
    raise CalibrationError(
        f"{p}: unknown calibration format: expected field 'model' (project YAML), 'camera_model' "
        "(Kalibr camchain) or 'camera_matrix' (OpenCV omnidir)"
    )


def save_calibration(camera: UnifiedCamera, path: str | os.PathLike[str]) -> None:
    """Write ``camera`` in the project's YAML layout."""
    import yaml

    Path(path).write_text(yaml.safe_dump(camera.to_dict(), sort_keys=False), encoding="utf-8")
