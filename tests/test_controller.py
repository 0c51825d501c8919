"""The control law, the phase machine and its safety: pure functions and the controller state machine."""

from __future__ import annotations

import math
from dataclasses import replace
from fractions import Fraction

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.config import (
    ControllerConfig,
    ControllerConfigError,
    SpeedLimits,
    limits_from_base,
    load_controller_config,
)
from controller.law import common_scale, odd_power, outputs_from_pose, step1_paper, step2_paper, wrap
from controller.servo import ServoController
from controller.types import Command, Measurement, Phase

T0 = 1_700_000_000_000_000_000
PIONEER = SpeedLimits(0.75, math.radians(100), 1.0, math.radians(300))


def meas(y1=0.5, y2=0.3, s=0.1, stamp=T0, quality="good", e_current=None, e_goal=(1.0, 0.0, 0.0)):
    ec = e_current if e_current is not None else (-math.cos(y1), math.sin(y1), 0.0)
    return Measurement(stamp_ns=stamp, y1=y1, y2=y2, e_goal=e_goal, e_current=ec, s=s, s_px=150 * s,
                       inliers=30, quality=quality, latency_s=0.05)


# ------------------------------------------------------------------------------ pure law
def test_wrap_range_and_odd_power_keeps_sign():
    for a in (-10.0, -math.pi, 0.0, math.pi, 3 * math.pi, 7.5):
        w = wrap(a)
        assert -math.pi < w <= math.pi
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-12)
    assert wrap(-math.pi) == pytest.approx(math.pi)
    assert odd_power(-0.5, 17, 19) == pytest.approx(-(0.5 ** (17 / 19)))
    assert odd_power(0.0, 17, 19) == 0.0


def test_outputs_convention_pinned():
    # robot ahead of the goal on its axis, aligned: both outputs zero
    assert outputs_from_pose(0.0, 2.0, math.pi / 2) == pytest.approx((0.0, 0.0))
    # the paper's start (sqrt2, sqrt2, pi/2): y2 = atan2(x, y) = pi/4, y1 = y2 + theta - pi/2 = pi/4
    assert outputs_from_pose(math.sqrt(2), math.sqrt(2), math.pi / 2) == pytest.approx((math.pi / 4,) * 2)


def test_step1_paper_equations():
    y1, y2, dh, k1, k2 = 0.7, -0.4, 4.0, 0.4, 3.0
    u1, u2, rate = step1_paper(y1, y2, dh, k1, k2, 17, 19)
    p = -(0.4 ** (17 / 19))
    assert u1 == pytest.approx(dh * k2 * p / math.sin(y1))  # eq. (16)
    assert u2 == pytest.approx(-k1 * y1 + k2 * p)  # eq. (17)
    assert rate == pytest.approx(dh * k2 * p / math.tan(y1))  # eq. (13)
    # closed loop (15): dy2/dt = -u1 sin(y1)/d = -(d_hat/d) k2 y2^(b/g) with d = d_hat
    assert -u1 * math.sin(y1) / dh == pytest.approx(-k2 * p)
    # no division by zero at y1 = 0
    u1, u2, rate = step1_paper(0.0, 0.3, 4.0, k1, k2, 17, 19)
    assert math.isfinite(u1) and math.isfinite(rate)


def test_step2_paper_moves_toward_the_goal():
    # ahead of the goal (y > 0), aligned: e_current points backward (-x body): u1 < 0
    assert step2_paper(0.1, -1.0, 10.0) == pytest.approx(-1.0)
    assert step2_paper(0.1, 1.0, 10.0) == pytest.approx(1.0)


@given(
    u1=st.floats(-1e6, 1e6), u2=st.floats(-1e6, 1e6),
    p1=st.floats(-1, 1), p2=st.floats(-2, 2), dt=st.floats(1e-3, 0.5),
)
def test_common_scale_meets_speed_limits(u1, u2, p1, p2, dt):
    sig = common_scale(u1, u2, PIONEER, (p1, p2), dt)
    assert 0.0 <= sig <= 1.0
    assert abs(sig * u1) <= PIONEER.max_v * (1 + 1e-9)
    assert abs(sig * u2) <= PIONEER.max_w * (1 + 1e-9)
    iv_ok = abs(sig * u1 - p1) <= PIONEER.max_acc_v * dt * (1 + 1e-9) + 1e-12
    # when a common factor meeting the acceleration limits exists, it is used
    if u1 == 0.0 and u2 == 0.0:
        assert sig in (0.0, 1.0) or iv_ok


def test_common_scale_none_is_identity():
    assert common_scale(100.0, -50.0, None) == 1.0


@pytest.mark.parametrize("max_v, max_w", [(0.5, 0.25), (0.25, 0.5), (2.0, 0.1)])
def test_common_scale_is_the_largest_factor_meeting_each_limit_on_its_own_channel(max_v, max_w):
    # sigma is the *largest* factor with |sigma u1| <= max_v and |sigma u2| <= max_w: each bound on its own
    # channel (a u2 bound from max_v would send up to max_v / max_w times the yaw limit on a base with
    # max_v > max_w)
    lim = SpeedLimits(max_v, max_w)
    assert common_scale(0.0, 10.0, lim) == pytest.approx(max_w / 10.0)  # yaw only: the yaw limit binds
    assert common_scale(10.0, 0.0, lim) == pytest.approx(max_v / 10.0)  # forward only: the speed limit
    assert common_scale(-40.0, 40.0, lim) == pytest.approx(min(max_v, max_w) / 40.0)
    assert common_scale(0.5 * max_v, -0.5 * max_w, lim) == 1.0  # within both: unscaled
    for u1, u2 in ((0.0, 3.0), (3.0, 0.0), (1.0, -7.0), (-9.0, 0.2), (30.0, 30.0)):
        sig = common_scale(u1, u2, lim)
        assert abs(sig * u1) <= max_v * (1 + 1e-12) and abs(sig * u2) <= max_w * (1 + 1e-12)
        # and no larger factor would do: one limit is met with equality
        assert max(abs(sig * u1) / max_v, abs(sig * u2) / max_w) == pytest.approx(1.0)


