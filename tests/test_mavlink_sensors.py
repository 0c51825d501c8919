"""MAVLink range sensors for the obstacle guard: DISTANCE_SENSOR and OBSTACLE_DISTANCE decoded (pure
functions, cm on the wire, m out), their bad values counted and never read as free; and end to end, the
real driver against sim_hw's fake rover (its own MAVLink code) with a box ahead: the readings arrive
from the autopilot and from the proximity bridge's component, forged bad packets are counted and
ignored, and the guard built from ``config/bases/ardurover.yaml`` stops the rover before the box."""

from __future__ import annotations

import math
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from test_badinput_arcos import Relay
from waits import until

from robot_driver.collision import STOPPED, CollisionMonitor
from robot_driver.driver import DriverLoop
from robot_driver.mavlink import (
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_GLOBAL,
    MavlinkBase,
    decode_distance_sensor,
    decode_obstacle_distance,
    sector_specs,
)
from robot_driver.models import load_base_config
from sim_hw import sonar as sn
from sim_hw.fake_rover import FakeRover, RoverSensors
from sim_hw.world import DiffDriveWorld, WorldConfig

CFG = load_base_config("ardurover")
SEN = CFG.sensors
RF = SEN.rangefinder_index[0]  # spec index of rangefinder 0
SECTORS = dict((round(c) % 360, k) for k, c in sector_specs(SEN))  # centre deg clockwise -> spec index
UNKNOWN = 0xFFFF


def scan(value=UNKNOWN, **at):
    """72 distances (cm), ``value`` everywhere but at the elements given as ``e<j>=cm``."""
    d = [value] * 72
    for k, v in at.items():
        d[int(k[1:])] = v
    return d


# ------------------------------------------------------------------------------ DISTANCE_SENSOR


def test_the_guard_s_config_has_the_rangefinder_and_19_forward_sectors_and_is_on():
    assert SEN.enabled and CollisionMonitor.for_base(CFG) is not None
    assert sorted(SECTORS) == sorted([a for a in range(0, 50, 5)] + [a for a in range(315, 360, 5)])


def test_distance_sensor_cm_to_m_less_two_standard_deviations():
    d = decode_distance_sensor(SEN, 0, 0, 5, 800, 123, covariance=255)
    assert d.readings == ((RF, pytest.approx(1.23)),) and d.errors == 0
    d = decode_distance_sensor(SEN, 0, 0, 5, 800, 123, covariance=4)  # sigma 2 cm
    assert d.readings == ((RF, pytest.approx(1.19)),)
    d = decode_distance_sensor(SEN, 0, 0, 5, 800, 3, covariance=36)  # never below 0
    assert d.readings == ((RF, 0.0),)


def test_distance_sensor_beyond_max_is_no_echo_but_never_farther_than_the_sensor_sees():
    assert decode_distance_sensor(SEN, 0, 0, 5, 800, 801).readings == ((RF, 8.0),)  # the file's max_range
    # a sensor that sees 3 m: nothing within 3 m is all it says, so the guard gets an obstacle at 3 m
    assert decode_distance_sensor(SEN, 0, 0, 5, 300, 301).readings == ((RF, 3.0),)
    assert decode_distance_sensor(SEN, 0, 0, 5, 2000, 1500).readings == ((RF, 8.0),)  # beyond the file's max


def test_distance_sensor_below_min_or_zero_is_an_obstacle_not_nothing():
    (k, r), = decode_distance_sensor(SEN, 0, 0, 20, 800, 0).readings
    assert k == RF and r == 0.0  # the guard counts it at its min_range: an obstacle touching the sensor
    (k, r), = decode_distance_sensor(SEN, 0, 0, 20, 800, 10).readings
    assert r == pytest.approx(0.10)


@pytest.mark.parametrize("args, why", [
    ((0, 4, 5, 800, 100), "orientation 180"),  # a rear-facing sensor under the forward one's id
    ((0, 25, 5, 800, 100), "not a horizontal"),  # pointing down
    ((0, 0, 5, 0, 100), "max_distance 0"),
    ((0, 0, 800, 800, 100), "expected 0 <= min < max"),
    ((0, 0, 5, 800, 0xFFFF), "current_distance 65535"),
])
def test_bad_distance_sensor_packets_are_counted_and_give_no_reading(args, why):
    d = decode_distance_sensor(SEN, *args)
    assert d.readings == () and d.errors == 1 and why in d.reason


