"""The obstacle guard: a collision monitor between the controller's command and the driver's final limits.

A pure core (arrays in, a decision out) and a small stateful wrapper around it:

* :class:`Footprint` — the robot as a rectangle about its centre of rotation, body frame (REP 103: x
  forward, y left; metres): ``front``, ``rear`` (both > 0) and ``half_width``.
* :class:`SensorSpec` — one range sensor in the body frame: position (m), heading (rad, CCW from x),
  full beam width (rad), ``min_range`` / ``max_range`` (m). A Pioneer sonar, a MAVLink rangefinder and
  one sector of an ``OBSTACLE_DISTANCE`` message are all one of these.
* :class:`GuardConfig` — the zones and timings (see below), per base (``guard:`` of a base file).
* :func:`decide` — the pure decision: (command, obstacle points, stale sensors, contact) → the allowed
  command and a state.
* :class:`CollisionMonitor` — keeps the latest valid reading of each sensor with its age (times are the
  caller's ``clock.monotonic()`` seconds), counts and ignores invalid ones, latches a bumper hit until
  :meth:`CollisionMonitor.clear`, and calls :func:`decide`.

The zones (all measured from the footprint, along the motion the command asks for):

* **stop** — the footprint grown by ``stop_margin`` ahead and behind and ``side_margin`` on the sides.
  A motion that would bring an obstacle point into it (or, for a point already inside, closer) is cut
  to zero: forward and backward travel each look at their own side, because only points the motion
  approaches count. Once the stop zone has stopped travel in one direction, that direction's zone is
  grown by ``stop_hysteresis`` until travel that way is allowed again: a reading that wavers by its
  noise around the zone's edge does not let the robot creep on in centimetre steps (nor the state
  flicker between stopped and moving).
* **slow-down** — the footprint grown by ``slow_margin``: a point inside it that the motion approaches
  scales the command by ``slow_factor``.
* **approach** — the speed is limited so that the robot could go on for ``approach_time`` s at the
  commanded velocity and still stop, at ``deceleration`` m/s², before the stop zone: with ``D`` the
  free travel of the footprint's fastest point along the commanded arc before the stop zone touches
  an obstacle, the footprint speed ``|u1| + |u2|·R`` (R the footprint's circumradius) is kept below
  ``a·(−T + sqrt(T² + 2·D/a))``.
* **rotation in place** (or a translation that was stopped, leaving only its turn) is allowed unless the
  footprint swept over the angle it turns in ``approach_time`` plus its braking angle (at
  ``rotation_deceleration``) comes within ``rotation_margin`` of a point (or, for a point already that
  close, closer).

Slow-down and approach scale u1 and u2 by one common factor (the path is kept, the robot goes slower
along it), stop removes the translation; nothing ever increases |u1| or |u2| or changes their sign.

Sensors: a reading outside [0, max_range + ``range_tolerance``], or not finite, is counted and ignored
(the sensor's previous reading keeps ageing: never "free"). A reading at or beyond ``max_range`` is "no
echo": nothing along that beam. A reading below ``min_range`` is an obstacle at ``min_range``. A
sensor with no valid reading for ``sensor_timeout`` s (or none yet) is stale: a stale sensor blocks
travel toward its side (front-facing: forward; rear-facing: backward; side-facing: both) and every
rotation (its sweep cannot be checked). A bumper (or ledge-IR) contact stops at once and latches:
zero until :meth:`CollisionMonitor.clear` (the user's ``omniservo stop --clear``); after a clear, while
a bumper is still pressed, travel toward its side and rotation stay blocked so the robot can back away.

States: ``free`` (command passed unchanged), ``slowing`` (scaled), ``stopped`` (motion asked and cut to
zero, or a part of it removed), ``latched`` (bumper latch). Standard library and numpy only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

FREE, SLOWING, STOPPED, LATCHED = "free", "slowing", "stopped", "latched"
STATES = (FREE, SLOWING, STOPPED, LATCHED)

_EPS = 1e-4  #: m: a point already inside a zone blocks a motion that brings it this much closer (numerical)
_STEP = 0.01  #: m: the largest displacement of any footprint point between two sampled poses


class GuardConfigError(ValueError):
    """A guard, footprint or sensor description is missing a field or inconsistent; names both."""


@dataclass(frozen=True)
class Footprint:
    """A rectangle about the centre of rotation (m, body frame)."""

    front: float  #: m, centre to front edge
    rear: float  #: m, centre to rear edge (positive)
    half_width: float  #: m

    @property
    def radius(self) -> float:
        """m, the circumradius: the farthest footprint point from the centre of rotation."""
        return math.hypot(max(self.front, self.rear), self.half_width)


@dataclass(frozen=True)
class SensorSpec:
    """One range sensor in the body frame."""

    name: str
    x: float  #: m
    y: float  #: m
    heading: float  #: rad, CCW from the body x axis
    fov: float  #: rad, full beam width
    min_range: float  #: m
    max_range: float  #: m

    @property
    def side(self) -> int:
        """+1 facing forward, -1 facing backward, 0 facing sideways (within 1° of ±90°)."""
        c = math.cos(self.heading)
        return 0 if abs(c) < math.sin(math.radians(1.0)) else (1 if c > 0 else -1)


@dataclass(frozen=True)
class GuardConfig:
    """Zones and timings of the guard (m, s, m/s²); see the module docstring."""

    stop_margin: float = 0.10
    side_margin: float = 0.03
    slow_margin: float = 0.40
    slow_factor: float = 0.5
    approach_time: float = 0.5  #: s (T)
    deceleration: float = 0.3  #: m/s², the base's braking deceleration the approach counts on
    rotation_margin: float = 0.02
    rotation_deceleration: float = 1.7  #: rad/s²
    stop_hysteresis: float = 0.03  #: m added to the stop zone of a direction it has stopped
    sensor_timeout: float = 1.0  #: s
    range_tolerance: float = 0.1  #: m above max_range still read as "no echo"
    beam_samples: int = 3  #: obstacle points per reading, spread over the middle half of the beam
    horizon: float = 3.0  #: m of travel looked ahead
    latch_bumpers: bool = True

    def __post_init__(self) -> None:
        for k in ("stop_margin", "side_margin", "slow_margin", "rotation_margin", "range_tolerance",
                  "stop_hysteresis"):
            v = getattr(self, k)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise GuardConfigError(f"guard.{k} must be a finite number >= 0, got {v!r}")
        for k in ("approach_time", "deceleration", "rotation_deceleration", "sensor_timeout", "horizon"):
            v = getattr(self, k)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise GuardConfigError(f"guard.{k} must be a finite number > 0, got {v!r}")
        if not 0 < self.slow_factor <= 1:
            raise GuardConfigError(f"guard.slow_factor must be in (0, 1], got {self.slow_factor!r}")
        if self.slow_margin < self.stop_margin:
            raise GuardConfigError(
                f"guard.slow_margin ({self.slow_margin}) must be >= guard.stop_margin ({self.stop_margin})")
        if not isinstance(self.beam_samples, int) or not 1 <= self.beam_samples <= 9:
            raise GuardConfigError(f"guard.beam_samples must be an integer 1..9, got {self.beam_samples!r}")


@dataclass(frozen=True)
class Decision:
    """What :func:`decide` allows, and why."""

    u1: float  #: m/s
    u2: float  #: rad/s
    state: str  #: one of STATES
    reason: str = ""  #: e.g. "stop zone: 0.08 m ahead", "stale: sonar3", "bumper front 0x04"
    scale: float = 1.0  #: common factor applied to (u1, u2), 0..1
    nearest: float = math.inf  #: m, smallest clearance between the footprint and an obstacle point
    nearest_bearing: float = math.nan  #: rad, body frame, of that point seen from the centre


# ----------------------------------------------------------------------------------------- geometry


def signed_clearance(px: np.ndarray, py: np.ndarray, fp: Footprint, ahead: float = 0.0, behind: float = 0.0,
                     side: float = 0.0) -> np.ndarray:
    """Signed distance (m) from body-frame points to the footprint grown by ``ahead`` (front), ``behind``
    (rear) and ``side``; negative inside."""
    cx = 0.5 * ((fp.front + ahead) - (fp.rear + behind))
    hx = 0.5 * ((fp.front + ahead) + (fp.rear + behind))
    hy = fp.half_width + side
    qx = np.abs(px - cx) - hx
    qy = np.abs(py) - hy
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    inside = np.minimum(np.maximum(qx, qy), 0.0)
    return outside + inside


def moved_points(px: np.ndarray, py: np.ndarray, u1: float, u2: float, t: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The points (N,) seen from the body frame after moving at the constant twist (u1, u2) for each
    time of ``t`` (T,): arrays (T, N)."""
    t = np.asarray(t, float)[:, None]
    th = u2 * t
    if abs(u2) < 1e-9:
        bx, by = u1 * t, np.zeros_like(t)
    else:
        bx, by = (u1 / u2) * np.sin(th), (u1 / u2) * (1.0 - np.cos(th))
    dx, dy = px[None, :] - bx, py[None, :] - by
    c, s = np.cos(th), np.sin(th)
    return c * dx + s * dy, -s * dx + c * dy


