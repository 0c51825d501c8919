"""Range sensors and bumpers of the fake bases, against the scene's walls, boxes and pillars: pure functions.

Written from the geometry independently of the driver's guard (``robot_driver.collision``) so that one
cannot hide a bug of the other. Frames and units: world frame of the paper (m, rad); body frame REP 103
(x forward, y left); ranges in m.

* :class:`Obstacles` — the room's walls, the boxes and cylinders of a scene that reach the sensors'
  height, plus *moving obstacles* of a scenario (``obstacles:``): boxes that appear at ``appear`` s,
  disappear at ``remove`` s and move at ``velocity`` m/s, on the world's simulated time.
* :func:`ray_distance` — distance along one ray to the nearest surface (inf if none).
* :func:`beam_range` — what one sonar (or rangefinder) reads: the nearest echo over its beam (rays
  spread over the full width), with Gaussian noise, clipped to [min_range, max_range]; max_range is
  "no echo".
* :func:`contact_bumpers` — the bumper bits pressed when the footprint touches an obstacle: five
  segments across the front and five across the rear (bit 0 = rightmost), like the Pioneer bump rings.
* :class:`SonarCycler` — the order in which a Pioneer fires its sonars (front bank 0–7 and rear bank
  8–15 in parallel, one transducer of each bank every ``fire_interval`` s): the numbers fired since the
  last SIP, which is what one SIP carries.
* :data:`RINGS` — the sonar rings of ARIA's robot parameter files (P2/P3-DX family, P3-AT), and the
  footprints, in m and degrees (and the fake rover's, ``rover``).
* :func:`scan` — what a planar scanner (a 2-D lidar) reads: one :func:`beam_range` per sector of
  ``width`` rad at the given bearings.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["FOOTPRINTS", "RINGS", "MovingBox", "Obstacles", "SonarCycler", "beam_range", "contact_bumpers",
           "footprint_clearance", "parse_moving_obstacles", "ray_distance", "scan"]

SENSOR_HEIGHT = 0.25  #: m, height of the sonar ring above the floor (objects below or above it are missed)

_DX = [(0.069, 0.136, 90), (0.114, 0.119, 50), (0.148, 0.078, 30), (0.166, 0.027, 10), (0.166, -0.027, -10),
       (0.148, -0.078, -30), (0.114, -0.119, -50), (0.069, -0.136, -90), (-0.157, -0.136, -90),
       (-0.203, -0.119, -130), (-0.237, -0.078, -150), (-0.255, -0.027, -170), (-0.255, 0.027, 170),
       (-0.237, 0.078, 150), (-0.203, 0.119, 130), (-0.157, 0.136, 90)]
_AT = [(0.147, 0.136, 90), (0.193, 0.119, 50), (0.227, 0.079, 30), (0.245, 0.027, 10), (0.245, -0.027, -10),
       (0.227, -0.079, -30), (0.193, -0.119, -50), (0.147, -0.136, -90), (-0.144, -0.136, -90),
       (-0.189, -0.119, -130), (-0.223, -0.079, -150), (-0.241, -0.027, -170), (-0.241, 0.027, 170),
       (-0.223, 0.079, 150), (-0.189, 0.119, 130), (-0.144, 0.136, 90)]
#: subclass -> sonar units (x m, y m, heading deg), index = sonar number (ARIA SonarUnit lines)
RINGS: dict[str, list[tuple[float, float, float]]] = {
    **{m: _DX for m in ("p2dx", "p2de", "p2df", "p2ce", "p2d8", "p2d8+", "p3dx", "p3dx-sh")},
    "p3at": _AT,
}
#: subclass -> (front, rear, width) m (ARIA RobotLengthFront, RobotLengthRear, RobotWidth)
FOOTPRINTS: dict[str, tuple[float, float, float]] = {
    **{m: (0.210, 0.301, 0.425) for m in RINGS if m != "p3at"},
    "p3at": (0.313, 0.313, 0.505),
    "rover": (0.25, 0.25, 0.40),  #: the fake rover (a small skid-steer rover)
}


@dataclass(frozen=True)
class MovingBox:
    """A box for the range sensors and bumpers: ``x``, ``y`` intervals (m) at ``appear`` s, moving at
    ``velocity`` (m/s) until ``remove`` s (inf = never). Not drawn by the fake camera."""

    name: str
    x: tuple[float, float]
    y: tuple[float, float]
    appear: float = 0.0
    remove: float = math.inf
    velocity: tuple[float, float] = (0.0, 0.0)
    stop_after: float = math.inf  #: s after ``appear`` it stops moving

    def at(self, t: float) -> tuple[float, float, float, float] | None:
        """(x0, x1, y0, y1) at simulated time ``t`` s, or None while absent."""
        if t < self.appear or t >= self.remove:
            return None
        dt = min(t - self.appear, self.stop_after)
        dx, dy = self.velocity[0] * dt, self.velocity[1] * dt
        return self.x[0] + dx, self.x[1] + dx, self.y[0] + dy, self.y[1] + dy


def _pair(v: Any, where: str) -> tuple[float, float]:
    if (not isinstance(v, list | tuple) or len(v) != 2 or any(isinstance(e, bool) for e in v)
            or not all(isinstance(e, int | float) and abs(e) < 1e4 and math.isfinite(e) for e in v)):
        raise ValueError(f"{where}: expected [a, b] of finite numbers, got {v!r}"[:200])
    return float(v[0]), float(v[1])


def parse_moving_obstacles(items: Any, source: str) -> list[MovingBox]:
    """The ``obstacles:`` list of a scenario: ``{name, x: [x0, x1], y: [y0, y1], appear: s, remove: s,
    velocity: [vx, vy], stop_after: s}``; errors name ``source`` and the field."""
    if items is None:
        return []
    if not isinstance(items, list):
        raise ValueError(f"{source}: obstacles: expected a list of boxes, got {type(items).__name__}")
    out = []
    known = {"name", "x", "y", "appear", "remove", "velocity", "stop_after"}
    for i, d in enumerate(items):
        w = f"{source}: obstacles[{i}]"
        if not isinstance(d, dict):
            raise ValueError(f"{w}: expected a mapping with x, y (and appear, remove, velocity)")
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{w}: unknown field(s) {', '.join(map(str, unknown))}; "
                             f"known: {', '.join(sorted(known))}")
        x, y = _pair(d.get("x"), f"{w}.x"), _pair(d.get("y"), f"{w}.y")
        if not (x[0] < x[1] and y[0] < y[1]):
            raise ValueError(f"{w}: x and y must be [min, max] with min < max (m)")
        nums = {}
        for k, dflt in (("appear", 0.0), ("remove", math.inf), ("stop_after", math.inf)):
            v = d.get(k, dflt)
            if isinstance(v, bool) or not isinstance(v, int | float) or v != v or v < 0:  # (v != v: NaN)
                raise ValueError(f"{w}.{k}: expected a number of seconds >= 0, got {v!r}"[:200])
            try:
                nums[k] = float(v)
            except OverflowError:  # an integer beyond any float
                raise ValueError(f"{w}.{k}: expected a number of seconds >= 0, got an integer of "
                                 f"{len(str(v))} digits") from None
        if nums["remove"] <= nums["appear"]:
            raise ValueError(f"{w}: remove ({nums['remove']}) must come after appear ({nums['appear']})")
        vel = _pair(d.get("velocity", [0.0, 0.0]), f"{w}.velocity")
        out.append(MovingBox(str(d.get("name", f"obstacle{i}")), x, y, nums["appear"], nums["remove"], vel,
                             nums["stop_after"]))
    return out


@dataclass
class Obstacles:
    """What the range sensors can hit: room walls (inside of a rectangle), boxes, cylinders, moving boxes."""

    room: tuple[float, float, float, float] | None = None  #: x0, x1, y0, y1
    boxes: list[tuple[float, float, float, float]] = field(default_factory=list)  #: x0, x1, y0, y1
    cylinders: list[tuple[float, float, float]] = field(default_factory=list)  #: cx, cy, r
    moving: list[MovingBox] = field(default_factory=list)

    @classmethod
    def from_scene(cls, scene: Any, moving: Sequence[MovingBox] = (),
                   height: float = SENSOR_HEIGHT) -> Obstacles:
        """From a :class:`sim_hw.scene.Scene`: objects whose z range holds ``height`` m (a table top
        above the sonar ring is not seen, as on a real robot)."""
        rm = scene.room
        boxes = [(b.x0, b.x1, b.y0, b.y1) for b in scene.boxes if b.z0 <= height <= b.z1]
        cyl = [(c.cx, c.cy, c.r) for c in scene.cylinders if c.z0 <= height <= c.z1]
        return cls((rm.x0, rm.x1, rm.y0, rm.y1), boxes, cyl, list(moving))

    def boxes_at(self, t: float) -> list[tuple[float, float, float, float]]:
        return self.boxes + [b for b in (m.at(t) for m in self.moving) if b is not None]


def _ray_box(ox: float, oy: float, dx: float, dy: float, b: tuple[float, float, float, float]) -> float:
    """Slab test: distance to the box's surface along the ray (inf if missed); 0 from inside."""
    x0, x1, y0, y1 = b
    if x0 <= ox <= x1 and y0 <= oy <= y1:
        return 0.0
    tmin, tmax = -math.inf, math.inf
    for o, d, lo, hi in ((ox, dx, x0, x1), (oy, dy, y0, y1)):
        if abs(d) < 1e-12:
            if not lo <= o <= hi:
                return math.inf
            continue
        a, c = (lo - o) / d, (hi - o) / d
        if a > c:
            a, c = c, a
        tmin, tmax = max(tmin, a), min(tmax, c)
    if tmax < max(tmin, 0.0):
        return math.inf
    return tmin if tmin >= 0 else math.inf


