"""The obstacle guard inside the driver loop: placed after the command and before the limits, cuts at
once (not ramped), stale = blocked, bumper latch until cleared, bad sensor data counted; and against the
fake Pioneer over a real pty: its sonar ring sees a box, the loop stops before it, a bumper press latches."""

from __future__ import annotations

import math
import time

import pytest

from robot_driver.arcos_base import ArcosBase
from robot_driver.base import BaseStatus, RangeReading
from robot_driver.collision import LATCHED, STOPPED, CollisionMonitor
from robot_driver.driver import DriverLoop
from robot_driver.models import load_base_config
from sim_hw import sonar as sn
from sim_hw.fake_pioneer import FakePioneer
from sim_hw.world import DiffDriveWorld, WorldConfig
from tests.test_driver_loop import LIM, Clock, MemBase

CFG = load_base_config("pioneer3dx")
SEN = CFG.sensors


class SensorBase(MemBase):
    """MemBase that reports range readings (by configured sensor index) and bumper bits."""

    def __init__(self):
        super().__init__()
        self.pending: list[RangeReading] = []
        self.front = self.rear = 0
        self.errors = 0

    def take_ranges(self):
        out, self.pending = self.pending, []
        return out

    @property
    def sensor_errors(self):
        return self.errors

    @property
    def status(self):
        return BaseStatus(stamp_ns=0, bumpers_front=self.front, bumpers_rear=self.rear)

    def ring(self, t, ahead=5.0):
        """Every sonar reads 5 m (no echo), the two front ones ``ahead`` m."""
        for idx, k in SEN.sonar_index.items():
            r = ahead if idx in (3, 4) else 5.0
            self.pending.append(RangeReading(k, r, t, 0))


def _loop():
    base, clk = SensorBase(), Clock()
    loop = DriverLoop(base, LIM, cmd_timeout=10.0, clock=clk, guard=CollisionMonitor.for_base(CFG))
    return base, clk, loop


def _run(loop, base, clk, seconds, u, ahead=5.0, dt=0.02):
    r = None
    for _ in range(int(seconds / dt)):
        clk.t += dt
        base.ring(clk.t, ahead)
        loop.command(*u, now=clk.t)
        r = loop.step(clk.t)
    return r


def test_no_sensor_reading_yet_means_no_motion():
    base, clk, loop = _loop()
    loop.command(0.3, 0.0, now=clk.t)
    r = loop.step(clk.t)
    assert r.u1 == 0.0 and r.guard.state == STOPPED and "stale" in r.guard.reason


def test_free_ring_lets_the_limiter_ramp_as_before():
    base, clk, loop = _loop()
    r = _run(loop, base, clk, 0.5, (0.5, 0.0))
    assert r.u1 == pytest.approx(min(0.5, 0.3 * 0.5), abs=0.01)  # max_acc_v ramp, untouched


def test_a_reversal_with_the_guard_free_ramps_through_zero_as_without_the_guard():
    """A free guard changes nothing: a command that reverses goes through zero at the deceleration
    limit, not cut to zero at once (the guard's own cuts are for what it removes)."""
    guarded = _loop()
    plain_base, plain_clk = SensorBase(), Clock()
    plain = DriverLoop(plain_base, LIM, cmd_timeout=10.0, clock=plain_clk)
    outs = {"guarded": [], "plain": []}
    for name, (base, clk, loop) in (("guarded", guarded), ("plain", (plain_base, plain_clk, plain))):
        for u in [(0.3, 0.4)] * 50 + [(-0.3, -0.4)] * 20:
            clk.t += 0.02
            base.ring(clk.t)
            loop.command(*u, now=clk.t)
            outs[name].append(loop.step(clk.t).u1)
    assert outs["guarded"] == outs["plain"]
    after = outs["plain"][50:]
    assert after[0] > 0 and all(b < a for a, b in zip(after, after[1:], strict=False))  # a ramp


