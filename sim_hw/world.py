"""A differential-drive robot on a plane: the ground truth the fake bases and the fake camera share.

Frames and units:

* ``true_pose`` is (x, y, theta) in the WORLD frame of the project (the paper's goal robot frame: the
  goal pose is (0, 0, pi/2)), metres and radians, theta from the world x axis, counter-clockwise.
  It is ground truth, for logs and tests only: a base never reports it.
* ``odometry()`` is what the wheel encoders integrate, in the base's own odometry frame: (0, 0, 0) at
  boot (or at :meth:`DiffDriveWorld.reset_odometry`), x forward at that instant, y left (REP 103).
  It drifts from the truth through wheel slip, encoder noise and a wrong wheel-base estimate.
* Commands: forward speed v (m/s) and yaw rate w (rad/s, counter-clockwise positive), or the two wheel
  speeds (m/s, positive forward).

Everything is deterministic for a given ``seed`` and sequence of calls: time only advances in
:meth:`DiffDriveWorld.step`. The world is thread-safe (one lock), so a fake base's thread and a
simulation loop may share it.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import yaml

from robot_driver.safe_yaml import load_yaml

__all__ = ["DiffDriveWorld", "Pose2D", "WorldConfig", "wrap_angle"]


def wrap_angle(a: float) -> float:
    """Wrap an angle (rad) to (-pi, pi]."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


class Pose2D(NamedTuple):
    """A planar pose: x, y (m), theta (rad, wrapped to (-pi, pi])."""

    x: float
    y: float
    theta: float


@dataclass
class WorldConfig:
    """Parameters of the simulated robot. All SI: m, m/s, m/s², rad/s, rad/s², s.

    Build it with keyword arguments, :meth:`from_dict` or :meth:`from_yaml`. A key that is not a field,
    or a value of the wrong kind, raises ``ValueError`` naming the key.
    """

    wheel_base: float = 0.357  #: m, distance between the wheel contact points (P3-DX: 2/DiffConvFactor)
    max_v: float = 1.2  #: m/s, the physical limit of |forward speed|
    max_w: float = 5.236  #: rad/s, the physical limit of |yaw rate| (300 deg/s)
    max_wheel_speed: float = 1.5  #: m/s, limit of each wheel's |speed|
    max_acc_v: float = 0.5  #: m/s², forward acceleration (speeding up)
    max_dec_v: float = 0.5  #: m/s², forward deceleration (slowing down)
    max_acc_w: float = 2.0  #: rad/s², yaw acceleration
    max_dec_w: float = 2.0  #: rad/s², yaw deceleration
    estop_dec_v: float = 2.0  #: m/s², deceleration of an emergency stop
    estop_dec_w: float = 8.0  #: rad/s², yaw deceleration of an emergency stop
    latency: float = 0.0  #: s, actuation latency: a command takes effect this long after it is given
    slip_left: float = 0.0  #: fraction of the left wheel's motion lost to slip (systematic)
    slip_right: float = 0.0  #: fraction of the right wheel's motion lost to slip (systematic)
    slip_std: float = 0.01  #: fraction, std of random slip per second^-1/2 (a random walk per metre)
    encoder_noise_std: float = 0.002  #: fraction of each encoder increment, std (white)
    ticks_per_metre: float = 2061.86  #: encoder ticks per metre of wheel travel (P3-DX: 1/0.485 mm)
    odom_wheel_base_scale: float = 1.0  #: wheel base the odometry assumes / the true one
    seed: int = 0  #: random seed (slip and encoder noise)
    start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)  #: m, m, rad in the world frame
    max_substep: float = 0.005  #: s, longest integration step inside :meth:`DiffDriveWorld.step`

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "start_pose":
                try:
                    pose = tuple(float(c) for c in v)
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"world config: start_pose must be [x, y, theta], got {v!r}") from exc
                if len(pose) != 3 or not all(math.isfinite(c) for c in pose):
                    raise ValueError(f"world config: start_pose must be 3 finite numbers [x, y, theta], "
                                     f"got {v!r}")
                self.start_pose = pose  # type: ignore[assignment]
            elif f.name == "seed":
                if isinstance(v, bool) or not isinstance(v, int):
                    raise ValueError(f"world config: seed must be an integer, got {v!r}")
            else:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ValueError(f"world config: {f.name} must be a finite number, got {v!r}")
                setattr(self, f.name, float(v))
        positive = ("wheel_base", "max_v", "max_w", "max_wheel_speed", "max_acc_v", "max_dec_v",
                    "max_acc_w", "max_dec_w", "estop_dec_v", "estop_dec_w", "ticks_per_metre",
                    "odom_wheel_base_scale", "max_substep")
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"world config: {name} must be > 0, got {getattr(self, name)!r}")
        for name in ("latency", "slip_std", "encoder_noise_std"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"world config: {name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("slip_left", "slip_right"):
            if not -1.0 < getattr(self, name) < 1.0:
                raise ValueError(f"world config: {name} must be a fraction in (-1, 1), "
                                 f"got {getattr(self, name)!r}")

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None, source: str = "world config") -> WorldConfig:
        """From a mapping of field names (a ``world:`` section of a scenario, say)."""
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise ValueError(f"{source}: expected a mapping of world parameters, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{source}: unknown key(s) {', '.join(map(str, unknown))}; "
                             f"known: {', '.join(sorted(known))}")
        try:
            return cls(**d)
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from exc

    @classmethod
    def from_yaml(cls, path: str | Path, section: str | None = None) -> WorldConfig:
        """From a YAML file; ``section`` picks a top-level key (e.g. ``"world"``) if given."""
        p = Path(path)
        try:
            data = load_yaml(p)
        except yaml.YAMLError as exc:
            raise ValueError(f"{p}: not valid YAML: {exc}") from exc
        if section is not None:
            if not isinstance(data, dict) or section not in data:
                raise ValueError(f"{p}: no top-level key {section!r}")
            data = data[section]
        return cls.from_dict(data, source=str(p))

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["start_pose"] = list(self.start_pose)
        return d