def ray_distance(obs: Obstacles, t: float, ox: float, oy: float, angle: float) -> float:
    """Distance (m) from (ox, oy) along the world-frame direction ``angle`` to the nearest surface."""
    dx, dy = math.cos(angle), math.sin(angle)
    best = math.inf
    if obs.room is not None:
        x0, x1, y0, y1 = obs.room
        for o, d, lo, hi in ((ox, dx, x0, x1), (oy, dy, y0, y1)):
            if d > 1e-12:
                best = min(best, (hi - o) / d)
            elif d < -1e-12:
                best = min(best, (lo - o) / d)
    for b in obs.boxes_at(t):
        best = min(best, _ray_box(ox, oy, dx, dy, b))
    for cx, cy, r in obs.cylinders:
        fx, fy = ox - cx, oy - cy
        bq = fx * dx + fy * dy
        cq = fx * fx + fy * fy - r * r
        disc = bq * bq - cq
        if cq <= 0:
            best = 0.0
        elif disc >= 0 and -bq - math.sqrt(disc) >= 0:
            best = min(best, -bq - math.sqrt(disc))
    return max(0.0, best)


def beam_range(obs: Obstacles, t: float, pose: tuple[float, float, float], unit: tuple[float, float, float],
               beam_width: float, min_range: float, max_range: float, noise_std: float = 0.0,
               rng: np.random.Generator | None = None, rays: int = 9) -> float:
    """What a sonar at ``unit`` (x m, y m, heading rad; body frame) on a robot at ``pose`` reads: the
    nearest surface over ``rays`` rays spread across ``beam_width`` (rad), plus N(0, noise_std) m,
    within [min_range, max_range] (max_range: no echo)."""
    x, y, th = pose
    ux, uy, uh = unit
    c, s = math.cos(th), math.sin(th)
    ox, oy = x + c * ux - s * uy, y + s * ux + c * uy
    n = max(1, rays)
    best = math.inf
    for i in range(n):
        off = 0.0 if n == 1 else -0.5 * beam_width + beam_width * i / (n - 1)
        best = min(best, ray_distance(obs, t, ox, oy, th + uh + off))
    if best >= max_range:
        return max_range
    if noise_std > 0 and rng is not None:
        best += float(rng.normal(0.0, noise_std))
    return min(max_range, max(min_range, best))