def test_wrap_keeps_angles_in_range_unchanged_and_odd_power_fixes_one():
    for a in (-3.0, -2.5, -1.0, -0.3, 0.0, 0.3, 0.9, 1.0, 3.0, math.pi):
        assert wrap(a) == pytest.approx(a, abs=1e-12)
        assert wrap(a + 2 * math.pi) == pytest.approx(a, abs=1e-12)
        assert wrap(a - 4 * math.pi) == pytest.approx(a, abs=1e-12)
    assert wrap(-math.pi) == pytest.approx(math.pi)  # (-pi, pi]
    assert odd_power(1.0, 17, 19) == 1.0 and odd_power(-1.0, 17, 19) == -1.0
    assert odd_power(0.0, 17, 19) == 0.0


def test_outputs_from_pose_on_the_axes_and_at_the_goal():
    # y2 = atan2(x, y): a quarter turn on the x axis, pi behind the goal, 0 at the goal itself
    assert outputs_from_pose(1.0, 0.0, math.pi / 2)[1] == pytest.approx(math.pi / 2)
    assert outputs_from_pose(-1.0, 0.0, math.pi / 2)[1] == pytest.approx(-math.pi / 2)
    assert outputs_from_pose(0.0, -1.0, math.pi / 2)[1] == pytest.approx(math.pi)
    assert outputs_from_pose(0.0, 0.0, math.pi / 2) == (0.0, 0.0)
    y1, y2 = outputs_from_pose(0.0, 0.0, math.pi / 2 + 0.3)
    assert y2 == 0.0 and y1 == pytest.approx(0.3)


def test_step1_paper_keeps_the_sign_of_a_tiny_sin_y1():
    # |sin y1| is floored at sin_min with its sign: a tiny negative y1 steers like a negative y1, and
    # y1 = 0 (either zero) like a positive one
    k1, k2, dh = 0.4, 3.0, 4.0
    pos, _, rate_pos = step1_paper(1e-9, 0.3, dh, k1, k2, 17, 19, sin_min=1e-6)
    neg, _, rate_neg = step1_paper(-1e-9, 0.3, dh, k1, k2, 17, 19, sin_min=1e-6)
    assert pos > 0.0 and neg == pytest.approx(-pos) and rate_neg == pytest.approx(-rate_pos)
    assert pos == pytest.approx(dh * k2 * odd_power(0.3, 17, 19) / 1e-6)
    zero = step1_paper(0.0, 0.3, dh, k1, k2, 17, 19, sin_min=1e-6)
    assert step1_paper(-0.0, 0.3, dh, k1, k2, 17, 19, sin_min=1e-6) == zero and zero[0] == pytest.approx(pos)


def test_channel_interval_without_a_nominal_speed():
    from controller.law import _channel_interval

    assert _channel_interval(0.0, 0.1, 0.1) == (-math.inf, math.inf)  # zero is within one step
    assert _channel_interval(0.0, -0.1, 0.1) == (-math.inf, math.inf)
    assert _channel_interval(0.0, 0.5, 0.1) is None  # no factor brings it within one step of 0.5
    assert _channel_interval(2.0, 0.5, 0.1) == pytest.approx((0.2, 0.3))
    assert _channel_interval(-2.0, 0.5, 0.1) == pytest.approx((-0.3, -0.2))


ACC = SpeedLimits(max_v=10.0, max_w=10.0, max_acc_v=1.0, max_acc_w=2.0)  # steps of 0.1, 0.2 at dt = 0.1


def test_common_scale_meets_each_acceleration_limit_on_its_own_channel():
    # the largest factor within one step of the last output on each channel, each with its own step
    assert common_scale(1.0, 0.0, ACC, (0.5, 0.0), 0.1) == pytest.approx(0.6)  # speed step 0.1
    assert common_scale(0.0, 1.0, ACC, (0.0, 0.5), 0.1) == pytest.approx(0.7)  # yaw step 0.2
    assert common_scale(1.0, 1.0, ACC, (0.5, 0.5), 0.1) == pytest.approx(0.6)  # the tighter one
    # one channel without an acceleration limit: the other still applies
    lim = SpeedLimits(10.0, 10.0, max_acc_v=math.inf, max_acc_w=1.0)
    assert common_scale(0.0, 1.0, lim, (0.0, 0.5), 0.1) == pytest.approx(0.6)
    assert common_scale(1.0, 1.0, lim, (0.0, 0.5), 0.1) == pytest.approx(0.6)
    lim = SpeedLimits(10.0, 10.0, max_acc_v=1.0, max_acc_w=math.inf)
    assert common_scale(1.0, 1.0, lim, (0.5, 0.0), 0.1) == pytest.approx(0.6)
    # no time step (the first command, or a clock that did not move): the speed limits only
    assert common_scale(40.0, 0.0, ACC, (0.0, 0.0), 0.0) == pytest.approx(0.25)
    assert common_scale(40.0, 0.0, ACC, (0.0, 0.0), None) == pytest.approx(0.25)
    # a long step (0.5 s) still limits: 0.5 m/s from rest at 1 m/s^2
    assert common_scale(4.0, 0.0, ACC, (0.0, 0.0), 0.5) == pytest.approx(0.125)
    # the speed limit binds before the acceleration limit
    assert common_scale(0.0, 0.5, SpeedLimits(1.0, 0.25, 1.0, 10.0), (0.0, 0.25), 0.1) == pytest.approx(0.5)