def test_invalid_signal_is_counted_and_another_sensor_id_is_unused_not_an_error():
    d = decode_distance_sensor(SEN, 0, 0, 5, 800, 100, signal_quality=1)
    assert d.readings == () and d.errors == 1
    d = decode_distance_sensor(SEN, 7, 25, 5, 800, 100)  # the vehicle's downward rangefinder
    assert d.readings == () and d.errors == 0 and d.unused == 1


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 255), st.integers(0, 40), st.integers(-5, 0xFFFF), st.integers(-5, 0xFFFF),
       st.integers(-5, 0xFFFF), st.integers(0, 255), st.integers(0, 255))
def test_distance_sensor_never_raises_never_reads_farther_than_the_truth(sid, ori, lo, hi, cur, cov, q):
    d = decode_distance_sensor(SEN, sid, ori, lo, hi, cur, cov, q)
    assert len(d.readings) + d.errors + d.unused == 1
    for k, r in d.readings:
        assert k == RF and 0.0 <= r <= SEN.specs[RF].max_range
        if cur <= hi:
            assert r <= cur / 100.0 + 1e-12  # conservative: never farther than the sensor said
        else:
            assert r <= hi / 100.0 + 1e-12  # "nothing seen" reaches no farther than the sensor sees


# ------------------------------------------------------------------------------ OBSTACLE_DISTANCE


def test_body_frame_5_degree_elements_map_to_the_sectors_in_metres():
    d = decode_obstacle_distance(SEN, scan(300, e0=123, e3=40), 10, 800, 5, 0.0, 0.0, MAV_FRAME_BODY_FRD)
    got = dict(d.readings)
    assert len(got) == 19 and d.errors == 0
    assert got[SECTORS[0]] == pytest.approx(1.23) and got[SECTORS[15]] == pytest.approx(0.40)
    assert got[SECTORS[345]] == pytest.approx(3.0)  # element 69, 15 deg to the left


def test_no_obstacle_is_max_range_unknown_is_not_read_touching_is_zero():
    d = decode_obstacle_distance(SEN, scan(801, e1=UNKNOWN, e2=0), 10, 800, 5, 0.0, 0.0, MAV_FRAME_BODY_FRD)
    got = dict(d.readings)
    assert got[SECTORS[0]] == 8.0  # max_distance + 1: no obstacle within the sensor's 8 m
    assert SECTORS[5] not in got and d.unused == 1  # unknown: not read, so it goes stale (blocked)
    assert got[SECTORS[10]] == 0.0  # 0 is valid: an obstacle touching the sensor
    d = decode_obstacle_distance(SEN, scan(301), 10, 300, 5, 0.0, 0.0, MAV_FRAME_BODY_FRD)
    assert set(dict(d.readings).values()) == {3.0}  # "nothing" from a 3 m sensor: no farther than 3 m


def test_out_of_range_elements_are_counted_and_their_sector_is_not_read():
    d = decode_obstacle_distance(SEN, scan(300, e0=900, e71=5000), 10, 800, 5, 0.0, 0.0, MAV_FRAME_BODY_FRD)
    got = dict(d.readings)
    assert d.errors == 2 and SECTORS[0] not in got and SECTORS[355] not in got and len(got) == 17


def test_a_finer_offset_scan_is_resampled_nearest_wins():
    # 2.5 deg elements from 45 deg left (offset -45) clockwise: 37 of them cover -45..+45
    d = [UNKNOWN] * 72
    for j in range(37):
        d[j] = 500
    d[18] = 150  # element 18 at -45 + 45 = 0 deg: straight ahead (overlaps sector 0 only)
    d[19] = 120  # 2.5 deg right: overlaps sector 0 and sector 5
    r = decode_obstacle_distance(SEN, d, 10, 800, 0, 2.5, -45.0, MAV_FRAME_BODY_FRD)
    got = dict(r.readings)
    # the sector 45 deg right (42.5..47.5) overlaps element 37 at 47.5, which is unknown: not read
    assert len(got) == 18 and SECTORS[45] not in got and r.errors == 0
    assert got[SECTORS[0]] == pytest.approx(1.20) and got[SECTORS[5]] == pytest.approx(1.20)
    assert got[SECTORS[10]] == pytest.approx(5.0) and got[SECTORS[355]] == pytest.approx(5.0)  # 352.5..357.5


def test_a_north_aligned_scan_is_turned_by_the_vehicle_s_heading():
    # the vehicle faces east (yaw +90 deg clockwise from north); an obstacle at east is straight ahead
    d = decode_obstacle_distance(SEN, scan(801, e18=200), 10, 800, 5, 0.0, 0.0, MAV_FRAME_GLOBAL,
                                 yaw=math.pi / 2)
    got = dict(d.readings)
    assert got[SECTORS[0]] == pytest.approx(2.0) and got[SECTORS[5]] == 8.0
    d = decode_obstacle_distance(SEN, scan(801), 10, 800, 5, 0.0, 0.0, MAV_FRAME_GLOBAL, yaw=None)
    assert d.readings == () and d.errors == 1 and "heading is not known" in d.reason