def test_obstacle_entering_the_stop_zone_cuts_to_zero_at_once_not_ramped():
    base, clk, loop = _loop()
    r = _run(loop, base, clk, 3.0, (0.5, 0.0))
    assert r.u1 == pytest.approx(0.5)
    clk.t += 0.02
    base.ring(clk.t, ahead=0.08)  # 8 cm from the front sonars (at x 0.166 m): inside the stop zone
    loop.command(0.5, 0.0, now=clk.t)
    r = loop.step(clk.t)
    assert r.u1 == 0.0 and r.sent and base.sent[-1] == (0.0, 0.0) and r.guard.state == STOPPED


def test_approach_slows_before_the_stop_zone():
    base, clk, loop = _loop()
    r = _run(loop, base, clk, 3.0, (0.75, 0.0), ahead=0.8)
    gap = 0.8 + 0.166 - 0.21 - SEN.guard.stop_margin
    v = r.u1
    assert 0 < v < 0.75 and v * SEN.guard.approach_time + v * v / (2 * SEN.guard.deceleration) <= gap + 0.02


def test_bumper_latches_until_cleared_and_clear_needs_a_new_command():
    base, clk, loop = _loop()
    _run(loop, base, clk, 1.0, (0.3, 0.0))
    base.front = 0x04
    r = _run(loop, base, clk, 0.1, (0.3, 0.0))
    assert r.u1 == 0.0 and r.guard.state == LATCHED and "bumper front 0x04" in r.guard.reason
    base.front = 0
    r = _run(loop, base, clk, 1.0, (0.3, 0.0))
    assert r.u1 == 0.0 and r.guard.state == LATCHED  # released is not cleared
    assert loop.clear_guard() and not loop.clear_guard()
    r = loop.step(clk.t)
    assert r.u1 == 0.0  # the old command was dropped with the latch
    r = _run(loop, base, clk, 0.5, (0.3, 0.0))
    assert r.u1 > 0.0


def test_sensor_errors_reach_the_guard_counter():
    base, clk, loop = _loop()
    base.errors = 3
    _run(loop, base, clk, 0.1, (0.0, 0.0))
    assert loop.guard.status.invalid == 3


def test_estop_still_wins_over_a_free_guard():
    base, clk, loop = _loop()
    _run(loop, base, clk, 1.0, (0.3, 0.0))
    loop.estop()
    assert _run(loop, base, clk, 0.2, (0.3, 0.0)).u1 == 0.0


@pytest.mark.slow
def test_fake_pioneer_ring_sees_a_box_and_the_loop_stops_before_it():
    """ArcosBase + DriverLoop + guard against the fake Pioneer on a pty, a box 1.2 m ahead: driven at
    full speed the robot stops with its front edge at least the stop margin from the box, never touching."""
    world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
    box = (1.2, 1.6, -0.5, 0.5)
    obs = sn.Obstacles(room=(-4, 4, -4, 4), boxes=[box])
    with FakePioneer(world, "p3dx", pty=True, log=lambda m: None, obstacles=obs) as fp:
        base = ArcosBase(fp.pty_path, CFG)
        base.connect(timeout=10)
        loop = DriverLoop(base, CFG.limits, guard=CollisionMonitor.for_base(CFG))
        end = time.monotonic() + 12.0
        states = set()
        while time.monotonic() < end:
            loop.command(0.75, 0.0)
            r = loop.step()
            if r.guard is not None:
                states.add(r.guard.state)
            if r.guard is not None and r.guard.state == STOPPED and abs(world.true_velocity[0]) < 1e-3 \
                    and world.true_pose.x > 0.3:
                break
            time.sleep(0.02)
        front = world.true_pose.x + 0.21
        loop.shutdown()
        assert fp.contacts == 0
        assert base.sonar_readings > 20 and base.sensor_errors == 0
        assert "slowing" in states and "stopped" in states
        assert box[0] - front >= SEN.guard.stop_margin - 0.02, (front, box)
        assert box[0] - front < 0.6  # it did drive up to the box