def test_common_scale_without_a_feasible_factor_minimises_the_relative_violation():
    # a reversal: no positive factor is within one step of the last output; stop (0) rather than reverse
    assert common_scale(0.5, -1.0, SpeedLimits(10.0, 10.0, math.inf, 1.0), (0.5, 1.0), 0.1) == 0.0
    assert common_scale(-1.0, 0.0, ACC, (1.0, 0.0), 0.1) == 0.0
    # the channels' intervals do not meet: the endpoint of either channel that violates least (relative
    # to each channel's own step), here the speed channel's lower one
    assert common_scale(1.0, 1.0, ACC, (0.9, 0.5), 0.1) == pytest.approx(0.8)
    assert common_scale(2.0, 2.0, ACC, (0.9, 0.5), 0.1) == pytest.approx(0.4)
    assert common_scale(2.0, 2.0, ACC, (0.5, 0.9), 0.1) == pytest.approx(0.3)  # an upper endpoint
    # the speed channel cannot be met (u1 = 0 after 0.15 m/s, one step is 0.1): violation 0.5 whatever the
    # factor; then the factor that keeps the yaw channel's own violation below that
    lim = SpeedLimits(10.0, 0.18, 1.0, 1.0)
    assert common_scale(0.0, 1.0, lim, (0.15, 0.0), 0.1) == pytest.approx(0.1)
    lim = SpeedLimits(10.0, 0.25, 2.0, 1.0)  # steps 0.2 and 0.1: relative to each channel's own step
    assert common_scale(0.0, 1.0, lim, (0.3, 0.0), 0.1) == pytest.approx(0.1)
    # a channel whose acceleration limit is zero cannot change at all: it is left to the driver's limits
    lim = SpeedLimits(10.0, 10.0, max_acc_v=0.0, max_acc_w=1.0)
    assert common_scale(0.0, 1.0, lim, (0.5, 0.0), 0.1) == pytest.approx(0.1)


# ------------------------------------------------------------------------------- config
def test_config_files_load_and_validate(tmp_path):
    paper = load_controller_config("paper")
    robust = load_controller_config("robust")
    assert paper.mode == "paper" and (paper.k1, paper.k2, paper.beta, paper.gamma) == (0.4, 3.0, 17, 19)
    assert paper.d_hat0 == 4.0 and paper.tau_v_deg == 7.0 and paper.limits is None
    assert robust.mode == "robust" and robust.limits.max_v == 0.75
    assert ControllerConfig().mode == "robust"
    lim = SpeedLimits(0.5, 1.0, 0.5, 2.0)
    assert load_controller_config("robust", limits=lim).limits == lim

    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"mode": "robust", "beta": 18}))
    with pytest.raises(ControllerConfigError, match=r"bad\.yaml.*'beta'.*odd"):
        load_controller_config(bad)
    bad.write_text(yaml.safe_dump({"k1": -1.0}))
    with pytest.raises(ControllerConfigError, match=r"bad\.yaml.*'k1'.*> 0"):
        load_controller_config(bad)
    bad.write_text(yaml.safe_dump({"gain_k1": 1.0}))
    with pytest.raises(ControllerConfigError, match=r"bad\.yaml.*unknown field.*gain_k1"):
        load_controller_config(bad)
    bad.write_text(yaml.safe_dump({"limits": {"max_v": 1.0}}))
    with pytest.raises(ControllerConfigError, match=r"limits\.max_w"):
        load_controller_config(bad)
    bad.write_text(yaml.safe_dump({"beta": 19, "gamma": 17}))
    with pytest.raises(ControllerConfigError, match=r"'beta' < 'gamma'"):
        load_controller_config(bad)
    bad.write_text(yaml.safe_dump({"mode": "fast"}))
    with pytest.raises(ControllerConfigError, match=r"'mode'"):
        load_controller_config(bad)
    bad.write_text("k1: [1, 2")
    with pytest.raises(ControllerConfigError, match=r"bad\.yaml: not valid YAML"):
        load_controller_config(bad)
    with pytest.raises(FileNotFoundError, match="no controller configuration"):
        load_controller_config("does_not_exist")


# --------------------------------------------------------------------------- the machine
def test_paper_mode_follows_the_equations_and_switches_at_tau_v():
    cfg = load_controller_config("paper")
    c = ServoController(cfg)
    cmd = c.update(meas(y1=math.pi / 4, y2=math.pi / 4), T0)
    assert c.phase is Phase.STEP1
    u1, u2, _ = step1_paper(math.pi / 4, math.pi / 4, 4.0, 0.4, 3.0, 17, 19)
    assert (cmd.u1, cmd.u2) == pytest.approx((u1, u2))
    assert cmd.u1 == pytest.approx(13.7, abs=0.05)  # the paper's start: peak u1 about 13.7 m/s
    cmd = c.update(meas(y1=math.radians(5), y2=math.radians(3), s=0.2), T0 + 10_000_000)
    assert c.phase is Phase.STEP2 and cmd.u2 == 0.0
    assert cmd.u1 == pytest.approx(cfg.k_t * 0.2 * -math.cos(math.radians(5)))
    cmd = c.update(meas(y1=0.01, y2=0.01, s=1e-4), T0 + 20_000_000)
    assert c.phase is Phase.DONE and cmd.is_zero
    c.reset()
    assert c.phase is Phase.START and c.d_hat == cfg.d_hat0