@pytest.mark.parametrize("kw, why", [
    ({"min_cm": 10, "max_cm": 0}, "max_distance 0"),
    ({"min_cm": 800, "max_cm": 800}, "expected 0 <= min < max"),
    ({"increment": 0, "increment_f": 0.0}, "increment"),
    ({"increment": 0, "increment_f": math.nan}, "increment"),
    ({"increment": 0, "increment_f": 6.0}, "increment"),  # 72 elements of 6 deg: more than a turn
    ({"angle_offset": math.inf}, "angle_offset"),
    ({"frame": 8}, "frame 8"),
])
def test_malformed_obstacle_distance_packets_are_refused_whole(kw, why):
    args = {"min_cm": 10, "max_cm": 800, "increment": 5, "increment_f": 0.0, "angle_offset": 0.0,
            "frame": MAV_FRAME_BODY_FRD} | kw
    d = decode_obstacle_distance(SEN, scan(100), args["min_cm"], args["max_cm"], args["increment"],
                                 args["increment_f"], args["angle_offset"], args["frame"])
    assert d.readings == () and d.errors == 1 and why in d.reason


DIST = st.lists(st.one_of(st.integers(0, 900), st.just(801), st.just(UNKNOWN)), min_size=72, max_size=72)


@settings(max_examples=200, deadline=None)
@given(DIST, st.sampled_from([1.0, 2.5, 5.0]), st.floats(-180, 180), st.integers(0, 72), st.integers(0, 300))
def test_obstacle_distance_is_conservative(dist, inc, offset, j, nearer):
    """Never raises, reads nothing beyond max_range, and bringing any element nearer never makes any
    sector read farther (nor appear where it was not read)."""
    a = decode_obstacle_distance(SEN, dist, 10, 800, 0, inc, offset, MAV_FRAME_BODY_FRD)
    assert all(0.0 <= r <= 8.0 for _, r in a.readings)
    j %= 72
    if dist[j] in (UNKNOWN, 801) or dist[j] > 801:
        return
    closer = list(dist)
    closer[j] = max(0, dist[j] - nearer)
    b = decode_obstacle_distance(SEN, closer, 10, 800, 0, inc, offset, MAV_FRAME_BODY_FRD)
    ra, rb = dict(a.readings), dict(b.readings)
    assert set(rb) == set(ra)
    assert all(rb[k] <= ra[k] + 1e-12 for k in ra)


def test_a_base_without_sectors_uses_nothing_of_a_scan():
    cfg = load_base_config("pioneer3dx")
    d = decode_obstacle_distance(cfg.sensors, scan(100), 10, 800, 5, 0.0, 0.0, MAV_FRAME_BODY_FRD)
    assert d.readings == () and d.errors == 0 and d.unused == 72


# ------------------------------------------------------------------------------ end to end


@pytest.mark.slow
def test_the_driver_reads_the_fake_rover_s_rangefinder_and_scan_and_counts_forged_bad_packets():
    """Over a real pseudo-terminal (relay) to the fake rover with a box 1.5 m ahead of its front edge: the
    driver asks for DISTANCE_SENSOR, gets it from the autopilot and OBSTACLE_DISTANCE from the proximity
    bridge's component (196), both where the box is; forged packets with a wrong orientation, a bad
    range or a bad increment (of the vehicle's system, good CRC) are counted and ignored."""
    world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
    obs = sn.Obstacles(room=(-6, 6, -6, 6), boxes=[(1.75, 2.2, -0.6, 0.6)])
    fake = FakeRover(world, tcp_port=0, ready_delay=0.0, obstacles=obs, log=lambda m: None).start()
    relay = Relay(fake.tcp_port)
    base = MavlinkBase.from_config(CFG.path, port=relay.path)
    base.arm_retry_period, base.ack_timeout = 0.1, 0.5
    try:
        base.connect(timeout=8.0)
        assert base.sensor_requests == {"DISTANCE_SENSOR": "SET_MESSAGE_INTERVAL 20 Hz: ACCEPTED"}
        got: dict[int, float] = {}

        def take():
            base.poll(0.02)
            got.update((r.sensor, r.range) for r in base.take_ranges())

        assert until(lambda: RF in got and SECTORS[0] in got and len(got) == 20, poll=take)
        assert got[RF] == pytest.approx(1.5, abs=0.06)  # front edge to box (cm, less 2 sigma)
        assert got[SECTORS[0]] == pytest.approx(1.75, abs=0.05)  # the lidar sits at the centre
        assert got[SECTORS[45]] > 2.0  # 45 deg to the right: the room's wall beyond the box
        assert base.sensor_errors == 0 and base._others == set()  # the bridge is not "another system"
        m, bridge = mavlink2.MAVLink(None, 1, 1), mavlink2.MAVLink(None, 1, 196)
        bad = [m.distance_sensor_encode(0, 5, 800, 30, 0, 0, 4, 0).pack(m),  # rear-facing under id 0
               m.distance_sensor_encode(0, 5, 800, 0xFFFF, 0, 0, 0, 0).pack(m),
               bridge.obstacle_distance_encode(0, 0, scan(900), 0, 10, 800, 0.0, 0.0, 12).pack(bridge),
               bridge.obstacle_distance_encode(0, 0, scan(950, e10=50), 5, 10, 800, 0.0, 0.0,
                                               12).pack(bridge)]
        before = base.sensor_errors
        for frame in bad:
            relay.inject(frame)
        assert until(lambda: base.sensor_errors >= before + 3 + 71, poll=take)  # 71 elements of the last
        assert "rangefinder 0: orientation 180 deg clockwise" in " ".join(base.sensor_refusals)
        assert base.status.ready  # nothing else changed
    finally:
        base.close()
        relay.close()
        fake.stop()