def scan(obs: Obstacles, t: float, pose: tuple[float, float, float], origin: tuple[float, float],
         bearings: Sequence[float], width: float, min_range: float, max_range: float, noise_std: float = 0.0,
         rng: np.random.Generator | None = None, rays: int = 3) -> list[float]:
    """What a planar scanner at ``origin`` (x, y m; body frame) on a robot at ``pose`` reads in each
    sector: centre ``bearings`` (rad, counter-clockwise from the body x axis), ``width`` rad each, the
    nearest surface over ``rays`` rays, with noise, in [min_range, max_range] (max_range: no echo)."""
    unit_x, unit_y = origin
    return [beam_range(obs, t, pose, (unit_x, unit_y, b), width, min_range, max_range, noise_std, rng, rays)
            for b in bearings]


def contact_bumpers(obs: Obstacles, t: float, pose: tuple[float, float, float],
                    footprint: tuple[float, float, float], segments: int = 5, reach: float = 0.005
                    ) -> tuple[int, int]:
    """(front bits, rear bits) of the bumpers touching an obstacle with the robot at ``pose`` and
    ``footprint`` (front, rear, width m): a surface within ``reach`` m of the front (rear) edge presses
    the segment across which it lies (bit 0 = the rightmost seen from behind the robot)."""
    front, rear, width = footprint
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    half = width / 2.0
    bits = [0, 0]
    for edge, (ex, normal) in enumerate(((front, 1.0), (-rear, -1.0))):
        for k in range(segments):
            yb = -half + width * (k + 0.5) / segments
            if normal < 0:
                yb = -yb  # the rear ring's bit 0 is on the robot's left (rightmost seen from behind it)
            px, py = x + c * ex - s * yb, y + s * ex + c * yb
            d = ray_distance(obs, t, px, py, th if normal > 0 else th + math.pi)
            if d <= reach:
                bits[edge] |= 1 << k
    return bits[0], bits[1]