def test_paper_mode_preliminary_rotation_when_y1_is_zero():
    c = ServoController(load_controller_config("paper"))
    cmd = c.update(meas(y1=0.0, y2=0.5), T0)
    assert c.phase is Phase.ROTATE and cmd.u1 == 0.0 and cmd.u2 != 0.0


def test_saturation_scales_both_inputs_by_one_factor():
    cfg = load_controller_config("paper").with_limits(SpeedLimits(0.75, math.radians(100)))
    c = ServoController(cfg)
    cmd = c.update(meas(y1=math.pi / 4, y2=math.pi / 4), T0)
    u1, u2, _ = step1_paper(math.pi / 4, math.pi / 4, 4.0, 0.4, 3.0, 17, 19)
    assert abs(cmd.u1) == pytest.approx(0.75)
    assert cmd.u2 / cmd.u1 == pytest.approx(u2 / u1)  # same direction in (u1, u2): same path
    assert cmd.scale == pytest.approx(0.75 / abs(u1))


@pytest.mark.parametrize("mode", ["paper", "robust"])
def test_stale_invalid_and_missing_give_zero_and_hold_the_phase(mode):
    c = ServoController(load_controller_config(mode))
    c.update(meas(y1=0.6, y2=0.4), T0)
    phase = c.phase
    assert phase is not Phase.START
    age = int(2 * c.config.max_measurement_age * 1e9)
    for m, now, why in (
        (None, T0 + 1, "no_measurement"),
        (meas(y1=0.6, y2=0.4, stamp=T0), T0 + age, "stale"),
        (meas(y1=0.6, y2=0.4, stamp=T0 + 2, quality="lost"), T0 + 3, "invalid"),
        (meas(y1=0.6, y2=0.4, stamp=T0 + 2, quality="too_few_features"), T0 + 3, "invalid"),
        (meas(y1=math.nan, y2=0.4, stamp=T0 + 2), T0 + 3, "degenerate"),
        (meas(y1=0.6, y2=0.4, stamp=T0 + 2, e_current=(0.0, 0.0, 0.0)), T0 + 3, "degenerate"),
    ):
        cmd = c.update(m, now)
        assert cmd.is_zero and cmd.reason == why and c.phase is phase


finite = st.floats(allow_nan=True, allow_infinity=True)
anyfloat = st.one_of(finite, st.floats(-10, 10))
vec = st.tuples(anyfloat, anyfloat, anyfloat)
measurements = st.builds(
    Measurement,
    stamp_ns=st.one_of(st.integers(T0 - 10**10, T0 + 10**10), st.just(T0)),
    y1=anyfloat, y2=anyfloat, e_goal=vec, e_current=vec, s=anyfloat, s_px=anyfloat,
    inliers=st.integers(0, 500),
    quality=st.sampled_from(["good", "short_baseline", "too_few_features", "lost", "bogus"]),
    latency_s=anyfloat,
)


@settings(max_examples=150)
@given(mode=st.sampled_from(["paper", "robust"]),
       seq=st.lists(st.one_of(st.none(), measurements), max_size=25), limited=st.booleans())
def test_nothing_non_finite_ever_leaves_the_controller(mode, seq, limited):
    cfg = load_controller_config(mode).with_limits(PIONEER if limited else None)
    if not limited:
        cfg = replace(cfg, limits=None)
    c = ServoController(cfg)
    now = T0
    for m in seq:
        now += 100_000_000
        if m is not None:
            m = replace(m, stamp_ns=now - 50_000_000) if m.stamp_ns == T0 else m
        before = c.phase
        cmd = c.update(m, now)
        assert isinstance(cmd, Command)
        assert math.isfinite(cmd.u1) and math.isfinite(cmd.u2) and math.isfinite(cmd.d_hat)
        assert math.isfinite(cmd.scale)
        if cmd.reason in ("no_measurement", "stale", "invalid", "degenerate"):
            assert cmd.is_zero and c.phase is before
        if limited:
            assert abs(cmd.u1) <= PIONEER.max_v * (1 + 1e-9) and abs(cmd.u2) <= PIONEER.max_w * (1 + 1e-9)


def _into_step2(c: ServoController, half: int) -> int:
    """Drive a robust controller into step 2 with exact-looking measurements; returns the time (ns)."""
    now = T0
    y2 = 0.0 if half > 0 else math.pi
    for _ in range(400):
        now += 100_000_000
        c.update(meas(y1=y2, y2=y2, s=0.3, stamp=now), now)
        if c.phase is Phase.STEP2:
            return now
    raise AssertionError(f"not in step 2: {c.phase}")


@settings(max_examples=60)
@given(noise=st.lists(st.tuples(st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi),
                                st.sampled_from([-1.0, 1.0]), st.floats(0.002, 0.02)),
                      min_size=5, max_size=30),
       half=st.sampled_from([1, -1]))