def free_time(px: np.ndarray, py: np.ndarray, fp: Footprint, u1: float, u2: float, t_max: float,
              ahead: float, behind: float, side: float) -> float:
    """How long (s, up to ``t_max``) the twist (u1, u2) can be held before a point comes into the
    footprint grown by the margins, or a point already in that zone comes any closer (``_EPS``) to the
    footprint itself (to its centre, for a point inside the footprint). 0 = blocked now."""
    if px.size == 0 or t_max <= 0:
        return t_max
    speed = abs(u1) + abs(u2) * fp.radius
    if speed <= 1e-9:
        return t_max
    n = max(2, min(2000, int(math.ceil(speed * t_max / _STEP)) + 1))
    t = np.linspace(0.0, t_max, n)
    mx, my = moved_points(px, py, u1, u2, t)
    zone = signed_clearance(mx, my, fp, ahead, behind, side)
    bare = signed_clearance(mx, my, fp)
    cx = 0.5 * (fp.front - fp.rear)
    core = np.hypot(mx - cx, my)
    in_zone = zone[0] < 0.0
    inside = bare[0] < 0.0  # strictly: a point on the edge must not come any closer to it
    closer = np.where(inside[None, :], core < core[0][None, :] - _EPS, bare < bare[0][None, :] - _EPS)
    hit = np.where(in_zone[None, :], closer, zone < 0.0)
    hit[0] = False
    rows = np.nonzero(hit.any(axis=1))[0]
    if rows.size == 0:
        return t_max
    return float(t[rows[0] - 1])


