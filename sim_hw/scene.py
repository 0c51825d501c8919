"""A room for the fake omnicamera, from configuration: textured walls, floor and ceiling, boxes,
pillars, posters, bright markers, and a landmark-point mode for feature-level runs.

Frames and units: the world frame of the paper (goal robot frame, z up, floor at z = 0), metres.
Textures are procedural (seeded per surface: random rectangles, rotated quads, blobs and fine noise
over a smooth base, so corners are plenty and no pattern repeats) and live in one grey-level texture
atlas; every surface maps its local metric coordinates (s, t) to atlas texels of size ``texel`` metres.
Lighting is view-independent (Lambertian): a per-surface brightness and a soft vertical gradient are
baked into the textures.

Configuration (a mapping, e.g. the ``scene:`` section of a scenario)::

    seed: 7                      # textures and landmarks
    texel: 0.005                 # m per texel
    texture: mosaic              # or {kind: flat, value: 40} (plain surfaces, for marker tests)
    room: {x: [-4, 4], y: [-4, 4], height: 3.0}
    boxes:     [{x: [1.5, 2.1], y: [-1.2, -0.5], z: [0.0, 0.8]}]        # axis-aligned
    cylinders: [{centre: [-2.0, 1.5], radius: 0.2, z: [0.0, 3.0]}]      # vertical
    posters:   [{wall: north, centre: [0.5, 1.5], size: [0.8, 0.6]}]    # centre: (along-wall, height)
    markers:   [{point: [3.999, 0.0, 1.2], radius: 0.04, value: 255}]   # discs on any surface
    landmarks: {count: 300}      # or {points: [[x, y, z], ...]}
    boards:    [{board: [6, 7], square: 0.04, centre: [1.0, 0.0, 0.6], facing: [0.0, 0.0, 0.5]}]

A board is a planar checkerboard (calibration target) at any pose: ``board`` counts its inner corners
(columns, rows, as OpenCV does), ``square`` is the side of a square (m), ``margin`` the white border
around the squares (m, default one square); its pose is ``centre`` (m) and either ``facing`` (a point
its front faces; ``spin``, rad, turns it about its normal) or ``rpy`` (roll, pitch, yaw in rad,
``R = Rz(yaw)·Ry(pitch)·Rx(roll)``; with 0, 0, 0 the board lies face up, columns along x). Boards are
not part of the texture atlas: the renderer shades them analytically (see :class:`Board`).
"""

from __future__ import annotations

import hashlib
import math
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from robot_driver.safe_yaml import load_yaml

WALLS = ("south", "east", "north", "west")  #: y = y0, x = x1, y = y1, x = x0 (counter-clockwise)


class SceneConfigError(ValueError):
    """A scene configuration is malformed; the message names the source and the field."""


# ----------------------------------------------------------------------------- configuration


def _short(v: Any, n: int = 60) -> str:
    try:
        r = repr(v)
    except ValueError:  # an int too long to print
        return "<a very long integer>"
    return r if len(r) <= n else r[:n] + "..."


def _fail(source: str, fieldname: str, expected: str, got: Any) -> SceneConfigError:
    return SceneConfigError(f"{source}: {fieldname}: expected {expected}, got {_short(got)}")


def _finite(e: Any) -> float | None:
    """``float(e)`` for a finite real number (not a bool), else None."""
    if isinstance(e, bool) or not isinstance(e, int | float):
        return None
    try:
        f = float(e)
    except OverflowError:
        return None
    return f if math.isfinite(f) else None


def _num(d: dict, key: str, source: str, where: str, default: float | None = None) -> float:
    if key not in d:
        if default is None:
            raise _fail(source, f"{where}.{key}", "a number (missing)", None)
        return float(default)
    f = _finite(d[key])
    if f is None:
        raise _fail(source, f"{where}.{key}", "a finite number", d[key])
    return f


def _interval(d: dict, key: str, source: str, where: str) -> tuple[float, float]:
    v = d.get(key)
    f = [_finite(e) for e in v] if isinstance(v, list | tuple) else []
    if len(f) != 2 or None in f or not f[0] < f[1]:
        raise _fail(source, f"{where}.{key}", "[min, max] of finite numbers with min < max (m)", v)
    return f[0], f[1]


def _vec(d: dict, key: str, n: int, source: str, where: str) -> tuple[float, ...]:
    v = d.get(key)
    f = [_finite(e) for e in v] if isinstance(v, list | tuple) else []
    if len(f) != n or None in f:
        raise _fail(source, f"{where}.{key}", f"a list of {n} finite numbers", v)
    return tuple(f)


def _check_keys(d: Any, allowed: set[str], source: str, where: str) -> dict:
    if not isinstance(d, dict):
        raise _fail(source, where, "a mapping", d)
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise SceneConfigError(
            f"{source}: {where}: unknown key(s) {', '.join(map(str, unknown))}; "
            f"known: {', '.join(sorted(allowed))}"
        )
    return d


@dataclass(frozen=True)
class Room:
    """The room's inside: x ∈ [x0, x1], y ∈ [y0, y1], z ∈ [0, height] (m, world frame)."""

    x0: float
    x1: float
    y0: float
    y1: float
    height: float

    @property
    def perimeter(self) -> float:
        return 2.0 * (self.x1 - self.x0) + 2.0 * (self.y1 - self.y0)