def test_step2_direction_does_not_flip_with_a_noisy_epipole(noise, half):
    c = ServoController(load_controller_config("robust"))
    now = _into_step2(c, half)
    expected = -half  # ahead of the goal: backward; on the half behind it: forward
    s = 0.03
    moved = 0
    for y1, y2, sign, ds in noise:
        now += 100_000_000
        s = max(s - ds * 0.1, 0.01)  # s decreasing toward the goal, noisy epipoles near it
        ec = (sign, 0.0, 0.0)
        cmd = c.update(meas(y1=y1, y2=y2, s=s, stamp=now, quality="short_baseline", e_current=ec), now)
        assert c.phase is Phase.STEP2
        # never the other way (the common acceleration factor may pause the robot on a yaw reversal)
        assert cmd.u1 * expected >= 0.0
        moved += cmd.u1 * expected > 0.0
    assert moved >= len(noise) // 2


@pytest.mark.parametrize("quality", ["good", "short_baseline"])
def test_step2_steers_off_a_lateral_offset_until_s_is_below_steer_min_s(quality):
    """Heading on the axis (y1 - y2 = 0), the goal seen 2° to one side (a lateral offset): step 2 turns
    against it while s > steer_min_s, a short baseline included (a campaign's runs ended 1.5 cm beside
    the goal when steering stopped with the quality "good"); below steer_min_s it only holds the heading."""
    cfg = load_controller_config("robust")
    c = ServoController(cfg)
    now = _into_step2(c, 1)
    y2 = math.radians(2.0)

    def step(s: float) -> Command:
        nonlocal now
        now += 100_000_000
        cmd = c.update(meas(y1=y2, y2=y2, s=s, stamp=now, quality=quality, e_current=(1.0, 0.0, 0.0)), now)
        assert c.phase is Phase.STEP2 and cmd.reason == "ok"
        return cmd

    steering = [step(s).u2 for s in (0.012, 0.011, 0.010, 0.009, 0.008)]
    assert all(u2 < 0.0 for u2 in steering)  # heading target -lateral_gain * y2
    assert cfg.steer_min_s > 0.0015
    held = [step(0.0015).u2 for _ in range(5)]
    assert held[-1] == 0.0  # heading on the axis, nothing to steer: no rotation


def test_step2_one_s_of_the_other_sign_does_not_reverse_u1_a_sustained_change_does():
    # a signed s (the vision pipeline's): its side is decided on the trimmed mean of the last s_window
    # values, so one noisy s of the other sign near the goal neither reverses nor stops u1, while a
    # sustained change of sign (the robot passed the goal along the axis) turns it back
    c = ServoController(load_controller_config("robust"))
    now = _into_step2(c, 1)

    def step(s: float) -> float:
        nonlocal now
        now += 100_000_000
        cmd = c.update(meas(y1=0.0, y2=0.0, s=s, stamp=now, quality="short_baseline",
                            e_current=(1.0, 0.0, 0.0)), now)
        assert c.phase is Phase.STEP2 and cmd.reason == "ok"
        return cmd.u1

    before = [step(s) for s in (0.05, 0.048, 0.046, 0.044, 0.042)]
    assert all(u < 0.0 for u in before)  # ahead of the goal, facing it: backward toward it
    assert step(-0.04) < 0.0  # one outlier of the other sign: still toward the goal, not stopped
    after = [step(s) for s in (0.040, 0.038, 0.036)]
    assert all(u < 0.0 for u in after)
    passed = [step(s) for s in (-0.010, -0.012, -0.014, -0.016, -0.018)]
    assert passed[0] < 0.0  # the first s past the goal is not yet a trend
    assert max(passed) > 0.0  # sustained: back toward the goal


