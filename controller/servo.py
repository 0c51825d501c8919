"""The servo controller: the phase machine around the two-step law, with saturation and safety.

``ServoController(config).update(measurement, now_ns) -> Command`` is a pure state machine (no clocks,
no I/O): the caller passes the time. Phases: start -> (rotate) -> step1 -> (align) -> step2 -> done;
``restart()`` begins again from start (a new run toward the same goal, in the same process).

Modes:

* ``paper`` — the equations as published: step 1 eqs. (16), (17), (13) until |y1|, |y2| < tau_v, step 2
  eq. (19) with the live epipole, a fixed preliminary rotation only when y1 is about 0 at the start.
* ``robust`` (the default) — the same laws with: the goal's axis taken modulo pi (a robot behind the goal
  converges to the other half of the axis, u1 sign flipped, and finishes step 2 forward); a preliminary
  rotation putting y1 at -sign(y2)·alpha (45°), then step 1 with u1 and d_hat' of eqs. (16), (13) while
  the heading holds y1 there (|sin y1| stays >= sin alpha and the robot spirals toward the axis, d
  decreasing), time-scaled so that y2 moves by a bounded fraction of itself per measurement; a rotation
  in place once y2 reaches 0 (no division by a vanishing sin y1); step 2 with its direction
  fixed by the half of the axis (never by a noisy epipole sign), heading held from the relative rotation
  y1 - y2, lateral steering on y2 until s is below ``steer_min_s`` (a short baseline included), reversal
  if s grows, a final heading alignment, and restarts (iterative refinement) when step 2 ends above
  tolerance.

  Actuation of the base (``config.limits``, normally the base configuration's): rotations in place
  never ask a yaw rate below the base's resolution ``w_quantum`` (ARCOS RVEL is an integer in deg/s,
  so k_rot·err below 1 °/s would be sent as 0 and the final alignment would never end), step 2 never a
  non-zero speed below ``v_quantum``; step 1 slows near the goal axis so that braking at
  ``stop_margin·max_acc_v`` moves y2 by less than what is left of it, and step 2 keeps
  |u1| <= sqrt(2·stop_margin·max_acc_v·|s|/s_per_metre) (|s|/s_per_metre is a lower bound of the
  distance), so the robot can stop on the axis and on the goal instead of overshooting them. Step 1's
  bounds take the distance as at least ``good_min_distance`` while the vision says "good": abeam of the
  goal s is 0 at any distance, and |s|/s_per_metre alone stopped a robot 2.3 m from the goal for good.

  s may be signed (the vision pipeline's s is > 0 ahead of the goal along its forward axis, < 0 behind
  it) or not: step 2 latches the sign s has when it starts, drives toward the goal while the trimmed
  mean of s keeps it and back as soon as it changes (passed the goal along the axis), at k_t·|s|; with
  the robot facing the goal's forward axis that is u1 = -k_t·s for the signed s, without the reversals
  the noise of a single s near the goal would cause. The stop uses the trimmed mean of s, and while it counts
  the measurements below tolerance the law keeps running (no halt before done).

In both modes (u1, u2, d_hat') are scaled by one common positive factor to meet the speed and
acceleration limits (the path is unchanged), and a missing, stale, invalid or degenerate measurement gives
a zero command with the phase held. Nothing non-finite ever leaves :meth:`ServoController.update`.

The controller never sees sensor data, only the state of the driver's obstacle guard
(:meth:`ServoController.guard`: "free", "slowing", "stopped", "latched"): while the guard holds the
robot ("stopped" or "latched") the law runs on (nothing moves, the guard cuts it); after
``blocked_timeout`` s of that the run ends in phase ``blocked`` (zero command, terminal like ``done``),
so a box on the path ends the run as blocked instead of a timeout or a crash.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import replace

from controller.config import ControllerConfig
from controller.law import common_scale, odd_power, step1_paper, step2_paper, wrap
from controller.types import INVALID_QUALITIES, Command, Measurement, Phase

DEG = math.pi / 180.0
_MAX_LOG_STEP = 5.0  #: bound of one d_hat update, in log units (d_hat stays finite and positive)


#: Measurement qualities whose y2 steers step 2 (not "too_few_features" or "lost")
_STEER_QUALITIES = ("good", "short_baseline")


def _finite(*xs: float) -> bool:
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in xs)


class ServoController:
    """The two-step visual servo. Not thread-safe; one loop owns it."""

    def __init__(self, config: ControllerConfig):
        self.config = config
        self.restarts = 0  #: how many times :meth:`restart` was called
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the start phase, d_hat = d_hat0, all latches cleared."""
        self._phase = Phase.START
        self.d_hat = self.config.d_hat0
        self._last_ns: int | None = None
        self._last_stamp: int | None = None
        self._period = 0.0  #: s, measured period between measurements
        self._prev = (0.0, 0.0)
        self._half = 1  # +1: the goal axis ahead of the goal (y > 0); -1: the half behind it
        self._rot_target = 0.0
        self._last_y2p: float | None = None
        self._y2_prev: float | None = None
        self._y2_rate = 0.0
        self._dir = 0  # step-2 direction of u1, latched
        self._s_min = math.inf
        self._s_hist: list[float] = []
        self._y2_f: float | None = None
        self._rising = 0
        self._below = 0
        self._flips = 0
        self.refinements = 0
        self._final_align = False
        self._s_sign = 1.0  # sign of s at the start of step 2 (s * this > 0 on the side it started from)
        self._floor = (0.0, 0.0)  # |u1|, |u2| the current command must not fall below (base resolution)
        self._held_since: int | None = None  # ns: the guard has held the robot since then (None: it does not)

    def restart(self) -> Phase:
        """Go again toward the same goal from the start phase ("go again", or a new attempt after a
        run that got stuck): everything of the run so far is forgotten as by :meth:`reset` (phase,
        d_hat, latches, refinements). Returns the phase it was in; counts the call in ``restarts``."""
        was = self._phase
        self.reset()
        self.restarts += 1
        return was

    @property
    def phase(self) -> Phase:
        return self._phase

    def guard(self, state: str, now_ns: int) -> None:
        """The driver's obstacle guard says ``state`` ("free", "slowing", "stopped", "latched") at
        ``now_ns``; held ("stopped" / "latched") for ``blocked_timeout`` s → phase ``blocked``."""
        if state not in ("stopped", "latched"):
            self._held_since = None
            return
        if self._held_since is None:
            self._held_since = int(now_ns)
        held = (now_ns - self._held_since) * 1e-9
        if self._phase is not Phase.DONE and held >= self.config.blocked_timeout:
            self._phase = Phase.BLOCKED

    # ----------------------------------------------------------------- update
    def update(self, meas: Measurement | None, now_ns: int) -> Command:
        """One control step at time ``now_ns`` (ns) with the latest measurement (or None)."""
        cfg = self.config
        dt = 0.0
        if self._last_ns is not None:
            dt = min(max((now_ns - self._last_ns) * 1e-9, 0.0), cfg.max_measurement_age)
        self._last_ns = now_ns
        if self._phase is Phase.DONE:
            return self._zero("done")
        if self._phase is Phase.BLOCKED:
            return self._zero("blocked")
        reason = self._check(meas, now_ns)
        if reason is not None:
            return self._zero(reason)
        assert meas is not None
        # the laws get plain floats (a numpy float32 would fail the finiteness checks of the result);
        # of the epipoles only e_current[0] is used, and converted where it is
        meas = replace(meas, y1=float(meas.y1), y2=float(meas.y2), s=float(meas.s))
        stamp = int(meas.stamp_ns)
        if self._last_stamp is not None:
            p = (stamp - self._last_stamp) * 1e-9
            if 0.0 < p <= cfg.max_measurement_age:
                self._period = p
        self._last_stamp = stamp
        self._floor = (0.0, 0.0)
        try:
            if cfg.mode == "paper":
                u1, u2, d_rate = self._paper(meas)
            else:
                u1, u2, d_rate = self._robust(meas)
        except (ValueError, OverflowError, ZeroDivisionError):
            return self._zero("degenerate")
        if not _finite(u1, u2, d_rate):
            return self._zero("degenerate")
        if self._phase is Phase.DONE:
            return self._zero("done")
        sigma = common_scale(u1, u2, cfg.limits, self._prev, dt if dt > 0.0 else None)
        if not _finite(sigma) or sigma < 0.0:
            return self._zero("degenerate")
        u1, u2 = sigma * u1, sigma * u2
        # a motion the law needs but the base would quantise to zero is raised to the base's resolution
        if 0.0 < abs(u1) < self._floor[0]:
            u1 = math.copysign(self._floor[0], u1)
        if 0.0 < abs(u2) < self._floor[1]:
            u2 = math.copysign(self._floor[1], u2)
        if d_rate != 0.0 and dt > 0.0 and self.d_hat > 0.0:
            step = max(-_MAX_LOG_STEP, min(_MAX_LOG_STEP, sigma * d_rate / self.d_hat * dt))
            d_new = self.d_hat * math.exp(step)
            if _finite(d_new) and d_new > 0.0:
                self.d_hat = d_new
        if not _finite(u1, u2):
            return self._zero("degenerate")
        self._prev = (u1, u2)
        return Command(u1=u1, u2=u2, phase=self._phase, d_hat=self.d_hat, scale=sigma, reason="ok")

    # ------------------------------------------------------------- internals
    def _zero(self, reason: str) -> Command:
        self._prev = (0.0, 0.0)
        d_hat = self.d_hat if _finite(self.d_hat) else self.config.d_hat0
        return Command(u1=0.0, u2=0.0, phase=self._phase, d_hat=d_hat, scale=0.0, reason=reason)

    def _check(self, meas: Measurement | None, now_ns: int) -> str | None:
        if meas is None:
            return "no_measurement"
        try:
            if isinstance(meas.stamp_ns, bool) or not isinstance(meas.stamp_ns, int):
                return "invalid"
            age = (int(now_ns) - int(meas.stamp_ns)) * 1e-9
        except (TypeError, ValueError, OverflowError):
            return "invalid"
        max_age = self.config.max_measurement_age
        if not math.isfinite(age) or age > max_age or age < -max_age:
            return "stale"
        if not isinstance(meas.quality, str) or meas.quality in INVALID_QUALITIES:
            return "invalid"
        if meas.quality not in ("good", "short_baseline"):
            return "invalid"
        try:
            raw = (meas.y1, meas.y2, meas.s, *meas.e_current, *meas.e_goal)
        except TypeError:
            return "degenerate"
        # numbers only: "0.5" passes float() but is no measurement (it raised out of update() at the
        # first abs() of the law)
        if not all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in raw):
            return "degenerate"
        try:
            vals = tuple(float(v) for v in raw)
        except (TypeError, ValueError, OverflowError):
            return "degenerate"
        if len(vals) != 9 or not _finite(*vals):
            return "degenerate"
        if abs(vals[0]) > 4.0 or abs(vals[1]) > 4.0 or vals[2] > 4.0:
            return "degenerate"
        if self._phase in (Phase.START, Phase.ROTATE, Phase.STEP1) or self.config.mode == "paper":
            n = math.sqrt(sum(v * v for v in vals[3:6]))
            if not 0.5 < n < 1.5:
                return "degenerate"
        return None

    # ---------------------------------------------------------------- paper
    def _paper(self, m: Measurement) -> tuple[float, float, float]:
        cfg = self.config
        y1, y2 = m.y1, m.y2
        if self._phase is Phase.START:
            if abs(y1) < cfg.prelim_min_deg * DEG:
                self._rot_target = math.copysign(cfg.prelim_rotation_deg * DEG, y1 if y1 != 0.0 else 1.0)
                self._phase = Phase.ROTATE
            else:
                self._phase = Phase.STEP1
        if self._phase is Phase.ROTATE:
            err = wrap(self._rot_target - y1)
            if abs(err) > cfg.rotate_tol_deg * DEG:
                return 0.0, cfg.k_rot * err, 0.0
            self._phase = Phase.STEP1
        if self._phase is Phase.STEP1:
            tau = cfg.tau_v_deg * DEG
            if abs(y1) < tau and abs(y2) < tau:
                self._phase = Phase.STEP2
            else:
                return step1_paper(y1, y2, self.d_hat, cfg.k1, cfg.k2, cfg.beta, cfg.gamma, cfg.sin_min)
        # step 2
        if abs(m.s) < cfg.s_tol:
            self._phase = Phase.DONE
            return 0.0, 0.0, 0.0
        return step2_paper(abs(m.s), float(m.e_current[0]), cfg.k_t), 0.0, 0.0

    # --------------------------------------------------------------- robust
    def _primed(self, m: Measurement) -> tuple[float, float]:
        """(y1, y2) relative to the chosen half of the goal axis."""
        if self._half > 0:
            return m.y1, m.y2
        return wrap(m.y1 - math.pi), wrap(m.y2 - math.pi)

    def _begin(self, y1p: float, y2p: float) -> None:
        cfg = self.config
        self._last_y2p = None
        self._y2_prev, self._y2_rate = None, 0.0
        if abs(y2p) < cfg.y2_tol_deg * DEG:
            self._phase = Phase.ALIGN
        else:
            self._rot_target = -math.copysign(cfg.rotate_target_deg * DEG, y2p)
            self._phase = Phase.ROTATE

    def _quanta(self) -> tuple[float, float]:
        """The smallest |u1| (m/s), |u2| (rad/s) the base executes: its resolution with a 5 % margin."""
        lim = self.config.limits
        if lim is None:
            return 0.0, 0.0
        return 1.05 * lim.v_quantum, 1.05 * lim.w_quantum

    def _rotate(self, err: float) -> tuple[float, float, float]:
        """Rotation in place toward ``err`` (rad): k_rot err, at least the base's yaw-rate resolution, and
        never faster than the base can stop from within ``err`` (see :meth:`_brake_w`)."""
        if err != 0.0:
            self._floor = (0.0, self._quanta()[1])
        return 0.0, self._brake_w(self.config.k_rot * err, err), 0.0

    def _brake_w(self, w: float, err: float) -> float:
        """``w`` (rad/s) bounded by sqrt(2 a |err|), a = stop_margin * max_acc_w: a proportional turn
        asks to slow down faster (k·w) than the base's yaw deceleration allows from a fast rotation, so
        without the bound the base was still turning at the end of the rotation and ran past it (an
        align ending at 1.5 rad/s ran 35° past the goal's heading, into step 2)."""
        lim = self.config.limits
        if lim is None or math.isinf(lim.max_acc_w):
            return w
        bound = math.sqrt(2.0 * self.config.stop_margin * lim.max_acc_w * abs(err))
        return max(-bound, min(bound, w))

    def _decel(self) -> float:
        """m/s^2, the deceleration the stopping bounds plan with (inf without limits)."""
        lim = self.config.limits
        if lim is None or math.isinf(lim.max_acc_v):
            return math.inf
        return self.config.stop_margin * lim.max_acc_v

    def _heading_target(self, y2p: float, use_epipoles: bool) -> float:
        cfg = self.config
        if not use_epipoles:
            return 0.0
        lim = cfg.lateral_max_deg * DEG
        return max(-lim, min(lim, -cfg.lateral_gain * y2p))

    def _robust(self, m: Measurement) -> tuple[float, float, float]:
        cfg = self.config
        if self._phase is Phase.START:
            self._half = 1 if abs(m.y2) <= math.pi / 2.0 else -1
            self._begin(*self._primed(m))
        y1p, y2p = self._primed(m)
        phi = wrap(m.y1 - m.y2)  # heading error theta - pi/2, from the relative rotation alone
        s = abs(m.s)
        if self._phase is Phase.ROTATE:
            err = wrap(self._rot_target - y1p)
            if abs(err) > cfg.rotate_tol_deg * DEG:
                return self._rotate(err)
            self._phase = Phase.STEP1
        if self._phase is Phase.STEP1:
            crossed = (
                self._last_y2p is not None
                and (y2p > 0.0) != (self._last_y2p > 0.0)
                and abs(y2p) < cfg.tau_v_deg * DEG
            )
            self._last_y2p = y2p
            if abs(y2p) < cfg.y2_tol_deg * DEG or crossed:
                self._phase = Phase.ALIGN
            elif abs(math.sin(y1p)) < math.sin(cfg.sin_guard_deg * DEG):
                self._begin(y1p, y2p)  # y1 reached 0 before y2: rotate again (d_hat kept)
                return self._rotate(wrap(self._rot_target - y1p))
            else:
                # u1 and d_hat' as the paper (eqs. 16, 13); the heading holds y1 at -sign(y2)·alpha, so
                # |sin y1| >= sin(alpha) and the robot approaches the axis on a spiral (d decreasing)
                u1, _, d_rate = step1_paper(y1p, y2p, self.d_hat, cfg.k1, cfg.k2, cfg.beta, cfg.gamma,
                                            cfg.sin_min)
                y1_star = -math.copysign(cfg.rotate_target_deg * DEG, y2p)
                rate = 0.0
                if self._y2_prev is not None and self._period > 0.0:
                    rate = wrap(y2p - self._y2_prev) / self._period
                self._y2_rate = 0.5 * self._y2_rate + 0.5 * rate
                self._y2_prev = y2p
                u2 = cfg.k_rot * wrap(y1_star - y1p) - self._y2_rate
                # time scaling (common factor, the path is unchanged): y2 moves by at most y2_step |y2|
                # per measurement period, with d >= s / s_per_metre (d_hat only bounds d from above)
                period = self._period if self._period > 0.0 else 0.1
                d_low = s / cfg.s_per_metre
                if m.quality == "good":  # abeam of the goal s is 0 whatever the distance (config)
                    d_low = max(d_low, cfg.good_min_distance)
                y2dot = abs(u1 * math.sin(y1p)) / max(d_low, 1e-9)  # |dy2/dt| if d were d_low
                if y2dot * period > cfg.y2_step * abs(y2p):
                    k = cfg.y2_step * abs(y2p) / (y2dot * period)
                    u1, u2, d_rate = k * u1, k * u2, k * d_rate
                # stopping bound: braking from |u1| at the planned deceleration a moves y2 by about
                # u1^2 |sin y1| / (2 a d); keep that within |y2| (d >= d_low), so the robot can stop on
                # the goal axis instead of crossing it
                a = self._decel()
                sin1 = abs(math.sin(y1p))
                if math.isfinite(a) and u1 != 0.0 and sin1 > 0.0:
                    v_stop = math.sqrt(2.0 * a * abs(y2p) * max(d_low, 1e-9) / sin1)
                    if abs(u1) > v_stop:
                        k = v_stop / abs(u1)
                        u1, u2, d_rate = k * u1, k * u2, k * d_rate
                return self._half * u1, u2, d_rate
        # lateral steering on y2 while s > steer_min_s, the baseline short included: near the goal the
        # epipoles are noisier (smoothed, the heading offset bounded) but they show the lateral offset that
        # is left, and one that steering gives up on at a long s_min stays to the end (campaign: 1.5 cm)
        use_epi = m.quality in _STEER_QUALITIES and s > cfg.steer_min_s
        if self._phase is Phase.ALIGN:
            target = 0.0 if self._final_align else self._heading_target(y2p, use_epi)
            err = wrap(target - phi)
            tol = cfg.heading_tol_deg * DEG if self._final_align else max(cfg.heading_tol_deg, 1.0) * DEG
            if abs(err) > tol:
                return self._rotate(err)
            if self._final_align:
                self._phase = Phase.DONE
                return 0.0, 0.0, 0.0
            self._phase = Phase.STEP2
            self._dir = -self._half  # ahead of the goal: drive backward; behind it: forward
            self._s_min, self._rising, self._below, self._flips = math.inf, 0, 0, 0
            self._s_hist = []
            self._y2_f = None
            # the side s starts on: a signed s (the vision pipeline's: > 0 ahead of the goal along its
            # forward axis) changes sign when the robot passes the goal along the axis, an unsigned one
            # never does; s * _s_sign is the remaining arc toward the goal, negative once past it
            self._s_sign = -1.0 if m.s < 0.0 else 1.0
        # step 2: stop and reversal decisions on the trimmed mean of the last measurements (pixel noise)
        self._s_hist = (self._s_hist + [float(m.s)])[-cfg.s_window:]
        h = sorted(self._s_hist)  # signed or not, as the producer gives it
        if len(h) >= 5:
            h = h[1:-1]  # trimmed mean: one outlier each side
        s_mean = sum(h) / len(h)
        s_f = abs(s_mean)
        if s_f < cfg.s_tol:
            self._below += 1
            if self._below >= cfg.done_count:
                if abs(phi) > cfg.heading_tol_deg * DEG:
                    self._final_align = True
                    self._phase = Phase.ALIGN
                    return self._rotate(wrap(-phi))
                self._phase = Phase.DONE
                return 0.0, 0.0, 0.0
            # still on the law (not a halt) while counting: a robot at rest in front of a noise-free
            # camera gives identical frames, and a stop that waits for new measurements would never end
        else:
            self._below = 0
        if self._below:
            pass
        elif s_f < self._s_min:
            self._s_min, self._rising = s_f, 0
        elif s_f > 1.3 * self._s_min + cfg.s_flip_margin:
            self._rising += 1
            if self._rising >= cfg.done_count:
                # past the closest approach (a lateral residual) or moving the wrong way
                self._rising, self._s_min, self._s_hist = 0, s_f, []
                if self.refinements < cfg.max_refinements:
                    self.refinements += 1  # iterative refinement: steps 1 and 2 again from here
                    self._phase = Phase.START
                    return 0.0, 0.0, 0.0
                self._flips += 1
                if self._flips > cfg.max_flips:
                    self._phase = Phase.DONE
                    return 0.0, 0.0, 0.0
                self._dir = -self._dir
        # toward the goal along the axis: the direction of the half, reversed once s has changed sign
        # (passed the goal); |u1| <= sqrt(2 a d_low), so the base can stop on the goal (d >= d_low)
        # (the side from the trimmed mean, so that the noise of one s near the goal does not reverse it)
        toward = -1.0 if self._s_sign * s_mean < 0.0 else 1.0
        u1 = self._dir * cfg.k_t * s * toward
        a = self._decel()
        if math.isfinite(a):
            v_stop = math.sqrt(2.0 * a * s / cfg.s_per_metre)
            u1 = max(-v_stop, min(v_stop, u1))
        self._floor = (self._quanta()[0], 0.0)
        # lateral steering on a smoothed y2, faded out as the baseline shortens
        if use_epi:
            a = cfg.lateral_smoothing
            self._y2_f = y2p if self._y2_f is None else (1.0 - a) * self._y2_f + a * y2p
        y2p = self._y2_f if (use_epi and self._y2_f is not None) else 0.0
        # heading held (aligned before step 2): a large heading error here is a bad measurement, so the
        # correction is bounded
        lim = (cfg.lateral_max_deg + cfg.rotate_tol_deg) * DEG
        err = max(-lim, min(lim, wrap(self._heading_target(y2p, use_epi) - phi)))
        return u1, self._brake_w(cfg.k_heading * err, err), 0.0


__all__ = ["ServoController", "odd_power"]