def reading_points(spec: SensorSpec, rng: float, samples: int) -> list[tuple[float, float]]:
    """Body-frame obstacle points of one valid reading (``rng`` m, below max_range)."""
    r = max(rng, spec.min_range)
    if samples <= 1 or spec.fov <= 0:
        angles = [spec.heading]
    else:
        half = 0.25 * spec.fov
        angles = [spec.heading - half + 2 * half * i / (samples - 1) for i in range(samples)]
    return [(spec.x + r * math.cos(a), spec.y + r * math.sin(a)) for a in angles]


# ----------------------------------------------------------------------------------------- the decision


def approach_speed(distance: float, time_s: float, decel: float) -> float:
    """The largest speed v (m/s) with v·T + v²/(2a) <= distance (m): held for T s and then braked at a,
    it stops within ``distance``."""
    if distance <= 0:
        return 0.0
    return decel * (-time_s + math.sqrt(time_s * time_s + 2.0 * distance / decel))


def decide(
    u1: float,
    u2: float,
    points: np.ndarray,
    fp: Footprint,
    cfg: GuardConfig,
    *,
    stale_sides: frozenset[int] = frozenset(),
    stale_names: Sequence[str] = (),
    contact_sides: frozenset[int] = frozenset(),
    latched: bool = False,
    latch_reason: str = "",
    held: int = 0,
) -> Decision:
    """The allowed command for (u1 m/s, u2 rad/s) given obstacle ``points`` ((N, 2), m, body frame),
    the sides (+1 front, -1 rear, 0 both) of stale sensors and of pressed bumpers, and the latch.
    ``held``: the direction of travel (+1 forward, -1 backward, 0 none) the stop zone stopped last:
    its stop zone is grown by ``cfg.stop_hysteresis``."""
    pts = np.asarray(points, float).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    px, py = pts[:, 0], pts[:, 1]
    nearest, bearing = math.inf, math.nan
    if px.size:
        d = signed_clearance(px, py, fp)
        i = int(np.argmin(d))
        nearest, bearing = max(0.0, float(d[i])), math.atan2(float(py[i]), float(px[i]))

    def out(a: float, b: float, state: str, reason: str, scale: float) -> Decision:
        return Decision(a, b, state, reason, scale, nearest, bearing)

    if not (math.isfinite(u1) and math.isfinite(u2)):
        return out(0.0, 0.0, STOPPED, "non-finite command", 0.0)
    if latched:
        return out(0.0, 0.0, LATCHED, latch_reason or "bumper latch", 0.0)
    if u1 == 0.0 and u2 == 0.0:
        return out(0.0, 0.0, FREE, "", 1.0)

    direction = 1 if u1 > 0 else -1 if u1 < 0 else 0
    reasons: list[str] = []
    scale = 1.0
    keep_turn = False
    if direction:
        blocked_sides = {s for s in (stale_sides | contact_sides) if s in (direction, 0)}
        if blocked_sides:
            what = "bumper" if (contact_sides & {direction, 0}) else "stale: " + ", ".join(stale_names)
            reasons.append(what)
            scale = 0.0
        else:
            speed = max(abs(u1) + abs(u2) * fp.radius, 1e-9)
            t_max = cfg.horizon / speed
            margin = cfg.stop_margin + (cfg.stop_hysteresis if held == direction else 0.0)
            ahead = margin if direction > 0 else 0.0
            behind = margin if direction < 0 else 0.0
            t_stop = free_time(px, py, fp, u1, u2, t_max, ahead, behind, cfg.side_margin)
            if t_stop <= 0.0:
                scale = 0.0
                reasons.append(f"stop zone: {nearest:.2f} m")
            else:
                if t_stop < t_max:
                    v_ok = approach_speed(speed * t_stop, cfg.approach_time, cfg.deceleration)
                    if v_ok < speed:
                        scale = v_ok / speed
                        reasons.append(f"approach: {speed * t_stop:.2f} m free")
                s_ahead = cfg.slow_margin if direction > 0 else 0.0
                s_behind = cfg.slow_margin if direction < 0 else 0.0
                slow_side = cfg.side_margin + (cfg.slow_margin - cfg.stop_margin)
                t_short = min(t_max, 0.05 / speed)
                if free_time(px, py, fp, u1, u2, t_short, s_ahead, s_behind, slow_side) <= 0.0:
                    if cfg.slow_factor < scale:
                        scale = cfg.slow_factor
                        reasons.append(f"slow zone: {nearest:.2f} m")
        if scale <= 0.0:
            keep_turn = u2 != 0.0
            scale = 0.0
    turn = u2 if (direction == 0 or keep_turn) else 0.0
    if abs(turn) < 1e-9:  # no turn to speak of (and nothing to divide by)
        turn = 0.0
    if turn != 0.0:
        if stale_sides or contact_sides:
            what = "bumper" if contact_sides else "stale: " + ", ".join(stale_names)
            reasons.append(f"rotation blocked ({what})")
            turn = 0.0
        else:
            w = abs(turn)
            angle = w * cfg.approach_time + w * w / (2.0 * cfg.rotation_deceleration)
            t_rot = min(angle, 2 * math.pi) / w
            m = cfg.rotation_margin
            if free_time(px, py, fp, 0.0, turn, t_rot, m, m, m) < t_rot:
                reasons.append("rotation blocked: swept footprint")
                turn = 0.0
    if direction and scale > 0.0:
        a, b = u1 * scale, u2 * scale
        state = FREE if scale >= 1.0 else SLOWING
        return out(a, b, state, "; ".join(reasons), scale)
    a, b = 0.0, turn
    state = STOPPED if (a, b) != (u1, u2) else FREE
    return out(a, b, state, "; ".join(reasons), 1.0 if state == FREE else 0.0)