@pytest.mark.parametrize("mode", ["paper", "robust"])
def test_each_bad_measurement_gives_its_reason_and_a_zero_command(mode):
    from dataclasses import replace as _r

    good = meas(y1=0.5, y2=0.3, s=0.1)
    cases = [
        (None, "no_measurement"),
        (_r(good, stamp_ns=True), "invalid"),  # a bool is not a time
        (_r(good, stamp_ns=float(T0)), "invalid"),
        (_r(good, stamp_ns="x"), "invalid"),
        (_r(good, stamp_ns=T0 - 600_000_000), "stale"),  # 0.6 s old, the limit is 0.5 s
        (_r(good, stamp_ns=T0 + 600_000_000), "stale"),  # 0.6 s in the future
        (_r(good, quality="lost"), "invalid"),
        (_r(good, quality="too_few_features"), "invalid"),
        (_r(good, quality="excellent"), "invalid"),  # not a quality we know
        (_r(good, quality=3), "invalid"),
        (_r(good, y1=math.nan), "degenerate"),
        (_r(good, y1="a"), "degenerate"),
        # text that float() reads: the laws use the fields, so these raised TypeError out of update()
        (_r(good, y1="0.5"), "degenerate"),
        (_r(good, y2="0.3"), "degenerate"),
        (_r(good, s="0.1"), "degenerate"),
        (_r(good, e_current=("1", 0.0, 0.0)), "degenerate"),
        (_r(good, y1=True), "degenerate"),
        (_r(good, e_goal=None), "degenerate"),
        (_r(good, y1=Fraction(10**400)), "degenerate"),  # a number, but none a float can hold
        (_r(good, e_current=(1.0, 0.0)), "degenerate"),
        (_r(good, e_goal=(1.0, 0.0, math.inf)), "degenerate"),
        (_r(good, y1=4.1), "degenerate"),
        (_r(good, y1=-4.1), "degenerate"),
        (_r(good, y2=4.1), "degenerate"),
        (_r(good, y2=-4.1), "degenerate"),
        (_r(good, s=4.1), "degenerate"),
        (_r(good, e_current=(0.3, 0.0, 0.0)), "degenerate"),  # not a unit vector
        (_r(good, e_current=(1.6, 0.0, 0.0)), "degenerate"),
    ]
    for m, reason in cases:
        c = ServoController(load_controller_config(mode))
        cmd = c.update(m, T0)
        assert (cmd.reason, cmd.u1, cmd.u2, cmd.scale, c.phase) == (reason, 0.0, 0.0, 0.0, Phase.START), m
    # and the edges that are still good
    for m in (_r(good, stamp_ns=T0 - 400_000_000), _r(good, stamp_ns=T0 + 400_000_000),
              _r(good, quality="short_baseline"), _r(good, y1=3.9, y2=-3.9),
              _r(good, e_current=(0.6, 0.0, 0.0)), _r(good, e_current=(0.0, 1.4, 0.0)),
              _r(good, y2=0)):
        cmd = ServoController(load_controller_config(mode)).update(m, T0)
        assert cmd.reason == "ok", m
    # numpy's float32 (not a float subclass) in any field the laws use gives the same command as floats
    ref = ServoController(load_controller_config(mode)).update(good, T0)
    f32 = _r(good, y1=np.float32(good.y1), y2=np.float32(good.y2), s=np.float32(good.s),
             e_current=tuple(np.float32(v) for v in good.e_current))
    exact = _r(good, y1=float(f32.y1), y2=float(f32.y2), s=float(f32.s),
               e_current=tuple(float(v) for v in f32.e_current))
    cmd = ServoController(load_controller_config(mode)).update(f32, T0)
    assert cmd == ServoController(load_controller_config(mode)).update(exact, T0) and cmd.reason == "ok"
    assert cmd.u1 == pytest.approx(ref.u1, rel=1e-5) and cmd.u2 == pytest.approx(ref.u2, rel=1e-5)
    if mode == "robust":  # in step 2 u1 is k_t * s itself
        c32, c64 = (ServoController(load_controller_config(mode)) for _ in range(2))
        now = _into_step2(c32, 1)
        assert _into_step2(c64, 1) == now
        now += 100_000_000
        m32 = meas(y1=0.0, y2=0.0, s=np.float32(0.05), stamp=now, quality="short_baseline",
                   e_current=(1.0, 0.0, 0.0))
        cmd = c32.update(m32, now)
        assert cmd.reason == "ok" and cmd.u1 < 0.0
        assert cmd == c64.update(_r(m32, s=float(np.float32(0.05))), now)


def test_paper_mode_phases_and_commands_step_by_step():
    # limits off, so each command is the law's own value
    cfg = replace(load_controller_config("paper"), limits=None, sin_min=0.05)
    d0 = cfg.d_hat0
    deg = math.pi / 180.0
    for y1, sign in ((0.01 * deg, 1.0), (-0.01 * deg, -1.0), (0.0, 1.0)):
        c = ServoController(cfg)
        cmd = c.update(meas(y1=y1, y2=0.3, s=0.2), T0)
        target = sign * cfg.prelim_rotation_deg * deg  # the fixed rotation, toward y1's side (+ at 0)
        assert c.phase is Phase.ROTATE and cmd.u1 == 0.0
        assert cmd.u2 == pytest.approx(cfg.k_rot * (target - y1))
        cmd = c.update(meas(y1=target - 1.6 * sign * cfg.rotate_tol_deg * deg, y2=0.3, s=0.2,
                            stamp=T0 + 10**8), T0 + 10**8)
        assert c.phase is Phase.ROTATE and cmd.d_hat == d0  # still rotating, d_hat not moved
        # at the target: step 1 with the configured sin floor
        y1t = target - sign * 0.5 * cfg.rotate_tol_deg * deg
        cmd = c.update(meas(y1=y1t, y2=0.3, s=0.2, stamp=T0 + 2 * 10**8), T0 + 2 * 10**8)
        assert c.phase is Phase.STEP1
        u1, u2, _ = step1_paper(y1t, 0.3, d0, cfg.k1, cfg.k2, cfg.beta, cfg.gamma, cfg.sin_min)
        assert (cmd.u1, cmd.u2) == (pytest.approx(u1), pytest.approx(u2))
    # step 1 with a tiny y1: the configured floor (0.05), not the law's default
    c = ServoController(cfg)
    cmd = c.update(meas(y1=0.02, y2=0.3, s=0.2), T0)
    assert c.phase is Phase.STEP1
    assert cmd.u1 == pytest.approx(d0 * cfg.k2 * odd_power(0.3, cfg.beta, cfg.gamma) / 0.05)
    # step 2 only when both outputs are below tau_v
    tau = cfg.tau_v_deg * deg
    c = ServoController(cfg)
    c.update(meas(y1=0.5 * tau, y2=3.0 * tau, s=0.2), T0)
    assert c.phase is Phase.STEP1
    cmd = c.update(meas(y1=0.5 * tau, y2=0.5 * tau, s=0.2, e_current=(-1.0, 0.0, 0.0), stamp=T0 + 10**8),
                   T0 + 10**8)
    assert c.phase is Phase.STEP2 and cmd.u2 == 0.0
    d_before = cmd.d_hat
    cmd = c.update(meas(y1=0.5 * tau, y2=0.5 * tau, s=0.2, e_current=(-1.0, 0.0, 0.0), stamp=T0 + 2 * 10**8),
                   T0 + 2 * 10**8)
    assert cmd.u1 == pytest.approx(step2_paper(0.2, -1.0, cfg.k_t)) and cmd.d_hat == d_before  # no d_hat'