@pytest.mark.slow
def test_fake_pioneer_contact_presses_bumpers_and_latches_the_guard():
    world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0, start_pose=(0.0, 0.0, 0.0)))
    obs = sn.Obstacles(boxes=[(0.212, 0.6, -0.5, 0.5)])  # already touching the front edge
    with FakePioneer(world, "p3dx", pty=True, log=lambda m: None, obstacles=obs) as fp:
        base = ArcosBase(fp.pty_path, CFG)
        base.connect(timeout=10)
        loop = DriverLoop(base, CFG.limits, guard=CollisionMonitor.for_base(CFG))
        deadline = time.monotonic() + 5.0
        r = loop.step()
        while time.monotonic() < deadline and (r.guard is None or r.guard.state != LATCHED):
            loop.command(-0.2, 0.0)
            r = loop.step()
            time.sleep(0.02)
        loop.shutdown()
        assert r.guard.state == LATCHED and base.status.bumpers_front and fp.contacts == 1
        assert math.isclose(world.true_pose.x, 0.0, abs_tol=0.01)  # latched: it did not back away


def _zero_after_box_appears(base, loop, world, obs, front, period, timeout=15.0, near=0.2):
    """Drive at 0.1 m/s; once moving, put a box 3 cm ahead of the front edge (inside the stop zone). The
    first loop step that takes a reading of the box (any sensor, closer than ``near`` m): (its result, the
    wire latency s from that reading's receive time to the step's end, the readings it took). The caller
    asserts that this very step put the zero on the wire."""
    end = time.monotonic() + timeout
    placed = False
    while time.monotonic() < end:
        loop.command(0.1, 0.0)
        r = loop.step()
        now = time.monotonic()
        close = [x for x in r.ranges if x.range < near]
        if not placed and world.true_velocity[0] > 0.05:
            x = world.true_pose.x + front + 0.03
            obs.boxes.append((x, x + 0.3, -0.4, 0.4))
            placed = True
        elif placed and close:
            return r, now - min(x.mono for x in close), r.ranges
        time.sleep(period)
    raise AssertionError("no reading ever showed the box")


def _assert_zero_in_that_step(r):
    """After the step that took the first reading of the box the wire holds zero (written in that step, or
    already: on a machine so busy that a sensor of that side went quiet for a second, the stale side had
    stopped it a step before), and the guard said why: the stop zone (or that side stale)."""
    assert (r.u1, r.u2) == (0.0, 0.0), (r.u1, r.u2, r.guard)
    assert r.guard is not None and r.guard.state == STOPPED, r.guard
    assert "stop zone" in r.guard.reason or "stale" in r.guard.reason, r.guard.reason


@pytest.mark.slow
def test_a_reading_in_the_stop_zone_puts_zero_on_the_wire_in_the_same_loop_step():
    """Real time over a real pty (timing is the point): a box appears inside the stop zone; the loop step
    that takes the SIP with that reading writes the zero (VEL 0) in the same step, not a cycle later.
    The latency from the reading's receive time to the write is printed (docs/benchmarks.md has its
    distribution); asserted only against a bound no loaded machine reaches (0.5 s)."""
    world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
    obs = sn.Obstacles(room=(-4, 4, -4, 4))
    with FakePioneer(world, "p3dx", pty=True, log=lambda m: None, obstacles=obs) as fp:
        base = ArcosBase(fp.pty_path, CFG)
        base.connect(timeout=10)
        loop = DriverLoop(base, CFG.limits, guard=CollisionMonitor.for_base(CFG))
        try:
            r, latency, ranges = _zero_after_box_appears(base, loop, world, obs, SEN.footprint.front, 0.02)
        finally:
            loop.shutdown()
    _assert_zero_in_that_step(r)  # the zero went out in that very step
    assert any(SEN.specs[x.sensor].name.startswith("sonar") for x in ranges if x.range < 0.2)
    print(f"reading -> zero on the wire: {latency * 1000:.1f} ms")
    assert latency < 0.5