# ----------------------------------------------------------------------------------------- the monitor


@dataclass
class GuardStatus:
    """The monitor's counters and latest decision (for the bus, the log and tests)."""

    decision: Decision = field(default_factory=lambda: Decision(0.0, 0.0, FREE))
    readings: int = 0  #: valid readings taken
    invalid: int = 0  #: readings counted and ignored (out of range, unknown sensor, not finite)
    stale: tuple[str, ...] = ()  #: names of the stale sensors at the last decision
    latched: bool = False
    latch_reason: str = ""


class CollisionMonitor:
    """The guard's state around :func:`decide`. Times are seconds of the caller's monotonic clock.

    ``CollisionMonitor.for_base(config)`` builds it from a loaded base configuration (None when that
    base has no sensors or its guard is switched off)."""

    @classmethod
    def for_base(cls, config) -> CollisionMonitor | None:  # config: robot_driver.models.BaseConfig
        s = getattr(config, "sensors", None)
        if s is None or not s.enabled:
            return None
        return cls(s.footprint, s.specs, s.guard)

    def __init__(self, footprint: Footprint, sensors: Sequence[SensorSpec], config: GuardConfig) -> None:
        self.footprint = footprint
        self.sensors = tuple(sensors)
        self.config = config
        self._last: list[tuple[float, float] | None] = [None] * len(self.sensors)  # (range m, time s)
        self._pressed = (0, 0)
        self._held = 0  # the direction the stop zone stopped last (its zone grown by the hysteresis)
        self.status = GuardStatus()

    def reading(self, index: int, rng: float, t: float) -> bool:
        """Take one reading of sensor ``index`` (``rng`` m) at time ``t`` s. Returns False, and counts
        it, when it is ignored (unknown sensor, out of range, not finite)."""
        cfg = self.config
        if not (isinstance(index, int) and 0 <= index < len(self.sensors)):
            self.status.invalid += 1
            return False
        s = self.sensors[index]
        try:
            r = float(rng)
        except (TypeError, ValueError):
            self.status.invalid += 1
            return False
        if not math.isfinite(r) or r < 0.0 or r > s.max_range + cfg.range_tolerance or not math.isfinite(t):
            self.status.invalid += 1
            return False
        self._last[index] = (r, float(t))
        self.status.readings += 1
        return True

    def invalid(self, n: int = 1) -> None:
        """Count ``n`` readings or packets the caller could not decode (they are ignored)."""
        self.status.invalid += int(n)

    def bumpers(self, front: int, rear: int) -> None:
        """The bumper (and ledge-IR, as front contact) bit masks now; a new contact latches."""
        front, rear = int(front), int(rear)
        new_hit = (front and not self._pressed[0]) or (rear and not self._pressed[1])
        if self.config.latch_bumpers and new_hit:
            if not self.status.latched:
                self.status.latched = True
                parts = [f"front 0x{front:02x}"] if front else []
                parts += [f"rear 0x{rear:02x}"] if rear else []
                self.status.latch_reason = "bumper " + ", ".join(parts)
        self._pressed = (front, rear)

    def clear(self) -> bool:
        """Release the bumper latch (the user's explicit action). Returns True if it was latched."""
        was = self.status.latched
        self.status.latched = False
        self.status.latch_reason = ""
        return was

    @property
    def latched(self) -> bool:
        return self.status.latched

    def points(self, now: float) -> tuple[np.ndarray, list[int]]:
        """Obstacle points (N, 2) from the fresh readings, and the indexes of the stale sensors."""
        cfg = self.config
        pts: list[tuple[float, float]] = []
        stale: list[int] = []
        for i, (s, last) in enumerate(zip(self.sensors, self._last, strict=True)):
            if last is None or now - last[1] > cfg.sensor_timeout or now < last[1] - cfg.sensor_timeout:
                stale.append(i)
                continue
            r = last[0]
            if r >= s.max_range:
                continue
            pts.extend(reading_points(s, r, cfg.beam_samples))
        return np.asarray(pts, float).reshape(-1, 2), stale

    def limit(self, u1: float, u2: float, now: float) -> Decision:
        """The allowed command for (u1, u2) at time ``now``; also kept in :attr:`status`."""
        pts, stale = self.points(now)
        sides = frozenset(self.sensors[i].side for i in stale)
        contact = frozenset(s for s, bits in ((1, self._pressed[0]), (-1, self._pressed[1])) if bits)
        names = [self.sensors[i].name for i in stale]
        shown = names if len(names) <= 4 else names[:4] + [f"+{len(names) - 4} more"]
        d = decide(u1, u2, pts, self.footprint, self.config, stale_sides=sides, stale_names=shown,
                   contact_sides=contact, latched=self.status.latched, latch_reason=self.status.latch_reason,
                   held=self._held)
        direction = 1 if u1 > 0 else -1 if u1 < 0 else 0
        if direction and math.isfinite(u1) and not self.status.latched:
            if d.u1 == 0.0 and d.reason.startswith("stop zone"):
                self._held = direction
            elif d.u1 != 0.0 and direction == self._held:
                self._held = 0  # travel that way is allowed again
        self.status.decision = d
        self.status.stale = tuple(names)
        return d