def test_robust_mirror_starts_on_the_two_halves_of_the_goal_axis_give_mirrored_commands():
    # a start with |y2| > 90 deg is the start on the other half of the axis with y1, y2 turned by pi: the
    # same law, u1 of the opposite sign (and of the same size)
    cfg = replace(load_controller_config("robust"), limits=None)
    for y1, y2 in ((-0.7, 0.6), (0.5, -0.4), (-0.8, 1.2)):
        a, b = ServoController(cfg), ServoController(cfg)
        y1b, y2b = wrap(y1 + math.pi), wrap(y2 + math.pi)
        for k in range(3):
            now = T0 + k * 10**8
            ca = a.update(meas(y1=y1, y2=y2, s=0.3, stamp=now), now)
            cb = b.update(meas(y1=y1b, y2=y2b, s=0.3, stamp=now), now)
            assert a.phase is b.phase
            assert cb.u1 == pytest.approx(-ca.u1, abs=1e-12) and cb.u2 == pytest.approx(ca.u2, abs=1e-12)
    # between 60 and 90 degrees it is still the near half: a rotation toward -45 deg first
    c = ServoController(cfg)
    cmd = c.update(meas(y1=0.0, y2=1.2, s=0.3), T0)
    assert c.phase is Phase.ROTATE and cmd.u2 < 0.0


def test_robust_without_limits_and_with_a_yaw_resolution():
    # no limits at all: no floors, no stopping bounds, nothing raised
    c = ServoController(replace(load_controller_config("robust"), limits=None))
    cmd = c.update(meas(y1=0.0, y2=0.6, s=0.3), T0)
    assert c.phase is Phase.ROTATE
    small = c.update(meas(y1=-0.785 + 0.06, y2=0.6, s=0.3, stamp=T0 + 10**8), T0 + 10**8)
    assert small.u2 == pytest.approx(c.config.k_rot * wrap(-math.radians(45.0) - (-0.785 + 0.06)))
    assert small.d_hat == c.config.d_hat0  # a rotation does not move d_hat
    for k in range(2, 40):  # and on through step 1 without an error
        cmd = c.update(meas(y1=-math.radians(45.0), y2=0.6 - 0.01 * k, s=0.3, stamp=T0 + k * 10**8),
                       T0 + k * 10**8)
        assert cmd.reason == "ok"
    # a yaw-rate resolution: a small rotation is raised to 1.05 quantum, not more
    lim = SpeedLimits(0.75, math.radians(100), w_quantum=math.radians(1.0))
    c = ServoController(replace(load_controller_config("robust"), limits=lim))
    c.update(meas(y1=0.0, y2=0.6, s=0.3), T0)
    now = T0 + 10**8
    cmd = c.update(meas(y1=-math.radians(45.0) + math.radians(3.1), y2=0.6, s=0.3, stamp=now), now)
    assert c.phase is Phase.ROTATE
    assert abs(cmd.u2) == pytest.approx(max(c.config.k_rot * math.radians(3.1), 1.05 * math.radians(1.0)))


def test_robust_rotates_first_then_spirals_with_y1_held_away_from_zero():
    c = ServoController(load_controller_config("robust"))
    cmd = c.update(meas(y1=0.0, y2=0.6, s=0.3), T0)
    assert c.phase is Phase.ROTATE and cmd.u1 == 0.0
    # at the rotation target y1 = -sign(y2) * 45 deg step 1 starts and approaches (d' = u1 cos y1 < 0)
    cmd = c.update(meas(y1=-math.radians(45), y2=0.6, s=0.3, stamp=T0 + 10**8), T0 + 10**8)
    assert c.phase is Phase.STEP1
    assert cmd.u1 * math.cos(-math.radians(45)) < 0.0


def test_limits_come_from_the_base_configuration(tmp_path):
    lim = limits_from_base("pioneer3dx")
    assert lim.max_v == pytest.approx(0.75) and lim.max_w == pytest.approx(math.radians(100), rel=1e-4)
    assert lim.max_acc_v > 0 and lim.max_acc_w > 0
    base = tmp_path / "base.yaml"
    base.write_text(yaml.safe_dump({"protocol": "arcos"}))
    with pytest.raises(ControllerConfigError, match=r"base\.yaml: field 'limits' is missing"):
        limits_from_base(base)
    base.write_text(yaml.safe_dump({"limits": {"max_v": -1.0, "max_w": 1.0}}))
    with pytest.raises(ControllerConfigError, match=r"base\.yaml: field 'limits\.max_v' must be > 0"):
        limits_from_base(base)
    bad = tmp_path / "c.yaml"
    bad.write_text(yaml.safe_dump({"lateral_smoothing": 1.5}))
    with pytest.raises(ControllerConfigError, match=r"c\.yaml: field 'lateral_smoothing' must be in"):
        load_controller_config(bad)