@pytest.mark.slow
def test_the_guard_from_the_rover_s_file_stops_it_before_a_box_and_it_never_touches():
    """MavlinkBase.from_config(ardurover) + DriverLoop + the guard, against the fake rover on UDP with a
    box 1.5 m ahead; asked 1 m/s (its max) whatever is ahead: it slows and stops with its front edge at
    least the stop margin from the box, no contact."""
    world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
    box = (1.75, 2.2, -0.6, 0.6)
    obs = sn.Obstacles(room=(-6, 6, -6, 6), boxes=[box])
    with FakeRover(world, udp_port=0, ready_delay=0.0, obstacles=obs, log=lambda m: None) as fake:
        base = MavlinkBase.from_config(CFG.path, port=f"udpout:127.0.0.1:{fake.udp_port}")
        base.arm_retry_period = 0.1
        base.connect(timeout=8.0)
        loop = DriverLoop(base, CFG.limits, guard=CollisionMonitor.for_base(CFG))
        states: set[str] = set()
        end = time.monotonic() + 15.0
        try:
            while time.monotonic() < end:
                loop.command(1.0, 0.0)
                r = loop.step()
                if r.guard is not None:
                    states.add(r.guard.state)
                    still = abs(world.true_velocity[0]) < 1e-3
                    if r.guard.state == STOPPED and still and world.true_pose.x > 0.3:
                        break
                time.sleep(0.02)
        finally:
            loop.shutdown()
        front = world.true_pose.x + 0.25
        assert fake.contacts == 0 and base.sensor_errors == 0
        assert {"slowing", "stopped"} <= states
        assert box[0] - front >= SEN.guard.stop_margin - 0.02, (front, box)
        assert box[0] - front < 0.6  # it did drive up to the box


def test_the_fake_rover_s_sensor_settings_are_checked():
    with pytest.raises(ValueError, match="at most 72 elements"):
        RoverSensors(scan_fov_deg=360.0, scan_increment_deg=2.5)
    with pytest.raises(ValueError, match="rangefinder_range"):
        RoverSensors(rangefinder_range=(5.0, 1.0))


@pytest.mark.slow
def test_a_rangefinder_reading_in_the_stop_zone_puts_zero_on_the_wire_in_the_same_loop_step():
    """The same on the rover, real time over real UDP: the step that takes the DISTANCE_SENSOR (or scan)
    showing a box 3 cm ahead sends the zero setpoint in that step."""
    from test_driver_guard import _assert_zero_in_that_step, _zero_after_box_appears

    world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
    obs = sn.Obstacles(room=(-6, 6, -6, 6))
    with FakeRover(world, udp_port=0, ready_delay=0.0, obstacles=obs, log=lambda m: None) as fake:
        base = MavlinkBase.from_config(CFG.path, port=f"udpout:127.0.0.1:{fake.udp_port}")
        base.arm_retry_period = 0.1
        base.connect(timeout=8.0)
        loop = DriverLoop(base, CFG.limits, guard=CollisionMonitor.for_base(CFG))
        try:
            r, latency, ranges = _zero_after_box_appears(base, loop, world, obs, SEN.footprint.front, 0.02)
        finally:
            loop.shutdown()
    _assert_zero_in_that_step(r)
    assert any(x.sensor == RF or x.sensor in SECTORS.values() for x in ranges if x.range < 0.2)
    print(f"reading -> zero on the wire: {latency * 1000:.1f} ms")
    assert latency < 0.5