@dataclass
class _Wheel:
    """Per-wheel state: encoder count and the fractional tick not yet counted."""

    ticks: int = 0
    frac: float = 0.0
    slip_walk: float = 0.0  #: random-walk part of the slip fraction
    stalled: bool = False


@dataclass
class _Pending:
    t_apply: float
    v: float
    w: float


@dataclass
class _State:
    x: float
    y: float
    theta: float
    ox: float = 0.0
    oy: float = 0.0
    otheta: float = 0.0
    v: float = 0.0  #: motor forward speed (what the drives do), m/s
    w: float = 0.0  #: motor yaw rate, rad/s
    v_target: float = 0.0
    w_target: float = 0.0
    true_v: float = 0.0
    true_w: float = 0.0
    odom_v: float = 0.0
    odom_w: float = 0.0
    meas_left: float = 0.0
    meas_right: float = 0.0
    estop: bool = False
    pending: deque[_Pending] = field(default_factory=deque)


class DiffDriveWorld:
    """A differential-drive robot with acceleration limits, latency, slip and noisy encoders.

    ``DiffDriveWorld(config)`` with a :class:`WorldConfig`, a dict, or None (defaults).
    """

    def __init__(self, config: WorldConfig | dict[str, Any] | None = None) -> None:
        if config is None or isinstance(config, dict):
            config = WorldConfig.from_dict(config)
        self.config: WorldConfig = config
        self._lock = threading.RLock()
        self._rng = np.random.default_rng(config.seed)
        x, y, th = config.start_pose
        self._s = _State(x=x, y=y, theta=wrap_angle(th))
        self._left = _Wheel()
        self._right = _Wheel()
        self._t = 0.0
        # Current acceleration limits (a base may change them: ARCOS SETA/SETRA).
        self.acc_v = config.max_acc_v
        self.dec_v = config.max_dec_v
        self.acc_w = config.max_acc_w
        self.dec_w = config.max_dec_w
        #: Bumper bit masks (bits 0..6), set by faults; the world does not move them by itself.
        self.bumpers_front = 0
        self.bumpers_rear = 0

    # ----------------------------------------------------------------- commands
    @property
    def lock(self) -> threading.RLock:
        return self._lock

    def command(self, v: float, w: float) -> None:
        """Ask for forward speed ``v`` (m/s) and yaw rate ``w`` (rad/s, CCW positive).

        Clamped to the physical limits; takes effect after ``config.latency`` of simulated time and is
        then reached under the acceleration limits. Clears an emergency stop.
        """
        if not (math.isfinite(v) and math.isfinite(w)):
            raise ValueError(f"world command: v and w must be finite, got v={v!r}, w={w!r}")
        c = self.config
        v = max(-c.max_v, min(c.max_v, float(v)))
        w = max(-c.max_w, min(c.max_w, float(w)))
        # Each wheel within its own limit: scale both down together, keeping the curvature.
        half = 0.5 * c.wheel_base
        peak = max(abs(v - w * half), abs(v + w * half))
        if peak > c.max_wheel_speed:
            k = c.max_wheel_speed / peak
            v, w = v * k, w * k
        with self._lock:
            self._s.estop = False
            if c.latency > 0.0:
                self._s.pending.append(_Pending(self._t + c.latency, v, w))
            else:
                self._s.pending.clear()
                self._s.v_target, self._s.w_target = v, w

    def set_wheel_targets(self, v_left: float, v_right: float) -> None:
        """Ask for wheel speeds (m/s, positive forward); same as ``command`` with the unicycle values."""
        b = self.config.wheel_base
        self.command(0.5 * (v_left + v_right), (v_right - v_left) / b)

    def stop(self) -> None:
        """Command zero velocity (normal deceleration, after the latency)."""
        self.command(0.0, 0.0)

    def emergency_stop(self) -> None:
        """Stop now at the emergency decelerations, bypassing latency and pending commands."""
        with self._lock:
            self._s.pending.clear()
            self._s.v_target = self._s.w_target = 0.0
            self._s.estop = True

    def set_accelerations(self, acc_v: float | None = None, dec_v: float | None = None,
                          acc_w: float | None = None, dec_w: float | None = None) -> None:
        """Change the acceleration limits in use (m/s², rad/s²); None keeps a value. Must be > 0."""
        with self._lock:
            for name, val in (("acc_v", acc_v), ("dec_v", dec_v), ("acc_w", acc_w), ("dec_w", dec_w)):
                if val is None:
                    continue
                if not (math.isfinite(val) and val > 0.0):
                    raise ValueError(f"world: {name} must be a finite number > 0, got {val!r}")
                setattr(self, name, float(val))

    def set_stall(self, left: bool, right: bool) -> None:
        """Stall a wheel (it cannot turn: no motion, no encoder counts) or release it."""
        with self._lock:
            self._left.stalled = bool(left)
            self._right.stalled = bool(right)

    @property
    def stalled(self) -> tuple[bool, bool]:
        """(left, right) stall flags."""
        return self._left.stalled, self._right.stalled

    def reset_odometry(self) -> None:
        """Set the odometry pose to (0, 0, 0) here (ARCOS SETO); the encoders keep counting."""
        with self._lock:
            self._s.ox = self._s.oy = self._s.otheta = 0.0

    def set_true_pose(self, x: float, y: float, theta: float) -> None:
        """Teleport the robot (world frame, m and rad); odometry is not touched. For tests and scenarios."""
        with self._lock:
            self._s.x, self._s.y, self._s.theta = float(x), float(y), wrap_angle(float(theta))

    # ----------------------------------------------------------------- time
    @property
    def time(self) -> float:
        """Simulated time since the start, s."""
        return self._t

    def step(self, dt: float) -> None:
        """Advance the simulation by ``dt`` seconds (split into sub-steps of at most ``max_substep``)."""
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"world step: dt must be a finite number >= 0, got {dt!r}")
        with self._lock:
            n = max(1, math.ceil(dt / self.config.max_substep - 1e-9)) if dt > 0 else 0
            for _ in range(n):
                self._substep(dt / n)

    def _ramp(self, cur: float, target: float, acc: float, dec: float, h: float) -> float:
        if target == cur:
            return cur
        # Speeding up = moving away from zero in the same direction; anything else is slowing down.
        speeding_up = (cur >= 0.0 and target > cur) or (cur <= 0.0 and target < cur)
        if speeding_up:
            lim = acc * h
        else:
            lim = dec * h
            if cur != 0.0 and (target > 0.0) != (cur > 0.0) and target != 0.0:
                # Reversing: decelerate to zero first at the decel limit, then accelerate.
                nxt = cur - math.copysign(min(abs(cur), lim), cur)
                if nxt != 0.0:
                    return nxt
                rest = h - abs(cur) / dec
                return math.copysign(min(abs(target), acc * rest), target)
        d = target - cur
        return target if abs(d) <= lim else cur + math.copysign(lim, d)

    def _substep(self, h: float) -> None:
        c, s = self.config, self._s
        t_end = self._t + h
        while s.pending and s.pending[0].t_apply <= t_end + 1e-12:
            p = s.pending.popleft()
            s.v_target, s.w_target = p.v, p.w
        v0, w0 = s.v, s.w
        if s.estop:
            s.v = self._ramp(s.v, 0.0, c.estop_dec_v, c.estop_dec_v, h)
            s.w = self._ramp(s.w, 0.0, c.estop_dec_w, c.estop_dec_w, h)
        else:
            s.v = self._ramp(s.v, s.v_target, self.acc_v, self.dec_v, h)
            s.w = self._ramp(s.w, s.w_target, self.acc_w, self.dec_w, h)
        # Mean drive speeds over the sub-step (exact for a constant-acceleration ramp).
        vm, wm = 0.5 * (v0 + s.v), 0.5 * (w0 + s.w)
        half = 0.5 * c.wheel_base
        motor_l = vm - wm * half
        motor_r = vm + wm * half
        if self._left.stalled:
            motor_l = 0.0
        if self._right.stalled:
            motor_r = 0.0

        # Random slip: a bounded random walk of the slip fraction, per wheel.
        if c.slip_std > 0.0:
            kick = self._rng.normal(0.0, c.slip_std * math.sqrt(h), size=2)
            self._left.slip_walk = 0.98 * self._left.slip_walk + float(kick[0])
            self._right.slip_walk = 0.98 * self._right.slip_walk + float(kick[1])
        slip_l = min(0.95, max(-0.95, c.slip_left + self._left.slip_walk))
        slip_r = min(0.95, max(-0.95, c.slip_right + self._right.slip_walk))

        # Ground truth: the wheel surface turns at motor speed, the contact point slips.
        dl_true = motor_l * h * (1.0 - slip_l)
        dr_true = motor_r * h * (1.0 - slip_r)
        s.x, s.y, s.theta = self._integrate(s.x, s.y, s.theta, dl_true, dr_true, c.wheel_base)
        s.true_v = 0.5 * (dl_true + dr_true) / h
        s.true_w = (dr_true - dl_true) / c.wheel_base / h

        # Encoders: count the wheel's turning (not the slip), with noise, in whole ticks.
        dl_enc, dr_enc = motor_l * h, motor_r * h
        if c.encoder_noise_std > 0.0:
            nz = self._rng.normal(0.0, c.encoder_noise_std, size=2)
            dl_enc *= 1.0 + float(nz[0])
            dr_enc *= 1.0 + float(nz[1])
        tl = self._count(self._left, dl_enc)
        tr = self._count(self._right, dr_enc)
        dl_odo = tl / c.ticks_per_metre
        dr_odo = tr / c.ticks_per_metre
        b_odo = c.wheel_base * c.odom_wheel_base_scale
        s.ox, s.oy, s.otheta = self._integrate(s.ox, s.oy, s.otheta, dl_odo, dr_odo, b_odo)
        s.meas_left = dl_enc / h
        s.meas_right = dr_enc / h
        s.odom_v = 0.5 * (s.meas_left + s.meas_right)
        s.odom_w = (s.meas_right - s.meas_left) / b_odo
        self._t = t_end

    def _count(self, wheel: _Wheel, d: float) -> int:
        total = wheel.frac + d * self.config.ticks_per_metre
        n = math.floor(total) if total >= 0 else -math.floor(-total)
        wheel.frac = total - n
        wheel.ticks += n
        return n

    @staticmethod
    def _integrate(x: float, y: float, th: float, dl: float, dr: float, b: float) -> tuple[float, float,
                                                                                          float]:
        ds = 0.5 * (dl + dr)
        dth = (dr - dl) / b
        if abs(dth) < 1e-9:
            x += ds * math.cos(th + 0.5 * dth)
            y += ds * math.sin(th + 0.5 * dth)
        else:
            r = ds / dth
            x += r * (math.sin(th + dth) - math.sin(th))
            y -= r * (math.cos(th + dth) - math.cos(th))
        return x, y, wrap_angle(th + dth)

    # ----------------------------------------------------------------- readings
    @property
    def true_pose(self) -> Pose2D:
        """Ground truth (x, y, theta) in the world frame (m, rad). For logs and tests only."""
        with self._lock:
            return Pose2D(self._s.x, self._s.y, self._s.theta)

    @property
    def true_velocity(self) -> tuple[float, float]:
        """Ground-truth (v, w) over the last sub-step: forward m/s, yaw rate rad/s CCW."""
        with self._lock:
            return self._s.true_v, self._s.true_w

    @property
    def motor_velocity(self) -> tuple[float, float]:
        """(v, w) the drives are producing now (before slip; after the ramps), m/s and rad/s."""
        with self._lock:
            return self._s.v, self._s.w

    @property
    def target_velocity(self) -> tuple[float, float]:
        """(v, w) the drives are ramping to (latency already elapsed), m/s and rad/s."""
        with self._lock:
            return self._s.v_target, self._s.w_target

    @property
    def moving(self) -> bool:
        """True while the drives turn (or are about to)."""
        with self._lock:
            s = self._s
            return bool(s.v or s.w or s.v_target or s.w_target or s.pending)

    def odometry(self) -> Pose2D:
        """Encoder-integrated pose in the base's odometry frame (m, rad); starts at (0, 0, 0)."""
        with self._lock:
            return Pose2D(self._s.ox, self._s.oy, self._s.otheta)

    @property
    def odometry_velocity(self) -> tuple[float, float]:
        """(v, w) as the encoders measure them over the last sub-step, m/s and rad/s CCW."""
        with self._lock:
            return self._s.odom_v, self._s.odom_w

    @property
    def wheel_speeds_measured(self) -> tuple[float, float]:
        """(left, right) wheel speeds the encoders measure, m/s (what an ARCOS SIP reports)."""
        with self._lock:
            return self._s.meas_left, self._s.meas_right

    @property
    def encoder_ticks(self) -> tuple[int, int]:
        """Cumulative (left, right) encoder counts since boot, unwrapped (``ticks_per_metre`` each)."""
        with self._lock:
            return self._left.ticks, self._right.ticks