def _to_done(c: ServoController) -> int:
    """Drive a controller to done with exact-looking measurements; returns the time (ns)."""
    now = T0
    for i in range(600):
        now += 100_000_000
        if c.phase in (Phase.START, Phase.ROTATE, Phase.STEP1) and i < 3:
            m = meas(y1=-math.radians(45), y2=0.4, s=0.3, stamp=now)  # at the robust rotation target
        elif c.phase in (Phase.START, Phase.ROTATE, Phase.STEP1, Phase.ALIGN):
            m = meas(y1=0.0, y2=0.0, s=0.3, stamp=now)
        else:
            m = meas(y1=0.0, y2=0.0, s=1e-6, stamp=now, quality="short_baseline")
        c.update(m, now)
        if c.phase is Phase.DONE:
            return now
    raise AssertionError(f"not done: {c.phase}")


@pytest.mark.parametrize("mode", ["paper", "robust"])
def test_restart_after_done_goes_again_exactly_as_a_fresh_controller(mode):
    c = ServoController(load_controller_config(mode).with_limits(PIONEER))
    now = _to_done(c)
    now += 100_000_000
    assert c.update(meas(y1=0.6, y2=0.4, s=0.3, stamp=now), now).reason == "done"  # done holds still
    d_before = c.d_hat
    assert c.restart() is Phase.DONE
    assert c.restarts == 1 and c.phase is Phase.START
    assert c.d_hat == c.config.d_hat0 and c.refinements == 0
    assert d_before != c.d_hat  # step 1 had adapted d_hat; the new run starts from d_hat0
    fresh = ServoController(c.config)
    moved = 0
    for k in range(1, 40):
        t = now + k * 100_000_000
        m = meas(y1=0.6 - 0.005 * k, y2=0.4 - 0.005 * k, s=0.3, stamp=t)
        a, b = c.update(m, t), fresh.update(m, t)
        assert a == b  # the same commands, phases and d_hat as a controller that never ran
        moved += not a.is_zero
    assert moved > 30 and c.phase is not Phase.DONE


def test_restart_in_the_middle_of_a_run_starts_from_the_start_phase():
    c = ServoController(load_controller_config("robust").with_limits(PIONEER))
    now = _into_step2(c, 1)
    was = c.restart()
    assert was is Phase.STEP2 and c.phase is Phase.START and c.restarts == 1
    # the first measurement of the new run decides the first phase again (here: rotate toward y1*)
    now += 100_000_000
    cmd = c.update(meas(y1=0.0, y2=0.6, s=0.3, stamp=now), now)
    assert c.phase is Phase.ROTATE and cmd.u1 == 0.0 and cmd.u2 != 0.0
    # refused measurements hold the start phase after a restart, as at boot
    c.restart()
    cmd = c.update(meas(y1=0.0, y2=0.6, s=0.3, stamp=now, quality="lost"), now)
    assert cmd.is_zero and cmd.reason == "invalid" and c.phase is Phase.START and c.restarts == 2


# ------------------------------------------------------------------ the driver's obstacle guard


def _guard_ctrl(timeout=2.0):
    from controller.config import ControllerConfig
    from controller.servo import ServoController

    return ServoController(ControllerConfig(blocked_timeout=timeout))


def test_guard_held_past_the_timeout_ends_blocked_and_zero():
    from controller.types import Phase

    c = _guard_ctrl(2.0)
    t0 = 1_000_000_000_000
    c.guard("stopped", t0)
    c.guard("stopped", t0 + 1_900_000_000)
    assert c.phase is not Phase.BLOCKED
    c.guard("latched", t0 + 2_000_000_000)
    assert c.phase is Phase.BLOCKED
    cmd = c.update(None, t0 + 2_100_000_000)
    assert cmd.is_zero and cmd.reason == "blocked" and cmd.phase is Phase.BLOCKED
    c.restart()
    assert c.phase is Phase.START  # "go again" after a blocked run


def test_guard_freeing_before_the_timeout_resets_the_wait():
    from controller.types import Phase

    c = _guard_ctrl(2.0)
    t0 = 1_000_000_000_000
    c.guard("stopped", t0)
    c.guard("slowing", t0 + 1_500_000_000)  # the box went away: the count starts again
    c.guard("stopped", t0 + 1_600_000_000)
    c.guard("stopped", t0 + 3_500_000_000)
    assert c.phase is not Phase.BLOCKED
    c.guard("stopped", t0 + 3_600_000_000)
    assert c.phase is Phase.BLOCKED


def test_step1_abeam_of_the_goal_with_s_zero_still_drives_while_the_vision_says_good():
    """Abeam of the goal the signed s is 0 at any distance (a campaign's run stood 2.3 m from the goal,
    measurement good, until its timeout): step 1's bounds take good_min_distance as the least distance
    then; a short baseline with s = 0 still gives zero (the robot may really be at the goal)."""
    cfg = load_controller_config("robust").with_limits(PIONEER)
    y1, y2 = 2.232, -1.732  # the campaign run's outputs in its step 1 (behind the goal's lateral line)

    def step1(quality: str) -> Command:
        c = ServoController(cfg)
        c.update(meas(y1=math.pi - math.radians(45.0), y2=y2, s=0.01), T0)  # at the rotation's target
        assert c.phase is Phase.STEP1
        cmd = None
        for i in range(1, 6):
            cmd = c.update(meas(y1=y1, y2=y2, s=0.0, quality=quality, stamp=T0 + i * 66_666_667),
                           T0 + i * 66_666_667)
        assert c.phase is Phase.STEP1
        return cmd

    moving = step1("good")
    assert abs(moving.u1) > 0.05, moving  # it drives on toward the axis
    assert abs(moving.u1) <= cfg.limits.max_v
    assert abs(step1("short_baseline").u1) < 1e-6  # held: the robot may really be at the goal
