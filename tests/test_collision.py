"""The obstacle guard's pure core (robot_driver.collision): zones, direction, rotation sweep, staleness,
bumper latch, bad readings; property tests that it never adds motion and never lets the robot move
toward an obstacle inside its stop zone."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from robot_driver.collision import (
    FREE,
    LATCHED,
    SLOWING,
    STOPPED,
    CollisionMonitor,
    Footprint,
    GuardConfig,
    GuardConfigError,
    SensorSpec,
    approach_speed,
    decide,
    signed_clearance,
)

FP = Footprint(front=0.21, rear=0.301, half_width=0.2125)  # Pioneer 3-DX (ARIA p3dx.p)
CFG = GuardConfig()


def pts(*p):
    return np.asarray(p, float).reshape(-1, 2)


def test_clearance_of_a_point_ahead_and_inside():
    d = signed_clearance(np.array([0.51, 0.0, -0.601, 0.0]), np.array([0.0, 0.5125, 0.0, 0.0]), FP)
    assert d[0] == pytest.approx(0.30) and d[1] == pytest.approx(0.30) and d[2] == pytest.approx(0.30)
    assert d[3] < 0  # the centre is inside


def test_box_ahead_stops_forward_but_not_backward():
    box = pts((0.21 + 0.05, 0.0), (0.26, 0.1), (0.26, -0.1))  # 5 cm ahead: inside the 10 cm stop zone
    fwd = decide(0.5, 0.0, box, FP, CFG)
    assert (fwd.u1, fwd.u2, fwd.state) == (0.0, 0.0, STOPPED)
    back = decide(-0.5, 0.0, box, FP, CFG)
    assert back.u1 < 0 and back.state != STOPPED


def test_box_behind_stops_backward_but_not_forward():
    box = pts((-0.301 - 0.05, 0.0))
    assert decide(-0.3, 0.0, box, FP, CFG).u1 == 0.0
    assert decide(0.3, 0.0, box, FP, CFG).u1 == pytest.approx(0.3)


def test_wall_alongside_does_not_stop_straight_travel():
    wall = pts(*[(x, 0.2125 + 0.06) for x in np.linspace(-1, 3, 41)])  # 6 cm to the left, parallel
    d = decide(0.4, 0.0, wall, FP, CFG)
    assert d.u1 == pytest.approx(0.4) or d.state == SLOWING  # slow zone may apply, never a stop
    assert d.u1 > 0


def test_approach_limits_speed_so_it_can_stop_before_the_stop_zone():
    for gap in (0.3, 0.6, 1.0, 2.0):
        box = pts((0.21 + CFG.stop_margin + gap, 0.0))
        d = decide(2.0, 0.0, box, FP, CFG)
        v = d.u1
        assert v * CFG.approach_time + v * v / (2 * CFG.deceleration) <= gap + 0.02
        assert v > 0


def test_approach_speed_formula():
    assert approach_speed(0.0, 0.5, 0.3) == 0.0
    v = approach_speed(1.0, 0.5, 0.3)
    assert v * 0.5 + v * v / 0.6 == pytest.approx(1.0)


def test_slow_zone_scales_by_slow_factor():
    cfg = GuardConfig(approach_time=0.01, deceleration=50.0)  # approach out of the way
    box = pts((0.21 + 0.3, 0.0))  # inside the 0.4 m slow zone, outside the stop zone
    d = decide(0.2, 0.1, box, FP, cfg)
    assert d.state == SLOWING and d.scale == pytest.approx(cfg.slow_factor)
    assert (d.u1, d.u2) == pytest.approx((0.1, 0.05))  # both scaled: the path is kept


def test_rotation_in_place_allowed_next_to_a_far_wall_and_blocked_by_a_near_one():
    far = pts((0.21 + 0.12, 0.0), (0.33, 0.2), (0.33, -0.2))  # 12 cm ahead: the sweeping corner misses
    assert decide(0.0, 1.0, far, FP, CFG).u2 == pytest.approx(1.0)
    near = pts(*[(0.25, y) for y in np.linspace(-0.5, 0.5, 21)])  # a wall 4 cm ahead: the corner hits it
    d = decide(0.0, 1.0, near, FP, CFG)
    assert d.u2 == 0.0 and d.state == STOPPED


def test_stopped_translation_keeps_a_safe_turn():
    box = pts((0.26, 0.0))  # one point 5 cm ahead, on the axis: the corners sweep past it
    d = decide(0.3, 0.5, box, FP, CFG)
    assert d.u1 == 0.0 and d.u2 == pytest.approx(0.5) and d.state == STOPPED


def test_stale_sensor_blocks_its_side_and_rotation():
    d = decide(0.3, 0.0, pts(), FP, CFG, stale_sides=frozenset({1}), stale_names=("sonar3",))
    assert d.u1 == 0.0 and "stale" in d.reason
    assert decide(-0.3, 0.0, pts(), FP, CFG, stale_sides=frozenset({1})).u1 == pytest.approx(-0.3)
    assert decide(0.0, 0.5, pts(), FP, CFG, stale_sides=frozenset({1})).u2 == 0.0
    assert decide(0.3, 0.0, pts(), FP, CFG, stale_sides=frozenset({0})).u1 == 0.0


def test_latched_is_zero_whatever_asked():
    d = decide(0.3, 0.3, pts(), FP, CFG, latched=True, latch_reason="bumper front 0x04")
    assert (d.u1, d.u2, d.state) == (0.0, 0.0, LATCHED) and "bumper" in d.reason


def test_nothing_around_is_free():
    d = decide(0.7, -0.4, pts(), FP, CFG)
    assert (d.u1, d.u2, d.state, d.scale) == (0.7, -0.4, FREE, 1.0)


def test_config_refuses_nonsense():
    with pytest.raises(GuardConfigError, match="slow_margin"):
        GuardConfig(stop_margin=0.5, slow_margin=0.2)
    with pytest.raises(GuardConfigError, match="approach_time"):
        GuardConfig(approach_time=0.0)
    with pytest.raises(GuardConfigError, match="slow_factor"):
        GuardConfig(slow_factor=1.5)


# ------------------------------------------------------------------------------------ properties

coord = st.floats(-3.0, 3.0, allow_nan=False)
vel = st.floats(-1.5, 1.5, allow_nan=False)
point_sets = st.lists(st.tuples(coord, coord), min_size=0, max_size=12)


@settings(max_examples=150, deadline=None)
@given(point_sets, vel, vel)
def test_never_increases_speed_nor_flips_sign(p, u1, u2):
    d = decide(u1, u2, pts(*p) if p else pts(), FP, CFG)
    assert abs(d.u1) <= abs(u1) + 1e-12 and abs(d.u2) <= abs(u2) + 1e-12
    assert d.u1 * u1 >= 0 and d.u2 * u2 >= 0
    assert math.isfinite(d.u1) and math.isfinite(d.u2)


@settings(max_examples=150, deadline=None)
@given(st.floats(0.0, CFG.stop_margin * 0.99), st.floats(-0.2, 0.2), st.floats(0.01, 1.5), vel,
       st.sampled_from([1, -1]))
# a point exactly on the rear edge, backing slowly while turning: it was taken for a point inside the
# footprint (only its distance to the centre checked), and the turn swept the edge into it
@example(gap=0.0, y=0.125, speed=0.015625, u2=1.0, direction=-1)
def test_never_moves_toward_an_obstacle_inside_the_stop_zone(gap, y, speed, u2, direction):
    """An obstacle in the stop zone on the side of travel: whatever comes out does not bring the
    footprint closer to it over the next few centimetres of motion."""
    x = (FP.front + gap) if direction > 0 else -(FP.rear + gap)
    p = pts((x, y))
    d = decide(direction * speed, u2, p, FP, CFG)
    if d.u1 == 0.0 and d.u2 == 0.0:
        return
    t = 0.03 / (abs(d.u1) + abs(d.u2) * FP.radius)
    if d.u1 != 0.0:  # translation kept: it must not approach the point
        from robot_driver.collision import moved_points

        mx, my = moved_points(p[:, 0], p[:, 1], d.u1, d.u2, np.array([0.0, t]))
        c = signed_clearance(mx, my, FP)
        assert c[1, 0] >= c[0, 0] - 0.003


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 5.0), st.floats(0.0, 0.5))
def test_stale_sensor_is_never_free(age_beyond, u):
    mon = CollisionMonitor(FP, [SensorSpec("front", 0.17, 0.0, 0.0, math.radians(30), 0.1, 5.0)], CFG)
    mon.reading(0, 5.0, 0.0)  # no echo: free
    assert mon.limit(0.3, 0.0, 0.5).u1 == pytest.approx(0.3)
    d = mon.limit(0.3 + u, 0.0, CFG.sensor_timeout + 1e-3 + age_beyond)
    assert d.u1 == 0.0 and d.state == STOPPED and mon.status.stale == ("front",)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(vel, vel), min_size=1, max_size=10))
def test_latched_until_cleared(cmds):
    mon = CollisionMonitor(FP, [], CFG)
    mon.bumpers(0x04, 0)
    mon.bumpers(0, 0)  # released: still latched
    for u1, u2 in cmds:
        d = mon.limit(u1, u2, 1.0)
        assert (d.u1, d.u2, d.state) == (0.0, 0.0, LATCHED)
    assert mon.clear()
    assert mon.limit(0.2, 0.0, 1.0).u1 == pytest.approx(0.2)


def test_cleared_while_pressed_allows_backing_away_only():
    mon = CollisionMonitor(FP, [], CFG)
    mon.bumpers(0x02, 0)
    mon.clear()
    mon.bumpers(0x02, 0)  # still pressed: not a new hit, not latched again
    assert not mon.latched
    assert mon.limit(0.2, 0.0, 1.0).u1 == 0.0
    assert mon.limit(-0.2, 0.0, 1.0).u1 == pytest.approx(-0.2)
    assert mon.limit(0.0, 0.5, 1.0).u2 == 0.0


@settings(max_examples=100, deadline=None)
@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.just(-0.01), st.just(5.2),
                 st.text(max_size=3), st.none()))
def test_bad_reading_is_counted_and_ignored(r):
    mon = CollisionMonitor(FP, [SensorSpec("front", 0.17, 0.0, 0.0, math.radians(30), 0.1, 5.0)], CFG)
    mon.reading(0, 0.1, 0.0)  # an obstacle 6 cm ahead of the front edge: inside the stop zone
    ok = mon.reading(0, r, 0.1)
    assume(not ok)
    assert mon.status.invalid == 1
    assert mon.limit(0.3, 0.0, 0.2).u1 == 0.0  # the old obstacle still counts: never "free"


def test_unknown_sensor_index_is_counted():
    mon = CollisionMonitor(FP, [], CFG)
    assert not mon.reading(3, 1.0, 0.0) and mon.status.invalid == 1


def test_below_min_range_is_an_obstacle_at_min_range():
    s = SensorSpec("front", 0.17, 0.0, 0.0, math.radians(30), 0.1, 5.0)
    mon = CollisionMonitor(FP, [s], CFG)
    mon.reading(0, 0.0, 0.0)  # 0: closer than the sonar can tell
    assert mon.limit(0.3, 0.0, 0.1).u1 == 0.0


def _front_sonar_monitor():
    s = SensorSpec("front", 0.21, 0.0, 0.0, 0.0, 0.02, 5.0)  # at the front edge, a pencil beam
    return CollisionMonitor(FP, [s], GuardConfig(beam_samples=1))


def test_a_stop_holds_until_the_obstacle_is_the_hysteresis_beyond_the_stop_zone():
    """Noise around the stop zone's edge must not let the robot creep on: once stopped forward, the
    forward stop zone is 3 cm larger until forward travel is allowed again; backward is not affected."""
    cfg = GuardConfig(beam_samples=1)
    mon = _front_sonar_monitor()
    mon.reading(0, cfg.stop_margin - 0.01, 0.0)  # 1 cm inside the stop zone: stopped
    assert mon.limit(0.3, 0.0, 0.0).state == STOPPED
    for t, r in enumerate((cfg.stop_margin + 0.005, cfg.stop_margin + 0.02, cfg.stop_margin + 0.025)):
        mon.reading(0, r, 0.1 * t)  # the reading wavers out of the zone: still within the hysteresis
        d = mon.limit(0.3, 0.0, 0.1 * t)
        assert d.u1 == 0.0 and d.state == STOPPED, r
        assert mon.limit(-0.3, 0.0, 0.1 * t).u1 < 0.0  # backing away is another direction
    mon.reading(0, cfg.stop_margin + cfg.stop_hysteresis + 0.02, 1.0)  # it has gone: travel again
    assert mon.limit(0.3, 0.0, 1.0).u1 > 0.0
    mon.reading(0, cfg.stop_margin + 0.02, 1.1)  # and the bare zone applies until the next stop
    assert mon.limit(0.3, 0.0, 1.1).u1 > 0.0


def test_without_a_stop_first_the_bare_stop_zone_applies():
    cfg = GuardConfig(beam_samples=1)
    mon = _front_sonar_monitor()
    mon.reading(0, cfg.stop_margin + 0.02, 0.0)
    assert mon.limit(0.3, 0.0, 0.0).u1 > 0.0
    with pytest.raises(GuardConfigError, match="stop_hysteresis"):
        GuardConfig(stop_hysteresis=-0.01)
