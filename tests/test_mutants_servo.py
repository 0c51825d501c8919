"""The servo controller's documented behaviour (controller/servo.py), pinned where the mutation check
(benchmarks/mutation.py) found single-line bugs that no other test caught.

Each test drives a ServoController with a short deterministic sequence of measurements and checks the
commands against the formulas of the module docstring and the configuration's values (no wall clock:
the controller takes the time as an argument). ``limits=None`` isolates the law (no saturation, floors or
stopping bounds); the tests of the actuation use small explicit limits. ``s_window=1`` makes step 2's
decisions follow each s exactly, so that the counts (done, rising, refinements, flips) can be checked
one measurement at a time.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

import controller.servo as servo
from controller.config import SpeedLimits, load_controller_config
from controller.law import odd_power
from controller.servo import ServoController
from controller.types import Command, Measurement, Phase

T0 = 1_700_000_000_000_000_000
MS = 1_000_000  #: ns
DEG = math.pi / 180.0
NAN = float("nan")


def meas(y1=0.5, y2=0.3, s=0.1, stamp=T0, quality="good", e_current=None, e_goal=(1.0, 0.0, 0.0)):
    ec = e_current if e_current is not None else (-math.cos(y1), math.sin(y1), 0.0)
    return Measurement(stamp_ns=stamp, y1=y1, y2=y2, e_goal=e_goal, e_current=ec, s=s, s_px=150 * s,
                       inliers=30, quality=quality, latency_s=0.05)


def robust(**kw):
    return replace(load_controller_config("robust"), **kw)


class Clock:
    """Feeds one controller: each call one measurement ``dt_ms`` after the last, stamped now."""

    def __init__(self, c: ServoController, now: int = T0):
        self.c, self.now = c, now

    def __call__(self, dt_ms: float = 100, **kw) -> Command:
        self.now += int(dt_ms * MS)
        kw.setdefault("stamp", self.now)
        return self.c.update(meas(**kw), self.now)


def _p(y2: float, cfg) -> float:
    return odd_power(y2, cfg.beta, cfg.gamma)


# ------------------------------------------------------------------------------------- step 1
def test_step1_follows_eqs_16_13_with_the_y2_rate_term_and_adapts_d_hat_below_one_metre():
    """Without saturation and with a small d_hat0 (no time scaling binds), step 1's commands are the law:
    u1 = d_hat k2 y2^(b/g) / sin y1 (eq. 16), u2 = k_rot (y1* - y1) minus the smoothed rate of y2 (the
    damping that keeps y1 at -sign(y2)·alpha), and d_hat integrates d_hat' = d_hat k2 y2^(b/g) cot y1
    (eq. 13) as d_hat·exp(d_hat'/d_hat·dt), also below 1 m and not over the first command (no time has
    passed at boot). Catches: a wrong sign or weight in the rate filter, the rate divided wrongly by the
    period, a wrong y1* (degrees/radians), d_hat multiplied instead of divided, d_hat frozen below 1 m, a
    d_hat update over an invented first time step."""
    cfg = robust(limits=None, d_hat0=0.5)
    c = ServoController(cfg)
    y1_star = -cfg.rotate_target_deg * DEG  # y2 > 0
    d, ema, last = cfg.d_hat0, 0.0, None
    clock = Clock(c, T0 - 50 * MS)  # a measurement every 50 ms, the first at T0
    for y1_deg, y2 in ((-45.0, 0.50), (-44.0, 0.49), (-47.0, 0.47), (-45.5, 0.44), (-45.0, 0.40)):
        first = last is None
        y1 = y1_deg * DEG
        cmd = clock(50, y1=y1, y2=y2, s=0.3)
        p = _p(y2, cfg)
        u1 = d * cfg.k2 * p / math.sin(y1)
        period = 0.1 if first else 0.05
        # precondition: the time scaling (y2 moves by <= y2_step |y2| per period, d >= s/s_per_metre) is
        # not binding here, so the commands are the law's own
        assert abs(u1 * math.sin(y1)) / (0.3 / cfg.s_per_metre) * period < cfg.y2_step * abs(y2)
        rate = 0.0 if first else (y2 - last) / 0.05
        ema = 0.5 * ema + 0.5 * rate
        last = y2
        u2 = cfg.k_rot * (y1_star - y1) - ema
        d_new = d if first else d * math.exp(cfg.k2 * p / math.tan(y1) * 0.05)
        assert (c.phase, cmd.reason) == (Phase.STEP1, "ok")
        assert cmd.u1 == pytest.approx(u1, rel=1e-12)
        assert cmd.u2 == pytest.approx(u2, rel=1e-12, abs=1e-15)
        assert cmd.d_hat == pytest.approx(d_new, rel=1e-12)
        if first:
            assert cmd.d_hat == cfg.d_hat0 and cmd.u2 == pytest.approx(0.0, abs=1e-15)
        d = cmd.d_hat
    assert d < cfg.d_hat0 < 1.0  # approaching: the estimate went down (and below 1 m)


def test_step1_time_scaling_uses_the_measured_period_and_keeps_it_over_a_repeated_frame():
    """Step 1 scales (u1, u2, d_hat') so that y2 moves by y2_step·|y2| per *measured* measurement period,
    with d >= s/s_per_metre: |u1 sin y1| / d_low · period = y2_step |y2|. The period is the difference
    of the frames' stamps (0.1 s until one is known); the same frame delivered twice (difference 0) does
    not change it and does not divide by zero in the y2 rate, a difference of exactly
    max_measurement_age is still a period. Catches: the period never measured (stamps dropped or
    mis-scaled), a 0 period taken as measured, the bound at max_measurement_age, y2dot computed with
    u1/sin y1 or d = s·s_per_metre, the scaling condition or factor mutated, d_hat' not scaled along."""
    cfg = robust(limits=None)
    c = ServoController(cfg)
    y1, y2, s = -45.0 * DEG, 0.4, 1.0
    d_low = s / cfg.s_per_metre
    # (stamp ms, now ms, the period step 1 must use)
    seq = [(0, 0, 0.1), (0, 20, 0.1), (50, 50, 0.05), (50, 70, 0.05), (550, 550, 0.5)]
    d, last_now = cfg.d_hat0, None
    for stamp_ms, now_ms, period in seq:
        now = T0 + now_ms * MS
        cmd = c.update(meas(y1=y1, y2=y2, s=s, stamp=T0 + stamp_ms * MS), now)
        assert (c.phase, cmd.reason) == (Phase.STEP1, "ok"), cmd
        # precondition: the law's own u1 would move y2 by more than y2_step |y2| in one period
        assert d * cfg.k2 * _p(y2, cfg) / d_low * period > cfg.y2_step * abs(y2)
        u1 = -cfg.y2_step * abs(y2) * d_low / (period * abs(math.sin(y1)))
        assert cmd.u1 == pytest.approx(u1, rel=1e-12)
        assert abs(cmd.u1 * math.sin(y1)) / d_low * period == pytest.approx(cfg.y2_step * abs(y2), rel=1e-12)
        assert cmd.u2 == pytest.approx(0.0, abs=1e-12)  # y1 at y1*, y2 not moving
        dt = 0.0 if last_now is None else (now_ms - last_now) * 1e-3
        # d_hat' = u1 cos y1 after the scaling (the same factor as u1)
        assert cmd.d_hat == pytest.approx(d * math.exp(cmd.u1 * math.cos(y1) * dt / d), rel=1e-12)
        d, last_now = cmd.d_hat, now_ms


def test_step1_slows_so_that_braking_stops_it_on_the_goal_axis():
    """Near the axis step 1 keeps |u1| <= v_stop = sqrt(2 a |y2| d_low / |sin y1|), a = stop_margin ·
    max_acc_v: braking at a from v_stop moves y2 by |y2| at most. Catches a wrong v_stop (sin y1
    multiplied, a wrong factor), the bound skipped, d_hat' not scaled with u1."""
    lim = SpeedLimits(10.0, 10.0, max_acc_v=0.05, max_acc_w=math.inf)
    cfg = robust(limits=lim)
    c = ServoController(cfg)
    y1, y2, s = -45.0 * DEG, 0.1, 0.3
    d_low = s / cfg.s_per_metre
    a = cfg.stop_margin * lim.max_acc_v
    v_stop = math.sqrt(2.0 * a * abs(y2) * d_low / abs(math.sin(y1)))
    # precondition: the time scaling alone would allow more
    assert cfg.y2_step * abs(y2) * d_low / (0.1 * abs(math.sin(y1))) > 2 * v_stop
    cmd = c.update(meas(y1=y1, y2=y2, s=s), T0)
    assert c.phase is Phase.STEP1 and cmd.u1 == pytest.approx(-v_stop, rel=1e-12)
    d = cmd.d_hat
    cmd = c.update(meas(y1=y1, y2=y2, s=s, stamp=T0 + 100 * MS), T0 + 100 * MS)
    assert cmd.u1 == pytest.approx(-v_stop, rel=1e-12) and cmd.scale == 1.0
    assert cmd.d_hat == pytest.approx(d * math.exp(-v_stop * math.cos(y1) * 0.1 / d), rel=1e-12)


def test_step1_uses_the_configured_sin_floor():
    """The configured sin_min floors |sin y1| in step 1 of the robust mode too (a call falling back to
    the law's default floor would ignore the setting)."""
    cfg = robust(limits=None, d_hat0=0.5, sin_min=0.5)
    c = ServoController(cfg)
    c.update(meas(y1=-45.0 * DEG, y2=0.5, s=0.3), T0)
    assert c.phase is Phase.STEP1
    cmd = c.update(meas(y1=-20.0 * DEG, y2=0.5, s=0.3, stamp=T0 + 50 * MS), T0 + 50 * MS)
    assert c.phase is Phase.STEP1
    assert cmd.u1 == pytest.approx(0.5 * cfg.k2 * _p(0.5, cfg) / -0.5, rel=1e-12)


def test_step1_rotates_again_when_y1_reaches_the_sin_guard_keeping_d_hat():
    """When |y1| falls below sin_guard_deg (5°) before y2 reaches 0, step 1 turns back to the rotation
    toward y1* = -sign(y2)·alpha: u1 = 0, u2 = k_rot·(y1* - y1), d_hat kept (not reset to d_hat0); at 6°
    it stays in step 1. Catches a guard in the wrong unit, the rotation's error mutated or missing."""
    cfg = robust(limits=None)
    c = ServoController(cfg)
    clock = Clock(c, T0 - 100 * MS)
    clock(y1=-45.0 * DEG, y2=0.3, s=0.3)
    cmd = clock(y1=-6.0 * DEG, y2=0.29, s=0.3)
    assert (c.phase, cmd.reason) == (Phase.STEP1, "ok") and cmd.u1 != 0.0
    d = cmd.d_hat
    assert d != cfg.d_hat0
    cmd = clock(y1=-3.0 * DEG, y2=0.28, s=0.3)
    assert (c.phase, cmd.reason) == (Phase.ROTATE, "ok")
    assert cmd.u1 == 0.0 and cmd.u2 == pytest.approx(cfg.k_rot * (-45.0 + 3.0) * DEG, rel=1e-12)
    assert cmd.d_hat == d
    clock(y1=-44.0 * DEG, y2=0.28, s=0.3)
    assert c.phase is Phase.STEP1


def test_step1_ends_on_a_crossing_of_the_axis_near_it_not_on_a_jump_far_from_it():
    """Step 1 ends (align) when y2 changes sign below tau_v (it crossed the axis between two frames);
    a change of sign above tau_v (a jump of the measurement, or an overshoot far past the axis) is not
    the axis reached: step 1 goes on and drives back. Catches the crossing never detected (its memory
    of the last y2 dropped) or taken at any size."""
    cfg = robust(limits=None)
    c = ServoController(cfg)
    clock = Clock(c, T0 - 100 * MS)
    clock(y1=-45.0 * DEG, y2=0.02, s=0.3)
    assert c.phase is Phase.STEP1 and 0.01 > cfg.y2_tol_deg * DEG
    clock(y1=-45.0 * DEG, y2=-0.01, s=0.3)
    assert c.phase is Phase.ALIGN

    c = ServoController(cfg)
    clock = Clock(c, T0 - 100 * MS)
    before = clock(y1=-45.0 * DEG, y2=0.2, s=0.3)
    assert 0.15 > cfg.tau_v_deg * DEG
    after = clock(y1=-45.0 * DEG, y2=-0.15, s=0.3)
    assert c.phase is Phase.STEP1 and before.u1 < 0.0 < after.u1


def test_a_rotation_is_bounded_by_what_the_base_can_stop_from():
    """A rotation in place asks at most sqrt(2 stop_margin max_acc_w |err|) (the base must be able to
    stop on the target heading). Catches the bound computed with a division by max_acc_w."""
    lim = SpeedLimits(10.0, 10.0, max_acc_v=math.inf, max_acc_w=2.0)
    cfg = robust(limits=lim)
    cmd = ServoController(cfg).update(meas(y1=0.0, y2=0.6, s=0.3), T0)
    err = -cfg.rotate_target_deg * DEG
    assert cmd.u2 == pytest.approx(-math.sqrt(2.0 * cfg.stop_margin * lim.max_acc_w * abs(err)), rel=1e-12)
    assert abs(cfg.k_rot * err) > abs(cmd.u2)  # the bound binds


# ------------------------------------------------------------------------------------ actuation
ACT = SpeedLimits(0.75, 1.7453, max_acc_v=0.3, max_acc_w=1.0, v_quantum=0.005, w_quantum=math.radians(1.0))


def test_successive_commands_respect_the_acceleration_limits_from_a_zero_command():
    """After a zero command (here: no measurement yet) the next commands ramp up by at most
    max_acc_v·dt, max_acc_w·dt per step, on each channel, up to what the law asks (step 2: the stopping
    bound; a rotation: its braking bound). Catches the acceleration limits dropped (no dt, no previous
    command) and a zero command that does not count as the last command (a wrong or missing previous
    command after a refused measurement)."""
    cfg = robust(limits=ACT)
    # step 2, toward the goal on the axis at s = 0.2: u1 ramps to -sqrt(2 a s / s_per_metre)
    v_stop = math.sqrt(2.0 * cfg.stop_margin * ACT.max_acc_v * 0.2 / cfg.s_per_metre)
    _ramp_from_rest(cfg, dict(y1=0.0, y2=0.0, s=0.2), Phase.STEP2, "u1", ACT.max_acc_v, v_stop, 20)
    # a rotation from rest: u2 ramps to the braking bound sqrt(2 stop_margin max_acc_w |err|)
    err = -cfg.rotate_target_deg * DEG
    w_max = math.sqrt(2.0 * cfg.stop_margin * ACT.max_acc_w * abs(err))
    _ramp_from_rest(cfg, dict(y1=0.0, y2=0.6, s=0.3), Phase.ROTATE, "u2", ACT.max_acc_w, w_max, 12)


def _ramp_from_rest(cfg, kw: dict, phase: Phase, channel: str, acc: float, bound: float, steps: int) -> None:
    """After a refused measurement (a zero command), ``steps`` measurements 100 ms apart: the ``channel``
    command grows by at most acc·dt a step, is exactly -min(acc·dt·k, bound), and the other channel is 0."""
    c = ServoController(cfg)
    assert c.update(None, T0).reason == "no_measurement"
    clock = Clock(c)
    other = "u2" if channel == "u1" else "u1"
    prev = 0.0
    for k in range(1, steps + 1):
        cmd = clock(**kw)
        assert (c.phase, cmd.reason) == (phase, "ok")
        u = getattr(cmd, channel)
        assert abs(u - prev) <= acc * 0.1 * (1 + 1e-9)
        assert u == pytest.approx(-min(acc * 0.1 * k, bound), rel=1e-9)
        assert getattr(cmd, other) == 0.0
        prev = u

def test_a_zero_command_is_never_raised_to_the_base_resolution():
    """The resolution floor raises only a non-zero command: a robot at the goal (s = 0) in step 2, or a
    rotation the saturation stops before reversing it (no factor meets the yaw acceleration limit), gets
    exactly 0, not one quantum in some direction; a small non-zero command is raised to exactly 1.05
    quanta. Catches floors applied at 0 (the robot would creep), applied to the wrong channel, or not
    at all, and a step 2 that divides by the mean of s."""
    cfg = robust(limits=ACT)
    c = ServoController(cfg)
    clock = Clock(c, T0 - 100 * MS)
    cmd = clock(y1=0.0, y2=0.0, s=3e-4)  # k_t s = 3 mm/s: below the floor of 5.25 mm/s
    assert (c.phase, cmd.reason) == (Phase.STEP2, "ok")
    assert cmd.u1 == pytest.approx(-1.05 * ACT.v_quantum, rel=1e-12) and cmd.u2 == 0.0
    cmd = clock(y1=0.0, y2=0.0, s=0.0)
    assert (c.phase, cmd.reason) == (Phase.STEP2, "ok")
    assert cmd.u1 == 0.0 and cmd.u2 == 0.0

    # a rotation at -1.57 rad/s that overshot its target: the command must stop it (0) first
    c = ServoController(cfg)
    first = c.update(meas(y1=0.0, y2=0.6, s=0.3), T0)
    assert c.phase is Phase.ROTATE and first.u2 < -0.5
    cmd = c.update(meas(y1=-60.0 * DEG, y2=0.6, s=0.3, stamp=T0 + 100 * MS), T0 + 100 * MS)
    assert (c.phase, cmd.reason) == (Phase.ROTATE, "ok")
    assert cmd.scale == 0.0 and cmd.u1 == 0.0 and cmd.u2 == 0.0


def test_without_limits_step2_is_proportional_with_no_floor():
    """Without limits (the paper's simulation) there is no resolution to respect: a small u1 = -k_t s
    is sent as it is (a floor invented for no base would be 1 m/s or so)."""
    c = ServoController(robust(limits=None))
    cmd = c.update(meas(y1=0.0, y2=0.0, s=3e-4), T0)
    assert c.phase is Phase.STEP2 and cmd.u1 == pytest.approx(-c.config.k_t * 3e-4, rel=1e-12)


# ------------------------------------------------------------------------------------- step 2
def test_step2_speed_is_k_t_s_toward_the_goal_on_either_half_and_d_hat_stays():
    """Step 2 drives at exactly k_t·|s| toward the goal along the axis: backward ahead of the goal,
    forward on the half behind it; d_hat (step 1's estimate) does not move in step 2. Catches a wrong
    magnitude of the direction factor and a d_hat rate leaking out of step 2."""
    cfg = robust(limits=None)
    for y, sign in ((0.0, -1.0), (math.pi, 1.0)):
        c = ServoController(cfg)
        clock = Clock(c, T0 - 100 * MS)
        for s in (0.2, 0.15, 0.1, 0.08):
            cmd = clock(y1=y, y2=y, s=s)
            assert (c.phase, cmd.reason) == (Phase.STEP2, "ok")
            assert cmd.u1 == pytest.approx(sign * cfg.k_t * s, rel=1e-12)
            assert cmd.d_hat == cfg.d_hat0


def test_step2_past_the_goal_a_signed_s_turns_u1_back_at_the_same_gain():
    """A signed s that changes sign (the robot passed the goal along the axis) turns u1 back toward the
    goal at the same k_t·|s|, not faster (a direction factor of 2 would double the speed past the goal,
    and overshoot again)."""
    cfg = robust(limits=None, s_window=1)
    c = ServoController(cfg)
    clock = Clock(c, T0 - 100 * MS)
    assert clock(y1=0.0, y2=0.0, s=0.05).u1 == pytest.approx(-cfg.k_t * 0.05, rel=1e-12)
    for s in (-0.02, -0.015):
        cmd = clock(y1=0.0, y2=0.0, s=s)
        assert (c.phase, cmd.reason) == (Phase.STEP2, "ok")
        assert cmd.u1 == pytest.approx(cfg.k_t * abs(s), rel=1e-12)


def test_step2_an_unsigned_s_that_starts_at_zero_still_drives_toward_the_goal():
    """s may be unsigned (never negative). If it is exactly 0 when step 2 starts (a robot already at
    the goal, or s rounded to 0), the side is still "ahead" (+), so that a later unsigned s > 0 drives
    toward the goal; a zero there would latch "behind" and drive the robot away for good."""
    c = ServoController(robust(limits=None))
    clock = Clock(c, T0 - 100 * MS)
    cmd = clock(y1=0.0, y2=0.0, s=0.0)
    assert (c.phase, cmd.reason, cmd.u1) == (Phase.STEP2, "ok", 0.0)
    cmd = clock(y1=0.0, y2=0.0, s=0.02)
    assert cmd.u1 == pytest.approx(-c.config.k_t * 0.02, rel=1e-12)


def test_step2_lateral_steering_smooths_y2_and_bounds_the_heading_offset_and_its_error():
    """Step 2 steers the heading to -lateral_gain·y2_f (y2_f the exponential average of y2 with weight
    lateral_smoothing), the target bounded by lateral_max_deg and the heading error by lateral_max_deg +
    rotate_tol_deg: u2 = k_heading·err. Catches the smoothing dropped, either bound missing or wrong."""
    cfg = robust(limits=None)
    c = ServoController(cfg)
    clock = Clock(c, T0 - 100 * MS)
    clock(y1=0.0, y2=0.0, s=0.3)
    assert c.phase is Phase.STEP2
    y2f, a = 0.0, cfg.lateral_smoothing
    lim_t = cfg.lateral_max_deg * DEG
    lim_e = (cfg.lateral_max_deg + cfg.rotate_tol_deg) * DEG
    for _ in range(4):  # a small lateral offset, heading on the axis (y1 - y2 = 0)
        cmd = clock(y1=0.02, y2=0.02, s=0.3)
        y2f = (1.0 - a) * y2f + a * 0.02
        assert cmd.u2 == pytest.approx(cfg.k_heading * -cfg.lateral_gain * y2f, rel=1e-12)
    for _ in range(20):  # a large one: the heading target stops at -lateral_max_deg
        cmd = clock(y1=0.3, y2=0.3, s=0.3)
        y2f = (1.0 - a) * y2f + a * 0.3
    assert cfg.lateral_gain * y2f > lim_t
    assert cmd.u2 == pytest.approx(-cfg.k_heading * lim_t, rel=1e-12)
    cmd = clock(y1=0.5, y2=0.3, s=0.3)  # and a heading 0.2 rad off: the error is bounded too
    assert lim_t + 0.2 > lim_e
    assert cmd.u2 == pytest.approx(-cfg.k_heading * lim_e, rel=1e-12)
    assert c.phase is Phase.STEP2 and cmd.u1 == pytest.approx(-cfg.k_t * 0.3, rel=1e-12)


def test_step2_done_needs_done_count_consecutive_measurements_below_tolerance():
    """Step 2 ends after done_count (3) consecutive measurements with s below s_tol, the first step-2
    measurement included, and one above tolerance starts the count again. Catches the count starting at
    1, counting by 2, needing one more, or not restarting at 0."""
    cfg = robust(limits=None, s_window=1)
    assert cfg.done_count == 3
    c = ServoController(cfg)
    clock = Clock(c, T0 - 100 * MS)
    phases = [(clock(y1=0.0, y2=0.0, s=s), c.phase)[1] for s in (1e-4, 1e-4)]
    assert phases == [Phase.STEP2, Phase.STEP2]
    cmd = clock(y1=0.0, y2=0.0, s=1e-4)
    assert (c.phase, cmd.reason, cmd.is_zero) == (Phase.DONE, "done", True)

    c = ServoController(cfg)
    clock = Clock(c, T0 - 100 * MS)
    for s in (0.3, 1e-4, 1e-4, 5e-4, 1e-4, 1e-4):
        clock(y1=0.0, y2=0.0, s=s)
        assert c.phase is Phase.STEP2, s
    cmd = clock(y1=0.0, y2=0.0, s=1e-4)
    assert (c.phase, cmd.reason) == (Phase.DONE, "done")


def test_step2_refinements_then_reversals_then_done_each_after_done_count_rising_measurements():
    """s rising above 1.3·s_min + s_flip_margin for done_count measurements (since the last minimum)
    means the robot is past its closest approach: the run restarts from step 1 (a zero command, phase
    start) up to max_refinements times, then step 2 reverses u1, and after max_flips reversals the run
    ends (done). A rise within the margin (noise) counts for nothing. Catches every count of this chain
    mutated (start value, step, comparison), the threshold changed, a refinement that moves, a reversal
    that does not reverse."""
    cfg = robust(limits=None, s_window=1)
    assert (cfg.max_refinements, cfg.max_flips, cfg.done_count) == (2, 2, 3)
    c = ServoController(cfg)
    clock = Clock(c, T0 - 100 * MS)

    def step(s: float) -> Command:
        return clock(y1=0.0, y2=0.0, s=s)

    def start_step2() -> None:
        cmd = step(0.05)
        assert (c.phase, cmd.reason) == (Phase.STEP2, "ok") and cmd.u1 < 0.0

    start_step2()
    for _ in range(4):  # within 30 % + s_flip_margin of the minimum 0.05 (threshold 0.068): noise
        cmd = step(0.065)
        assert c.phase is Phase.STEP2 and cmd.u1 == pytest.approx(-cfg.k_t * 0.065)
    assert c.refinements == 0
    for refinement in (1, 2):
        if refinement == 2:
            start_step2()
        for _ in range(2):
            cmd = step(0.08)
            assert c.phase is Phase.STEP2 and cmd.u1 < 0.0 and c.refinements == refinement - 1
        cmd = step(0.08)
        assert (c.phase, cmd.reason, cmd.u1, cmd.u2) == (Phase.START, "ok", 0.0, 0.0)
        assert c.refinements == refinement and cmd.d_hat == cfg.d_hat0  # nor does d_hat move
    start_step2()
    # the refinements are used up: reversals, each after three rising measurements since the last one
    sign = -1.0
    for s in (0.08, 0.12):
        for _ in range(2):
            cmd = step(s)
            assert c.phase is Phase.STEP2 and cmd.u1 == pytest.approx(sign * cfg.k_t * s)
        cmd = step(s)
        sign = -sign
        assert c.phase is Phase.STEP2 and cmd.u1 == pytest.approx(sign * cfg.k_t * s), s
    assert c.refinements == 2
    for _ in range(2):
        cmd = step(0.17)
        assert c.phase is Phase.STEP2 and cmd.u1 == pytest.approx(sign * cfg.k_t * 0.17)
    cmd = step(0.17)  # a third reversal would exceed max_flips: the run ends
    assert (c.phase, cmd.reason, cmd.is_zero) == (Phase.DONE, "done", True)


# ------------------------------------------------------------------------------------- align
def test_align_before_step2_aims_at_the_lateral_heading_within_one_degree():
    """The align before step 2 turns to the lateral heading target (-lateral_gain·y2, while the
    epipoles steer) and ends within max(heading_tol_deg, 1°); the final alignment needs heading_tol_deg.
    Catches the target forced to 0 (or the steering flag dropped) and the tolerance changed."""
    cfg = robust(limits=None)
    y2 = 0.004  # below y2_tol_deg: align at once
    assert y2 < cfg.y2_tol_deg * DEG
    target = -cfg.lateral_gain * y2
    for err_deg, phase in ((1.5, Phase.ALIGN), (-0.5, Phase.STEP2), (0.5, Phase.STEP2)):
        c = ServoController(cfg)
        phi = target - err_deg * DEG  # heading error theta - pi/2 = y1 - y2
        cmd = c.update(meas(y1=phi + y2, y2=y2, s=0.3), T0)
        assert c.phase is phase, err_deg
        if phase is Phase.ALIGN:
            assert cmd.u1 == 0.0 and cmd.u2 == pytest.approx(cfg.k_rot * err_deg * DEG, rel=1e-9)


def test_final_alignment_turns_to_the_goal_heading_and_ends_done():
    """At the goal (s below tolerance done_count times) with a heading error phi the final alignment
    turns by -phi to the goal's heading (never to a lateral target, even when a noisy s above steer_min_s
    arrives meanwhile), within heading_tol_deg, and the run ends with phase and reason "done". Catches the
    rotation's sign, a steering target in the final alignment, the end's phase and reason."""
    cfg = robust(limits=None)
    c = ServoController(cfg)
    clock = Clock(c, T0 - 100 * MS)
    phi = 0.5 * DEG
    for _ in range(2):
        cmd = clock(y1=phi, y2=0.0, s=1e-4, quality="short_baseline")
        assert c.phase is Phase.STEP2
    cmd = clock(y1=phi, y2=0.0, s=1e-4, quality="short_baseline")
    assert (c.phase, cmd.reason) == (Phase.ALIGN, "ok")
    assert cmd.u1 == 0.0 and cmd.u2 == pytest.approx(-cfg.k_rot * phi, rel=1e-12)
    cmd = clock(y1=0.05 + phi, y2=0.05, s=0.01)  # noisy: s above steer_min_s, y2 = 0.05, quality good
    assert 0.01 > cfg.steer_min_s
    assert (c.phase, cmd.reason) == (Phase.ALIGN, "ok")
    assert cmd.u2 == pytest.approx(-cfg.k_rot * phi, rel=1e-9)
    cmd = clock(y1=0.05 * DEG, y2=0.0, s=1e-4, quality="short_baseline")
    assert (c.phase, cmd.phase, cmd.reason, cmd.is_zero) == (Phase.DONE, Phase.DONE, "done", True)
    assert cmd.scale == 0.0
    cmd = clock(y1=0.3, y2=0.3, s=0.3)
    assert (cmd.phase, cmd.reason, cmd.is_zero) == (Phase.DONE, "done", True)


def test_final_alignment_asks_exactly_the_yaw_resolution_when_below_it():
    """A final alignment whose k_rot·err is below the base's yaw resolution asks 1.05 w_quantum, not
    more (a larger floor would turn past the 0.1° tolerance)."""
    cfg = robust(limits=ACT)
    c = ServoController(cfg)
    clock = Clock(c, T0 - 100 * MS)
    phi = 0.2 * DEG
    for _ in range(3):
        cmd = clock(y1=phi, y2=0.0, s=1e-4, quality="short_baseline")
    assert c.phase is Phase.ALIGN and cfg.k_rot * phi < ACT.w_quantum
    assert cmd.u2 == pytest.approx(-1.05 * ACT.w_quantum, rel=1e-12)


# ----------------------------------------------------------------------- measurements refused
def test_measurement_age_is_accepted_up_to_max_age_either_way():
    """A measurement exactly max_measurement_age old (or in the future) is used; 1 ns more is stale."""
    cfg = robust()
    half = int(cfg.max_measurement_age * 1e9)
    assert half * 1e-9 == cfg.max_measurement_age
    for off, reason in ((-half, "ok"), (half, "ok"), (-half - 1, "stale"), (half + 1, "stale")):
        cmd = ServoController(cfg).update(meas(stamp=T0 + off), T0)
        assert cmd.reason == reason, off


def test_a_stamp_too_large_for_a_float_is_invalid():
    """A corrupted stamp (an integer beyond a double's range) is refused as "invalid", not "stale"
    and not an exception out of the loop."""
    cmd = ServoController(robust()).update(meas(stamp=10**400), T0)
    assert (cmd.reason, cmd.is_zero) == ("invalid", True)


@pytest.mark.parametrize("mode", ["paper", "robust"])
def test_the_sanity_bounds_are_inclusive_at_four_and_the_unit_vector_bounds_exclusive(mode):
    """|y1|, |y2| and s of exactly 4 are accepted (the bound refuses what is above); an epipole of norm
    exactly 0.5 or 1.5 is refused (the unit-vector check is 0.5 < |e| < 1.5)."""
    cfg = load_controller_config(mode)
    for kw in ({"y1": 4.0}, {"y1": -4.0}, {"y2": 4.0}, {"y2": -4.0}, {"s": 4.0}):
        assert ServoController(cfg).update(meas(**kw), T0).reason == "ok", kw
    for ec in ((0.5, 0.0, 0.0), (0.0, -1.5, 0.0)):
        assert ServoController(cfg).update(meas(e_current=ec), T0).reason == "degenerate", ec


def test_the_epipole_is_checked_where_the_law_uses_it():
    """The robust step 2 does not use the epipoles' direction (it is undefined at the goal): a zero
    e_current there is no reason to stop. The paper's step 2 uses e_current[0] (eq. 19): a non-unit one
    is refused there."""
    c = ServoController(robust(limits=None))
    clock = Clock(c, T0 - 100 * MS)
    clock(y1=0.0, y2=0.0, s=0.3)
    assert c.phase is Phase.STEP2
    cmd = clock(y1=0.0, y2=0.0, s=0.29, e_current=(0.0, 0.0, 0.0))
    assert (c.phase, cmd.reason) == (Phase.STEP2, "ok") and cmd.u1 < 0.0

    c = ServoController(load_controller_config("paper"))
    clock = Clock(c, T0 - 100 * MS)
    clock(y1=0.05, y2=0.05, s=0.2, e_current=(-1.0, 0.0, 0.0))
    assert c.phase is Phase.STEP2
    cmd = clock(y1=0.05, y2=0.05, s=0.2, e_current=(-0.3, 0.0, 0.0))
    assert (cmd.reason, cmd.is_zero, c.phase) == ("degenerate", True, Phase.STEP2)


def test_a_refused_measurement_reports_the_current_d_hat_and_keeps_it():
    """The zero command of a refused measurement carries the current distance estimate (logs and the
    next command rely on it), not d_hat0."""
    c = ServoController(robust(limits=None))
    clock = Clock(c, T0 - 100 * MS)
    clock(y1=-45.0 * DEG, y2=0.4, s=0.3)
    cmd = clock(y1=-45.0 * DEG, y2=0.39, s=0.3)
    d = cmd.d_hat
    assert c.phase is Phase.STEP1 and d != c.config.d_hat0
    for z in (c.update(None, clock.now + 1), clock(y1=-45.0 * DEG, y2=0.38, s=0.3, quality="lost")):
        assert z.is_zero and z.d_hat == d and c.d_hat == d


@pytest.mark.parametrize("out", [
    ZeroDivisionError("law"), (NAN, 0.0, -1.0), (1.0, NAN, -1.0), (1.0, 0.0, NAN)])
def test_a_failing_or_non_finite_law_gives_a_degenerate_zero_and_leaves_d_hat(monkeypatch, out):
    """Fault injection into the law (eqs. 16-17 raising, or returning a non-finite u1, u2 or d_hat'): the
    command is a zero with reason "degenerate", phase held, d_hat untouched, and the controller goes on
    with the next good measurement. Catches a finiteness check that misses one of the three values (a
    NaN d_hat' was clipped to a jump of d_hat by e^5) and a wrong reason."""
    c = ServoController(load_controller_config("paper"))
    clock = Clock(c, T0 - 100 * MS)
    clock(y1=math.pi / 4, y2=math.pi / 4, s=0.3)
    assert c.phase is Phase.STEP1
    d = c.d_hat

    def law(*_a, **_k):
        if isinstance(out, Exception):
            raise out
        return out

    monkeypatch.setattr(servo, "step1_paper", law)
    cmd = clock(y1=math.pi / 4, y2=math.pi / 4, s=0.3)
    assert (cmd.reason, cmd.is_zero, cmd.scale, cmd.phase) == ("degenerate", True, 0.0, Phase.STEP1)
    assert cmd.d_hat == d and c.d_hat == d
    monkeypatch.undo()
    cmd = clock(y1=math.pi / 4, y2=math.pi / 4, s=0.3)
    assert cmd.reason == "ok" and cmd.phase is Phase.STEP1 and not cmd.is_zero


def test_paper_preliminary_rotation_goes_the_same_way_for_either_zero():
    """Paper mode: at y1 = 0 the fixed preliminary rotation is toward +prelim_rotation_deg, for -0.0 (a
    measurement can give a negative zero) as for +0.0."""
    cfg = replace(load_controller_config("paper"), limits=None)
    for z in (0.0, -0.0):
        c = ServoController(cfg)
        cmd = c.update(meas(y1=z, y2=0.3, s=0.2), T0)
        assert c.phase is Phase.ROTATE
        assert cmd.u2 == pytest.approx(cfg.k_rot * cfg.prelim_rotation_deg * DEG, rel=1e-12), z


# ------------------------------------------------------------------------------------- restart
def test_restart_from_every_phase_behaves_as_a_fresh_controller():
    """A restart (go again) from step 1 (measured period, y2 rate, adapted d_hat), from step 2 (its
    latches, the y2 average) and from the final alignment gives exactly the commands of a controller that
    never ran, through step 1, the align and step 2."""
    cfg = robust(limits=ACT)

    def script(clock: Clock) -> list[Command]:
        out = [clock(50, y1=0.0, y2=0.4, s=0.3)]
        out += [clock(50, y1=-45.0 * DEG, y2=0.4 - 0.02 * k, s=0.3) for k in range(6)]
        out += [clock(50, y1=-45.0 * DEG, y2=-0.003, s=0.3)]
        out += [clock(50, y1=0.0, y2=0.0, s=0.3 - 0.02 * k) for k in range(8)]
        return out

    runs = {  # (y1, y2, s) after a first measurement in step 1
        "step1": [(-45.0 * DEG, 0.38, 0.3)],
        "step2": [(0.0, 0.0, 0.3)] + [(0.0, 0.01 * i, 0.2 - 0.01 * i) for i in range(6)],
        "final": [(0.5 * DEG, 0.0, 1e-4)] * 4,
    }
    for name, run in runs.items():
        c = ServoController(cfg)
        clock = Clock(c, T0 - 100 * MS)
        clock(y1=-45.0 * DEG, y2=0.4, s=0.3)
        for y1, y2, s in run:
            clock(y1=y1, y2=y2, s=s)
        assert c.phase is {"step1": Phase.STEP1, "step2": Phase.STEP2, "final": Phase.ALIGN}[name]
        c.restart()
        fresh = ServoController(cfg)
        a, b = script(Clock(c, T0 + 10**9)), script(Clock(fresh, T0 + 10**9))
        assert a == b, name
        assert {x.phase for x in a} >= {Phase.ROTATE, Phase.STEP1, Phase.STEP2}, name