@dataclass(frozen=True)
class Box:
    """An axis-aligned box (m, world frame)."""

    x0: float
    x1: float
    y0: float
    y1: float
    z0: float
    z1: float
    name: str = ""


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder (pillar): axis at (cx, cy), radius r, from z0 to z1 (m, world frame)."""

    cx: float
    cy: float
    r: float
    z0: float
    z1: float
    name: str = ""


@dataclass(frozen=True)
class Poster:
    """A high-contrast rectangle on a wall: centre (along-wall world coordinate, height) and size (m)."""

    wall: str
    s: float
    z: float
    w: float
    h: float


@dataclass(frozen=True)
class Marker:
    """A bright (or dark) anti-aliased disc of ``radius`` m centred on ``point``, painted on its surface."""

    point: tuple[float, float, float]
    radius: float
    value: int


def _rot_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return rz @ ry @ rx


@dataclass(frozen=True)
class Board:
    """A planar checkerboard (a calibration target) at a known pose (m, world frame).

    ``cols`` x ``rows`` inner corners (OpenCV's count: a board of 7 x 8 squares has 6 x 7), squares of
    side ``square`` (m), a white ``margin`` (m) around the squares. ``rotation`` (3 x 3, row-major
    tuple) maps board coordinates to the world: its columns are the board's column axis s, its row axis
    t and the normal of its printed front. Inner corner (row i, column j) is at ``origin + j·square·s +
    i·square·t``, where ``origin`` is placed so that ``centre`` is the middle of the squares. The square
    whose corner (+s, +t) is inner corner (0, 0) is black. Grey levels: ``black``, ``white``, and
    ``back`` for the unprinted back.
    """

    cols: int
    rows: int
    square: float
    centre: tuple[float, float, float]
    rotation: tuple[float, ...]
    margin: float
    black: int = 30
    white: int = 210
    back: int = 90
    name: str = ""

    @classmethod
    def facing(cls, cols: int, rows: int, square: float, centre, toward, spin: float = 0.0,
               margin: float | None = None, **kw) -> Board:
        """A board at ``centre`` whose front faces the point ``toward`` (m), turned by ``spin`` (rad)
        about its normal; with spin 0 its column axis is horizontal (or along x when it faces up/down)."""
        c = np.asarray(centre, np.float64)
        n = np.asarray(toward, np.float64) - c
        if not np.linalg.norm(n) > 0:
            raise ValueError(f"Board.facing: the board at {tuple(c)} cannot face its own centre")
        n /= np.linalg.norm(n)
        ref = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
        s = np.cross(ref, n)
        s /= np.linalg.norm(s)
        t = np.cross(n, s)
        cs, ss = math.cos(spin), math.sin(spin)
        s, t = cs * s + ss * t, -ss * s + cs * t
        R = np.column_stack([s, t, n])
        return cls(int(cols), int(rows), float(square), tuple(float(v) for v in c),
                   tuple(float(v) for v in R.ravel()), float(square if margin is None else margin), **kw)

    @classmethod
    def from_rpy(cls, cols: int, rows: int, square: float, centre, rpy, margin: float | None = None,
                 **kw) -> Board:
        """A board at ``centre`` turned by roll, pitch, yaw (rad): ``R = Rz(yaw)·Ry(pitch)·Rx(roll)``."""
        R = _rot_rpy(*(float(a) for a in rpy))
        return cls(int(cols), int(rows), float(square), tuple(float(v) for v in centre),
                   tuple(float(v) for v in R.ravel()), float(square if margin is None else margin), **kw)

    @property
    def R(self) -> np.ndarray:  # noqa: N802 (the name is the math)
        """Board -> world rotation (3 x 3): columns s, t, normal."""
        return np.asarray(self.rotation, np.float64).reshape(3, 3)

    @property
    def origin(self) -> np.ndarray:
        """World position (m) of inner corner (0, 0)."""
        R = self.R
        return (np.asarray(self.centre, np.float64) - 0.5 * (self.cols - 1) * self.square * R[:, 0]
                - 0.5 * (self.rows - 1) * self.square * R[:, 1])

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(s0, s1, t0, t1): the board's outline in board coordinates (m) from inner corner (0, 0)."""
        a, m = self.square, self.margin
        return -a - m, self.cols * a + m, -a - m, self.rows * a + m

    def object_points(self) -> np.ndarray:
        """Inner corners in board coordinates (cols x rows, row by row), (N, 3), m, z = 0."""
        jj, ii = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        return np.column_stack([jj.ravel() * self.square, ii.ravel() * self.square,
                                np.zeros(self.cols * self.rows)])

    def corners_world(self) -> np.ndarray:
        """Inner corners in the world (N, 3), m, row by row (the order of :meth:`object_points`)."""
        return self.origin + self.object_points() @ self.R.T

    def outline_world(self) -> np.ndarray:
        """The board's four outline corners in the world (4, 3), m."""
        s0, s1, t0, t1 = self.extent
        R = self.R
        return np.array([self.origin + s * R[:, 0] + t * R[:, 1] for s, t in
                         ((s0, t0), (s1, t0), (s1, t1), (s0, t1))])


@dataclass
class Region:
    """Where a surface's texture lives in the atlas: local (s, t) in metres map to
    atlas column ``col0 + s/texel − 0.5`` and row ``row0 + t/texel − 0.5`` (texel centres)."""

    name: str
    rows: int
    cols: int
    wrap: bool
    row0: int = 0
    col0: int = 0
    image: np.ndarray | None = field(default=None, repr=False)


# ----------------------------------------------------------------------------- textures


def texture_cache(scene: Scene) -> Path | None:
    """Where the painted textures of ``scene`` are kept between processes: ``$OMNISERVO_CACHE`` (default
    ``$XDG_CACHE_HOME/omniservo`` or ``~/.cache/omniservo``; empty: no cache), one file per scene, named
    by a hash of everything the painting depends on: the scene's geometry, texel, seed and texture
    settings, and this module's source (a change to the painting code makes new files)."""
    root = os.environ.get("OMNISERVO_CACHE")
    if root is None:
        xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        root = os.path.join(xdg, "omniservo")
    if not root:
        return None
    what = repr((scene.room, scene.boxes, scene.cylinders, scene.posters, scene.markers, scene.texel,
                 scene.seed, scene.texture, scene.flat_value,
                 [(r.name, r.rows, r.cols) for r in scene.regions.values()]))
    h = hashlib.sha256(_SOURCE_DIGEST + what.encode()).hexdigest()[:32]
    return Path(root) / "scenes" / f"{h}.npz"


_SOURCE_DIGEST = hashlib.sha256(Path(__file__).read_bytes()).digest()
TEXTURE_CACHE_MB = 256  #: the texture cache is trimmed to this, the files used longest ago first


def _trim_cache(folder: Path, limit_mb: float = TEXTURE_CACHE_MB) -> None:
    files = []
    for f in folder.glob("*.npz"):
        try:
            st = f.stat()
        except OSError:
            continue  # removed meanwhile by another process
        files.append((st.st_mtime, st.st_size, f))
    total = sum(size for _, size, _ in files)
    for _, size, f in sorted(files, key=lambda x: x[0]):
        if total <= limit_mb * 1e6:
            break
        try:
            f.unlink()
        except OSError:
            pass
        total -= size


def _mosaic(rng: np.random.Generator, rows: int, cols: int, texel: float, brightness: float) -> np.ndarray:
    """A random mosaic (uint8): smooth base, rectangles, rotated quads, ellipses, fine noise."""
    small = rng.random((max(2, rows // 48 + 2), max(2, cols // 48 + 2)), dtype=np.float32)
    base = cv2.resize(small, (cols, rows), interpolation=cv2.INTER_CUBIC)
    img = np.clip(70.0 + 90.0 * base, 0, 255).astype(np.uint8)
    area = rows * cols * texel * texel
    n = int(max(4, 14.0 * area))
    px = 1.0 / texel
    for _ in range(n):
        kind = rng.random()
        g = int(rng.integers(0, 256))
        w = rng.uniform(0.03, 0.35) * px
        h = rng.uniform(0.03, 0.35) * px
        x = rng.uniform(-0.1 * px, cols)
        y = rng.uniform(-0.1 * px, rows)
        if kind < 0.5:
            cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), g, -1)
        elif kind < 0.8:
            ang = rng.uniform(0, np.pi)
            c, s = math.cos(ang), math.sin(ang)
            pts = np.array([[-w, -h], [w, -h], [w, h], [-w, h]], np.float64) * 0.5
            pts = pts @ np.array([[c, s], [-s, c]]) + (x, y)
            cv2.fillPoly(img, [np.round(pts).astype(np.int32)], g)
        else:
            cv2.ellipse(
                img,
                (int(x), int(y)),
                (max(1, int(w / 2)), max(1, int(h / 2))),
                float(rng.uniform(0, 180)),
                0,
                360,
                g,
                -1,
            )
    noise = rng.normal(0.0, 5.0, size=(rows, cols)).astype(np.float32)
    out = (img.astype(np.float32) + noise) * brightness
    return np.clip(out, 0, 255).astype(np.uint8)


def _poster_image(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    """A high-contrast poster: black frame, white field, dark random rectangles and discs."""
    img = np.full((rows, cols), 235, np.uint8)
    for _ in range(int(max(3, rows * cols / 900))):
        g = int(rng.integers(0, 110))
        x, y = int(rng.integers(0, cols)), int(rng.integers(0, rows))
        w, h = int(rng.integers(2, max(3, cols // 4))), int(rng.integers(2, max(3, rows // 4)))
        if rng.random() < 0.7:
            cv2.rectangle(img, (x, y), (x + w, y + h), g, -1)
        else:
            cv2.circle(img, (x, y), max(1, min(w, h) // 2), g, -1)
    b = max(1, min(rows, cols) // 20)
    img[:b, :] = 15
    img[-b:, :] = 15
    img[:, :b] = 15
    img[:, -b:] = 15
    return img


def _paint_disc(img: np.ndarray, cs: float, ct: float, radius_px: float, value: int) -> None:
    """Blend an anti-aliased disc centred at texel coordinates (col, row) = (cs, ct)."""
    rows, cols = img.shape
    r = radius_px + 2
    c0, c1 = max(0, int(cs - r)), min(cols, int(cs + r) + 2)
    r0, r1 = max(0, int(ct - r)), min(rows, int(ct + r) + 2)
    if c0 >= c1 or r0 >= r1:
        return
    jj, ii = np.meshgrid(np.arange(c0, c1), np.arange(r0, r1))
    d = np.hypot(jj - cs, ii - ct)
    cov = np.clip(radius_px + 0.5 - d, 0.0, 1.0)
    patch = img[r0:r1, c0:c1].astype(np.float64)
    img[r0:r1, c0:c1] = np.round(patch * (1 - cov) + value * cov).astype(np.uint8)


# ----------------------------------------------------------------------------- the scene


def _board(b: Any, source: str, where: str) -> Board:
    _check_keys(b, {"board", "square", "margin", "centre", "facing", "spin", "rpy", "name"}, source, where)
    size = b.get("board")
    if (not isinstance(size, list | tuple) or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and 2 <= v <= 100 for v in size)):
        raise _fail(source, f"{where}.board", "[cols, rows]: inner corners, integers 2..100", size)
    square = _num(b, "square", source, where)
    margin = _num(b, "margin", source, where, square)
    if not 0 < square <= 1 or not 0 <= margin <= 1:
        raise _fail(source, where, "square in (0, 1] m and margin in [0, 1] m", b)
    centre = _vec(b, "centre", 3, source, where)
    name = str(b.get("name", ""))
    if ("facing" in b) == ("rpy" in b):
        raise _fail(source, where, "exactly one of 'facing' (a point) and 'rpy' (roll, pitch, yaw)", b)
    if "facing" in b:
        toward = _vec(b, "facing", 3, source, where)
        if math.dist(toward, centre) == 0:
            raise _fail(source, f"{where}.facing", "a point other than the board's centre", toward)
        return Board.facing(size[0], size[1], square, centre, toward, _num(b, "spin", source, where, 0.0),
                            margin, name=name)
    return Board.from_rpy(size[0], size[1], square, centre, _vec(b, "rpy", 3, source, where), margin,
                          name=name)


class Scene:
    """A room with objects and its texture atlas (built on construction).

    Attributes: ``room`` (:class:`Room`), ``boxes``, ``cylinders``, ``posters``, ``markers``, ``boards``,
    ``texel`` (m), ``atlas`` (uint8, rows × cols), ``regions`` (name → :class:`Region`),
    ``landmarks`` ((N, 3) float64, m, world frame; empty if none configured).
    """

    MIP_LEVELS = 4  #: coarsest texture level: 2**MIP_LEVELS texels of level 0 per texel
    PAD = 2 * 2**MIP_LEVELS  #: texels of border around each atlas region (edge / wrap replicated)

    def __init__(
        self,
        room: Room,
        boxes: list[Box] | tuple[Box, ...] = (),
        cylinders: list[Cylinder] | tuple[Cylinder, ...] = (),
        posters: list[Poster] | tuple[Poster, ...] = (),
        markers: list[Marker] | tuple[Marker, ...] = (),
        *,
        boards: list[Board] | tuple[Board, ...] = (),
        texel: float = 0.005,
        seed: int = 0,
        texture: str = "mosaic",
        flat_value: int = 40,
        landmark_count: int = 0,
        landmark_points: np.ndarray | None = None,
        source: str = "<scene>",
        textures: bool = True,
    ) -> None:
        self.room = room
        self.boxes = list(boxes)
        self.cylinders = list(cylinders)
        self.posters = list(posters)
        self.markers = list(markers)
        self.boards = list(boards)
        self.texel = float(texel)
        self.seed = int(seed)
        self.texture = texture
        self.flat_value = int(flat_value)
        self.source = source
        self._validate()
        self.regions: dict[str, Region] = {}
        self._build_regions()
        area = sum((r.rows + 2 * self.PAD) * (r.cols + 2 * self.PAD) for r in self.regions.values())
        too_big = [
            r.name
            for r in self.regions.values()
            if r.rows + 2 * self.PAD > 16000 or r.cols + 2 * self.PAD > 32000
        ]
        if too_big or area > 60e6:
            raise SceneConfigError(
                f"{self.source}: scene.texel: {self.texel} m makes the textures too large "
                f"({area / 1e6:.0f} M texels{', ' + ', '.join(too_big) if too_big else ''}); increase it"
            )
        self.atlas = self.mip_atlas = None
        if textures:
            self._paint_cached()
            self._pack()
        if landmark_points is not None:
            self.landmarks = np.asarray(landmark_points, np.float64).reshape(-1, 3)
        else:
            self.landmarks = self.sample_surface_points(landmark_count, seed=self.seed + 1)

    # -- construction ---------------------------------------------------------------------

    @classmethod
    def from_config(cls, cfg: dict, source: str = "<scene>", *, textures: bool = True) -> Scene:
        """From a mapping (see the module docstring); errors name ``source`` and the field.
        ``textures=False`` checks and keeps the geometry only (no atlas: nothing to render)."""
        allowed = {
            "seed",
            "texel",
            "texture",
            "room",
            "boxes",
            "cylinders",
            "posters",
            "markers",
            "landmarks",
            "boards",
        }
        cfg = _check_keys(cfg, allowed, source, "scene")
        seed = cfg.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise _fail(source, "scene.seed", "a non-negative integer", seed)
        texel = _num(cfg, "texel", source, "scene", 0.005)
        if not 0.0005 <= texel <= 0.1:
            raise _fail(source, "scene.texel", "a texel size in [0.0005, 0.1] m", texel)
        tex = cfg.get("texture", "mosaic")
        flat_value = 40
        if isinstance(tex, dict):
            _check_keys(tex, {"kind", "value"}, source, "scene.texture")
            kind = tex.get("kind", "mosaic")
            if "value" in tex:
                flat_value = int(_num(tex, "value", source, "scene.texture"))
        else:
            kind = tex
        if kind not in ("mosaic", "flat"):
            raise _fail(source, "scene.texture", "'mosaic' or 'flat' (or {kind, value})", tex)
        if not 0 <= flat_value <= 255:
            raise _fail(source, "scene.texture.value", "a grey level 0..255", flat_value)

        rd = _check_keys(cfg.get("room"), {"x", "y", "height"}, source, "scene.room")
        x0, x1 = _interval(rd, "x", source, "scene.room")
        y0, y1 = _interval(rd, "y", source, "scene.room")
        height = _num(rd, "height", source, "scene.room")
        if height <= 0:
            raise _fail(source, "scene.room.height", "a positive height (m)", height)
        room = Room(x0, x1, y0, y1, height)

        def items(key: str) -> list:
            v = cfg.get(key, [])
            if v is None:
                return []
            if not isinstance(v, list):
                raise _fail(source, f"scene.{key}", "a list", v)
            return v

        boxes = []
        for i, b in enumerate(items("boxes")):
            w = f"scene.boxes[{i}]"
            _check_keys(b, {"x", "y", "z", "name"}, source, w)
            bx, by, bz = (_interval(b, k, source, w) for k in ("x", "y", "z"))
            boxes.append(Box(*bx, *by, *bz, name=str(b.get("name", f"box{i}"))))
        cylinders = []
        for i, c in enumerate(items("cylinders")):
            w = f"scene.cylinders[{i}]"
            _check_keys(c, {"centre", "radius", "z", "name"}, source, w)
            cx, cy = _vec(c, "centre", 2, source, w)
            r = _num(c, "radius", source, w)
            if r <= 0:
                raise _fail(source, f"{w}.radius", "a positive radius (m)", r)
            z0, z1 = _interval(c, "z", source, w)
            cylinders.append(Cylinder(cx, cy, r, z0, z1, name=str(c.get("name", f"cylinder{i}"))))
        posters = []
        for i, p in enumerate(items("posters")):
            w = f"scene.posters[{i}]"
            _check_keys(p, {"wall", "centre", "size"}, source, w)
            if p.get("wall") not in WALLS:
                raise _fail(source, f"{w}.wall", f"one of {', '.join(WALLS)}", p.get("wall"))
            s, z = _vec(p, "centre", 2, source, w)
            pw, ph = _vec(p, "size", 2, source, w)
            if pw <= 0 or ph <= 0:
                raise _fail(source, f"{w}.size", "positive [width, height] (m)", p.get("size"))
            posters.append(Poster(p["wall"], s, z, pw, ph))
        markers = []
        for i, m in enumerate(items("markers")):
            w = f"scene.markers[{i}]"
            _check_keys(m, {"point", "radius", "value"}, source, w)
            pt = _vec(m, "point", 3, source, w)
            r = _num(m, "radius", source, w, 0.04)
            val = _num(m, "value", source, w, 255)
            if r <= 0 or not 0 <= val <= 255:
                raise _fail(source, w, "radius > 0 (m) and value in 0..255", m)
            markers.append(Marker(pt, r, int(val)))
        lm = cfg.get("landmarks") or {}
        _check_keys(lm, {"count", "points"}, source, "scene.landmarks")
        count = lm.get("count", 0)
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            raise _fail(source, "scene.landmarks.count", "a non-negative integer", count)
        if count > 100_000:
            raise _fail(source, "scene.landmarks.count", "at most 100000 landmarks", count)
        points = None
        if "points" in lm:
            try:
                points = np.asarray(lm["points"], np.float64).reshape(-1, 3)
            except (ValueError, TypeError) as exc:
                raise _fail(
                    source, "scene.landmarks.points", "a list of [x, y, z] (m)", lm["points"]
                ) from exc
            if not np.all(np.isfinite(points)):
                raise _fail(source, "scene.landmarks.points", "finite coordinates", lm["points"])
        boards = [_board(b, source, f"scene.boards[{i}]") for i, b in enumerate(items("boards"))]
        return cls(
            room,
            boxes,
            cylinders,
            posters,
            markers,
            boards=boards,
            texel=texel,
            seed=seed,
            texture=kind,
            flat_value=flat_value,
            landmark_count=count,
            landmark_points=points,
            source=source,
            textures=textures,
        )

    @classmethod
    def from_yaml(cls, path: str | Path) -> Scene:
        """From a YAML file holding a scene mapping (or a scenario with a ``scene:`` section)."""
        p = Path(path)
        try:
            data = load_yaml(p)
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            raise SceneConfigError(f"{p}: cannot read a scene: {exc}") from exc
        if isinstance(data, dict) and "scene" in data:
            data = data["scene"]
        return cls.from_config(data, source=str(p))

    def with_boards(self, boards: list[Board] | tuple[Board, ...]) -> Scene:
        """The same room, objects and textures (shared, not copied) with these boards instead."""
        import copy

        other = copy.copy(self)
        other.boards = list(boards)
        other._validate()
        return other

    def _validate(self) -> None:
        rm = self.room
        for obj in [*self.boxes, *self.cylinders]:
            if isinstance(obj, Box):
                lo = (obj.x0, obj.y0, obj.z0)
                hi = (obj.x1, obj.y1, obj.z1)
            else:
                lo = (obj.cx - obj.r, obj.cy - obj.r, obj.z0)
                hi = (obj.cx + obj.r, obj.cy + obj.r, obj.z1)
            if (
                lo[0] < rm.x0
                or lo[1] < rm.y0
                or lo[2] < 0
                or hi[0] > rm.x1
                or hi[1] > rm.y1
                or hi[2] > rm.height
            ):
                raise SceneConfigError(f"{self.source}: object {obj.name!r} is not inside the room {rm}")
        for i, b in enumerate(self.boards):
            out = b.outline_world()
            lo, hi = out.min(axis=0), out.max(axis=0)
            if (lo[0] < rm.x0 or lo[1] < rm.y0 or lo[2] < 0
                    or hi[0] > rm.x1 or hi[1] > rm.y1 or hi[2] > rm.height):
                raise SceneConfigError(f"{self.source}: board {b.name or i!r} is not inside the room {rm}")

    def _build_regions(self) -> None:
        rm, tx = self.room, self.texel

        def n(m: float) -> int:
            return max(1, int(math.ceil(m / tx - 1e-9)))

        self.regions["walls"] = Region("walls", n(rm.height), n(rm.perimeter), True)
        self.regions["floor"] = Region("floor", n(rm.y1 - rm.y0), n(rm.x1 - rm.x0), False)
        self.regions["ceiling"] = Region("ceiling", n(rm.y1 - rm.y0), n(rm.x1 - rm.x0), False)
        for i, b in enumerate(self.boxes):
            per = 2 * (b.x1 - b.x0) + 2 * (b.y1 - b.y0)
            self.regions[f"box{i}.side"] = Region(f"box{i}.side", n(b.z1 - b.z0), n(per), True)
            self.regions[f"box{i}.top"] = Region(f"box{i}.top", n(b.y1 - b.y0), n(b.x1 - b.x0), False)
            self.regions[f"box{i}.bottom"] = Region(f"box{i}.bottom", n(b.y1 - b.y0), n(b.x1 - b.x0), False)
        for i, c in enumerate(self.cylinders):
            self.regions[f"cyl{i}.side"] = Region(f"cyl{i}.side", n(c.z1 - c.z0), n(2 * math.pi * c.r), True)
            self.regions[f"cyl{i}.top"] = Region(f"cyl{i}.top", n(2 * c.r), n(2 * c.r), False)
            self.regions[f"cyl{i}.bottom"] = Region(f"cyl{i}.bottom", n(2 * c.r), n(2 * c.r), False)

    def _paint_cached(self) -> None:
        """:meth:`_paint`, or the images it painted for the same scene before (see :func:`texture_cache`):
        painting takes most of a second, and every SIL process and campaign run builds the scene."""
        path = texture_cache(self)
        if path is not None and path.is_file():
            try:
                with np.load(path, allow_pickle=False) as z:
                    images = {name: z[name] for name in self.regions}
                if all(images[n].shape == (r.rows, r.cols) and images[n].dtype == np.uint8
                       for n, r in self.regions.items()):
                    for n, r in self.regions.items():
                        r.image = images[n]
                    os.utime(path)  # used now: the last to go when the cache is trimmed
                    return
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
                pass  # unreadable or from another layout: painted again below (and written afresh)
        self._paint()
        if path is not None:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
                np.savez(tmp, **{n: r.image for n, r in self.regions.items()})
                os.replace(tmp, path)  # whole or not at all, also with processes painting at once
                _trim_cache(path.parent)
            except OSError:
                pass  # a read-only or full cache: nothing is lost but the time

    def _paint(self) -> None:
        ss = np.random.SeedSequence(self.seed)
        children = ss.spawn(len(self.regions) + len(self.posters))
        brightness = {"walls": 1.0, "floor": 0.8, "ceiling": 1.1}
        for k, (name, reg) in enumerate(self.regions.items()):
            if self.texture == "flat":
                img = np.full((reg.rows, reg.cols), self.flat_value, np.uint8)
            else:
                rng = np.random.default_rng(children[k])
                img = _mosaic(rng, reg.rows, reg.cols, self.texel, brightness.get(name, 0.95))
                if name == "walls" or name.endswith(".side"):
                    # soft vertical gradient (row 0 = top): a little brighter towards the ceiling lights
                    g = np.linspace(1.08, 0.85, reg.rows, dtype=np.float32)[:, None]
                    img = np.clip(img * g, 0, 255).astype(np.uint8)
            reg.image = img
        for j, p in enumerate(self.posters):
            rng = np.random.default_rng(children[len(self.regions) + j])
            self._paint_poster(p, rng)
        for m in self.markers:
            self._paint_marker(m)

    def _wall_s(self, wall: str, along: float) -> float:
        """Perimeter coordinate (m) of a point on ``wall`` at world x (south/north) or y (east/west)."""
        rm = self.room
        w, d = rm.x1 - rm.x0, rm.y1 - rm.y0
        if wall == "south":
            return along - rm.x0
        if wall == "east":
            return w + (along - rm.y0)
        if wall == "north":
            return w + d + (rm.x1 - along)
        return 2 * w + d + (rm.y1 - along)

    def _paint_poster(self, p: Poster, rng: np.random.Generator) -> None:
        reg = self.regions["walls"]
        tx = self.texel
        s_c = self._wall_s(p.wall, p.s)
        c0 = int(round((s_c - p.w / 2) / tx))
        r0 = int(round((self.room.height - (p.z + p.h / 2)) / tx))
        rows, cols = max(2, int(round(p.h / tx))), max(2, int(round(p.w / tx)))
        img = _poster_image(rng, rows, cols)
        r_a, r_b = max(0, r0), min(reg.rows, r0 + rows)
        c_a, c_b = max(0, c0), min(reg.cols, c0 + cols)
        if r_a < r_b and c_a < c_b:
            reg.image[r_a:r_b, c_a:c_b] = img[r_a - r0 : r_b - r0, c_a - c0 : c_b - c0]

    def surface_coordinates(
        self, point: tuple[float, float, float], tol: float = 1e-6
    ) -> tuple[str, float, float]:
        """The surface a world point (m) lies on and its local (s, t) (m); ``SceneConfigError`` if none."""
        x, y, z = point
        rm = self.room
        if rm.x0 - tol <= x <= rm.x1 + tol and rm.y0 - tol <= y <= rm.y1 + tol:
            if abs(z) <= tol:
                return "floor", x - rm.x0, y - rm.y0
            if abs(z - rm.height) <= tol:
                return "ceiling", x - rm.x0, y - rm.y0
            if -tol <= z <= rm.height + tol:
                t = rm.height - z
                for wall, on, along in (
                    ("south", abs(y - rm.y0) <= tol, x),
                    ("east", abs(x - rm.x1) <= tol, y),
                    ("north", abs(y - rm.y1) <= tol, x),
                    ("west", abs(x - rm.x0) <= tol, y),
                ):
                    if on:
                        return "walls", self._wall_s(wall, along), t
        for i, b in enumerate(self.boxes):
            inside = (
                b.x0 - tol <= x <= b.x1 + tol
                and b.y0 - tol <= y <= b.y1 + tol
                and b.z0 - tol <= z <= b.z1 + tol
            )
            if not inside:
                continue
            wx, wy = b.x1 - b.x0, b.y1 - b.y0
            if abs(z - b.z1) <= tol:
                return f"box{i}.top", x - b.x0, y - b.y0
            if abs(z - b.z0) <= tol:
                return f"box{i}.bottom", x - b.x0, y - b.y0
            t = b.z1 - z
            if abs(y - b.y0) <= tol:
                return f"box{i}.side", x - b.x0, t
            if abs(x - b.x1) <= tol:
                return f"box{i}.side", wx + (y - b.y0), t
            if abs(y - b.y1) <= tol:
                return f"box{i}.side", wx + wy + (b.x1 - x), t
            if abs(x - b.x0) <= tol:
                return f"box{i}.side", 2 * wx + wy + (b.y1 - y), t
        for i, c in enumerate(self.cylinders):
            rr = math.hypot(x - c.cx, y - c.cy)
            if c.z0 - tol <= z <= c.z1 + tol:
                if abs(z - c.z1) <= tol and rr <= c.r + tol:
                    return f"cyl{i}.top", x - c.cx + c.r, y - c.cy + c.r
                if abs(z - c.z0) <= tol and rr <= c.r + tol:
                    return f"cyl{i}.bottom", x - c.cx + c.r, y - c.cy + c.r
                if abs(rr - c.r) <= tol:
                    phi = math.atan2(y - c.cy, x - c.cx) % (2 * math.pi)
                    return f"cyl{i}.side", c.r * phi, c.z1 - z
        raise SceneConfigError(f"{self.source}: point {tuple(point)} lies on no surface of the scene")

    def _paint_marker(self, m: Marker) -> None:
        name, s, t = self.surface_coordinates(m.point)
        reg = self.regions[name]
        shifts = (-reg.cols, 0, reg.cols) if reg.wrap else (0,)  # a disc across the seam of a wrapping strip
        for k in shifts:
            _paint_disc(
                reg.image, s / self.texel - 0.5 + k, t / self.texel - 0.5, m.radius / self.texel, m.value
            )

    def _pack(self) -> None:
        """Shelf-pack the padded regions into one atlas and build its mip pyramid.

        Regions start on multiples of ``2**MIP_LEVELS`` texels and carry ``PAD`` texels of replicated
        border, so that every pyramid level samples each region without bleeding into its neighbours.
        ``mip_atlas`` stacks level 0 (``atlas``, R rows) and levels 1..MIP_LEVELS (2×2 box-filtered,
        R/2**L rows each) vertically: level L starts at row ``2R(1 − 2**−L)``. All dimensions stay
        below 32767 texels (the limit of ``cv2.remap``)."""
        P, A = self.PAD, 2**self.MIP_LEVELS
        items = sorted(self.regions.values(), key=lambda r: -(r.rows + 2 * P))

        def up(v: int) -> int:
            return -(-v // A) * A

        max_w = up(max(4096, max(r.cols + 2 * P for r in items)))
        x = y = shelf_h = 0
        for r in items:
            w, h = up(r.cols + 2 * P), up(r.rows + 2 * P)
            if x + w > max_w:
                y += shelf_h
                x = shelf_h = 0
            r.row0, r.col0 = y + P, x + P
            x += w
            shelf_h = max(shelf_h, h)
        total_h = y + shelf_h + 2 * A  # a black band at the bottom: the "no hit" texel, at every level
        if 2 * total_h >= 32767 or max_w >= 32767:
            raise SceneConfigError(
                f"{self.source}: textures too large for one atlas ({total_h} × {max_w} texels); "
                "increase scene.texel"
            )
        atlas = np.zeros((total_h, max_w), np.uint8)
        for r in items:
            img = r.image
            if r.wrap:
                img = np.pad(img, ((0, 0), (P, P)), mode="wrap")
                img = np.pad(img, ((P, P), (0, 0)), mode="edge")
            else:
                img = np.pad(img, P, mode="edge")
            atlas[r.row0 - P : r.row0 - P + img.shape[0], r.col0 - P : r.col0 - P + img.shape[1]] = img
        self.atlas = atlas
        levels = [atlas]
        for _ in range(self.MIP_LEVELS):
            prev = levels[-1]
            levels.append(
                cv2.resize(prev, (prev.shape[1] // 2, prev.shape[0] // 2), interpolation=cv2.INTER_AREA)
            )
        mip = np.zeros((2 * total_h, max_w), np.uint8)
        r0 = 0
        for lv in levels:
            mip[r0 : r0 + lv.shape[0], : lv.shape[1]] = lv
            r0 += lv.shape[0]
        self.mip_atlas = mip
        #: atlas (col, row) of a black texel (level 0), used for rays that hit nothing
        self.black_texel = (1.0, float(total_h - 2))

    # -- queries --------------------------------------------------------------------------

    def sample_surface_points(self, count: int, seed: int = 0) -> np.ndarray:
        """``count`` points (m, world frame) spread over the walls (area-uniform, 0.1 m from floor and
        ceiling), the boxes' sides and tops and the pillars' sides, deterministic in ``seed``; none
        inside an object; (0, 3) if ``count`` is 0."""
        if count <= 0:
            return np.zeros((0, 3))
        rng = np.random.default_rng(seed)
        rm = self.room
        w, d = rm.x1 - rm.x0, rm.y1 - rm.y0
        n = count * 4
        s = rng.uniform(0, rm.perimeter, n)
        z = rng.uniform(0.1, rm.height - 0.1, n)
        conds = [s < w, s < w + d, s < 2 * w + d]
        x = np.select(conds, [rm.x0 + s, np.full(n, rm.x1), rm.x1 - (s - w - d)], rm.x0)
        y = np.select(conds, [np.full(n, rm.y0), rm.y0 + s - w, np.full(n, rm.y1)], rm.y1 - (s - 2 * w - d))
        parts = [np.column_stack([x, y, z])]
        m = max(4, count // 10)
        for b in self.boxes:
            face = rng.integers(0, 5, m)
            u, v = rng.random(m), rng.random(m)
            px = b.x0 + u * (b.x1 - b.x0)
            py = b.y0 + u * (b.y1 - b.y0)
            pz = b.z0 + v * (b.z1 - b.z0)
            fx = np.select(
                [face == 0, face == 1, face == 2, face == 3], [px, np.full(m, b.x1), px, np.full(m, b.x0)], px
            )
            fy = np.select(
                [face == 0, face == 1, face == 2, face == 3],
                [np.full(m, b.y0), py, np.full(m, b.y1), py],
                b.y0 + v * (b.y1 - b.y0),
            )
            fz = np.where(face == 4, b.z1, pz)
            parts.append(np.column_stack([fx, fy, fz]))
        for c in self.cylinders:
            phi = rng.uniform(0, 2 * np.pi, m)
            parts.append(
                np.column_stack(
                    [c.cx + c.r * np.cos(phi), c.cy + c.r * np.sin(phi), rng.uniform(c.z0, c.z1, m)]
                )
            )
        pts = np.concatenate(parts)
        # drop points hidden inside objects (walls behind a box, a box's face inside another box)
        keep = np.ones(len(pts), bool)
        for b in self.boxes:
            keep &= ~(
                (pts[:, 0] > b.x0 + 1e-9)
                & (pts[:, 0] < b.x1 - 1e-9)
                & (pts[:, 1] > b.y0 + 1e-9)
                & (pts[:, 1] < b.y1 - 1e-9)
                & (pts[:, 2] > b.z0 + 1e-9)
                & (pts[:, 2] < b.z1 - 1e-9)
            )
        for c in self.cylinders:
            inside = np.hypot(pts[:, 0] - c.cx, pts[:, 1] - c.cy) < c.r - 1e-9
            keep &= ~(inside & (pts[:, 2] > c.z0 + 1e-9) & (pts[:, 2] < c.z1 - 1e-9))
        pts = pts[keep]
        idx = rng.choice(len(pts), size=min(count, len(pts)), replace=False)
        return pts[np.sort(idx)]

    def contains_free(self, x: float, y: float, margin: float = 0.0) -> bool:
        """True if the floor point (x, y) (m) is inside the room and outside every object by ``margin`` m."""
        rm = self.room
        if not (rm.x0 + margin <= x <= rm.x1 - margin and rm.y0 + margin <= y <= rm.y1 - margin):
            return False
        for b in self.boxes:
            if b.x0 - margin < x < b.x1 + margin and b.y0 - margin < y < b.y1 + margin:
                return False
        for c in self.cylinders:
            if math.hypot(x - c.cx, y - c.cy) < c.r + margin:
                return False
        return True