def _seg_point(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    """Distance from the point p to the segment a-b."""
    abx, aby = bx - ax, by - ay
    den = abx * abx + aby * aby
    u = 0.0 if den < 1e-24 else min(1.0, max(0.0, ((px - ax) * abx + (py - ay) * aby) / den))
    return math.hypot(px - (ax + u * abx), py - (ay + u * aby))


def footprint_clearance(obs: Obstacles, t: float, pose: tuple[float, float, float],
                        footprint: tuple[float, float, float]) -> float:
    """Smallest distance (m) between the robot's rectangle at ``pose`` and the obstacles (0 = contact):
    for benchmarks and the fake's contact test. Exact for boxes and walls, 1 mm for cylinders.

    The fake asks it at every step of its loop, so boxes that cannot be nearer than the best so far
    (their distance from the robot's centre less the footprint's circumradius) are skipped."""
    front, rear, width = footprint
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    hw = width / 2
    corners = [(front, hw), (front, -hw), (-rear, -hw), (-rear, hw)]
    wc = [(x + c * a - s * b, y + s * a + c * b) for a, b in corners]
    edges = [(wc[i], wc[(i + 1) % 4]) for i in range(4)]
    radius = math.hypot(max(front, rear), hw)

    def inside_rect(px: float, py: float) -> bool:
        qx, qy = px - x, py - y
        bx, by = c * qx + s * qy, -s * qx + c * qy
        return -rear <= bx <= front and abs(by) <= hw

    best = math.inf
    if obs.room is not None:
        x0, x1, y0, y1 = obs.room
        for px, py in wc:
            best = min(best, px - x0, x1 - px, py - y0, y1 - py)
    boxes = []
    for b in obs.boxes_at(t):
        dx = max(b[0] - x, 0.0, x - b[1])
        dy = max(b[2] - y, 0.0, y - b[3])
        boxes.append((math.hypot(dx, dy) - radius, b))
    boxes.sort(key=lambda e: e[0])
    for lower, b in boxes:
        if lower >= best:
            break  # this box and every later one is farther than what we have
        bc = [(b[0], b[2]), (b[1], b[2]), (b[1], b[3]), (b[0], b[3])]
        if any(b[0] <= px <= b[1] and b[2] <= py <= b[3] for px, py in wc) or any(
                inside_rect(px, py) for px, py in bc):
            return 0.0
        bedges = [(bc[i], bc[(i + 1) % 4]) for i in range(4)]
        for px, py in wc:
            for (ax, ay), (ex, ey) in bedges:
                best = min(best, _seg_point(px, py, ax, ay, ex, ey))
        for px, py in bc:
            for (ax, ay), (ex, ey) in edges:
                best = min(best, _seg_point(px, py, ax, ay, ex, ey))
    for cx, cy, r in obs.cylinders:
        if math.hypot(cx - x, cy - y) - radius - r >= best:
            continue
        if inside_rect(cx, cy):
            return 0.0
        best = min(best, min(_seg_point(cx, cy, ax, ay, ex, ey) for (ax, ay), (ex, ey) in edges) - r)
    return max(0.0, best)


class SonarCycler:
    """The firing order of a Pioneer's sonar banks: ``due(t)`` returns the sonar numbers fired since the
    last call (at most one round of each bank), in firing order."""

    def __init__(self, banks: Sequence[Sequence[int]] = (range(8), range(8, 16)), fire_interval: float = 0.04
                 ) -> None:
        self.banks = [list(b) for b in banks if len(b)]
        self.fire_interval = float(fire_interval)
        self._pos = [0] * len(self.banks)
        self._t: float | None = None

    def due(self, t: float) -> list[int]:
        if self._t is None:
            self._t = t
            return []
        n = int((t - self._t) / self.fire_interval)
        if n <= 0:
            return []
        self._t += n * self.fire_interval
        out = []
        for _ in range(min(n, max(len(b) for b in self.banks))):
            for k, bank in enumerate(self.banks):
                out.append(bank[self._pos[k]])
                self._pos[k] = (self._pos[k] + 1) % len(bank)
        return out
