"""The robust controller on a base with real actuation: command resolution, deceleration limits, latency.

The base model here is independent of the study's simulator: commands are rounded to the base's
resolution (ARCOS VEL / RVEL: integer mm/s and deg/s), reached under the acceleration limits, and applied
after a frame-to-command latency; the measurements come from the true pose with s SIGNED along the goal's
forward axis, as the vision pipeline gives it.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.config import ControllerConfigError, SpeedLimits, limits_from_base, load_controller_config
from controller.law import outputs_from_pose, wrap
from controller.servo import ServoController
from controller.types import Measurement, Phase
from robot_driver.models import ConfigError, load_base_config
from vision.epipolar import arc_lengths

T0 = 1_700_000_000_000_000_000
DEG = math.pi / 180.0
#: config/bases/pioneer3dx.yaml: 0.75 m/s, 100 deg/s, 0.3 m/s^2, 100 deg/s^2, 1 mm/s, 1 deg/s
P3DX = SpeedLimits(0.75, math.radians(100), 0.3, math.radians(100), 0.001, math.radians(1.0))


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rays(points: np.ndarray, pose: tuple[float, float, float], h: float = 0.5) -> np.ndarray:
    d = points - np.array([pose[0], pose[1], h])
    b = d @ _rz(pose[2])  # body frame: Rz(theta)^T d
    return b / np.linalg.norm(b, axis=1, keepdims=True)


class SignedExact:
    """Exact y1, y2, epipoles from the pose; s = mean of the arcs signed along the goal's forward axis."""

    def __init__(self, seed: int = 3):
        rng = np.random.default_rng(seed)
        az = rng.uniform(-math.pi, math.pi, 40)
        r = rng.uniform(3.6, 6.0, 40)
        self.pts = np.stack([r * np.cos(az), r * np.sin(az), rng.uniform(0.0, 3.0, 40)], axis=1)
        self.goal = _rays(self.pts, (0.0, 0.0, math.pi / 2))

    def measure(self, pose, stamp_ns: int) -> Measurement:
        x, y, th = pose
        d = math.hypot(x, y)
        y1, y2 = outputs_from_pose(x, y, th)
        if d > 1e-9:
            e_goal = (y / d, -x / d, 0.0)
            e_cur = tuple(float(v) for v in -(_rz(th).T @ np.array([x, y, 0.0])) / d)
        else:
            e_goal, e_cur = (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)
        R = _rz(math.pi / 2 - th)  # x2 = R x1 + t, goal -> current body frames
        s = float(np.mean(arc_lengths(self.goal, _rays(self.pts, pose), R, toward=(1.0, 0.0, 0.0))))
        return Measurement(stamp_ns=stamp_ns, y1=y1, y2=y2, e_goal=e_goal, e_current=e_cur, s=s,
                           s_px=150.0 * s, inliers=40, quality="good" if d > 0.05 else "short_baseline",
                           latency_s=0.1)


def run_on_base(start, limits: SpeedLimits = P3DX, t_max: float = 90.0, latency: float = 0.1,
                rate: float = 15.0, dt: float = 0.005, trace: dict | None = None):
    """Closed loop on the quantising, acceleration-limited base; returns (pose, done, t, max overshoot m).

    The overshoot is how far the robot went past the goal along the goal axis in step 2 (m). ``trace``
    (a dict) gets ``step2_heading``: the largest |heading error| (rad) while in step 2."""
    model = SignedExact()
    cfg = load_controller_config("robust", limits=limits)
    c = ServoController(cfg)
    pose = tuple(map(float, start))
    v = w = 0.0
    cmd_v = cmd_w = 0.0
    pending: list[tuple[float, float, float]] = []  # (apply time, v, w)
    period = 1.0 / rate
    next_frame = 0.0
    overshoot = 0.0
    y_side = None
    t = 0.0
    while t < t_max:
        if t >= next_frame - 1e-12:
            next_frame += period
            now = T0 + int(round(t * 1e9))
            cmd = c.update(model.measure(pose, now), now + int(latency * 1e9))
            q_v = round(cmd.u1 / limits.v_quantum) * limits.v_quantum if limits.v_quantum else cmd.u1
            q_w = round(cmd.u2 / limits.w_quantum) * limits.w_quantum if limits.w_quantum else cmd.u2
            pending.append((t + latency, q_v, q_w))
            if c.phase is Phase.STEP2 and y_side is None:
                y_side = math.copysign(1.0, pose[1])
            if c.phase is Phase.DONE:
                break
        while pending and pending[0][0] <= t:
            _, cmd_v, cmd_w = pending.pop(0)
        v += max(-limits.max_acc_v * dt, min(limits.max_acc_v * dt, cmd_v - v))
        w += max(-limits.max_acc_w * dt, min(limits.max_acc_w * dt, cmd_w - w))
        x, y, th = pose
        pose = (x + v * math.cos(th) * dt, y + v * math.sin(th) * dt, wrap(th + w * dt))
        if y_side is not None and c.phase is Phase.STEP2:
            overshoot = max(overshoot, -y_side * pose[1])
            if trace is not None:
                off = abs(wrap(pose[2] - math.pi / 2))
                trace["step2_heading"] = max(trace.get("step2_heading", 0.0), off)
        t += dt
    # the base comes to rest after "done"
    while abs(v) > 1e-9 or abs(w) > 1e-9:
        v -= math.copysign(min(abs(v), limits.max_acc_v * dt), v)
        w -= math.copysign(min(abs(w), limits.max_acc_w * dt), w)
        x, y, th = pose
        pose = (x + v * math.cos(th) * dt, y + v * math.sin(th) * dt, wrap(th + w * dt))
    return pose, c.phase is Phase.DONE, t, overshoot


# ----------------------------------------------------------------------------------- config
def test_base_configs_carry_the_command_resolution(tmp_path):
    lim = limits_from_base("pioneer3dx")
    assert lim.v_quantum == pytest.approx(0.001) and lim.w_quantum == pytest.approx(math.radians(1), rel=1e-4)
    assert limits_from_base("ardurover").w_quantum == 0.0
    b = load_base_config("pioneer3dx")
    assert (b.v_quantum, b.w_quantum) == pytest.approx((lim.v_quantum, lim.w_quantum))
    # older files without the fields load, with a continuous command
    old = tmp_path / "old.yaml"
    lim_old = {"max_v": 0.5, "max_w": 1.0, "max_acc_v": 0.3, "max_acc_w": 1.0}
    old.write_text(yaml.safe_dump({"limits": lim_old}))
    assert limits_from_base(old).v_quantum == 0.0 and limits_from_base(old).w_quantum == 0.0
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"limits": {"max_v": 0.5, "max_w": 1.0, "w_quantum": -0.1}}))
    with pytest.raises(ControllerConfigError, match=r"bad\.yaml: field 'limits\.w_quantum' must be >= 0"):
        limits_from_base(bad)
    doc = yaml.safe_load(b.path.read_text())
    doc["limits"]["v_quantum"] = -1.0
    p = tmp_path / "p3.yaml"
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match=r"p3\.yaml: limits\.v_quantum must be >= 0"):
        load_base_config(p)


def test_controller_node_passes_the_base_limits_with_the_resolution():
    from omniservo.nodes.controller_node import load_config

    cfg = load_config("robust", "pioneer3dx")
    assert cfg.limits == limits_from_base("pioneer3dx")
    assert cfg.limits.max_acc_v == pytest.approx(0.3)


# ------------------------------------------------------------------------------ pure behaviour
def _meas(y1, y2, s, stamp, quality="good"):
    return Measurement(stamp_ns=stamp, y1=y1, y2=y2, e_goal=(1.0, 0.0, 0.0), e_current=(-1.0, 0.0, 0.0),
                       s=s, s_px=150 * s, inliers=30, quality=quality, latency_s=0.05)


def _into_step2(c: ServoController, s: float = 0.2) -> int:
    now = T0
    for _ in range(100):
        now += 100_000_000
        c.update(_meas(0.0, 0.0, s, now), now)
        if c.phase is Phase.STEP2:
            return now
    raise AssertionError(c.phase)


@settings(max_examples=40)
@given(err_deg=st.floats(0.11, 3.0), sign=st.sampled_from([-1.0, 1.0]))
def test_final_alignment_never_asks_below_the_yaw_resolution(err_deg, sign):
    c = ServoController(load_controller_config("robust", limits=P3DX))
    now = _into_step2(c, s=0.01)
    phi = sign * err_deg * DEG
    cmd = None
    for _ in range(10):  # s below tolerance with a heading error: the final alignment
        now += 100_000_000
        cmd = c.update(_meas(phi, 0.0, 1e-4, now, "short_baseline"), now)
        if c.phase is Phase.ALIGN:
            break
    assert c.phase is Phase.ALIGN and cmd is not None
    now += 100_000_000
    cmd = c.update(_meas(phi, 0.0, 1e-4, now, "short_baseline"), now)
    assert cmd.u1 == 0.0 and cmd.u2 * -sign > 0.0
    assert round(math.degrees(abs(cmd.u2))) >= 1  # what ARCOS RVEL (integer deg/s) executes


def test_without_a_resolution_the_final_alignment_is_proportional():
    cfg = load_controller_config("robust", limits=replace(P3DX, w_quantum=0.0))
    c = ServoController(cfg)
    now = _into_step2(c, s=0.01)
    phi = 0.2 * DEG
    for _ in range(10):
        now += 100_000_000
        cmd = c.update(_meas(phi, 0.0, 1e-4, now, "short_baseline"), now)
    assert c.phase is Phase.ALIGN
    assert cmd.u2 == pytest.approx(-cfg.k_rot * phi)


@settings(max_examples=60)
@given(seq=st.lists(st.floats(-0.2, 0.2), min_size=3, max_size=25))
def test_step2_speed_is_within_what_the_base_can_stop_from(seq):
    cfg = load_controller_config("robust", limits=P3DX)
    c = ServoController(cfg)
    now = _into_step2(c, s=0.2)
    for s in seq:
        now += 100_000_000
        cmd = c.update(_meas(0.0, 0.0, s, now), now)
        if c.phase is not Phase.STEP2:
            break
        bound = math.sqrt(2.0 * cfg.stop_margin * P3DX.max_acc_v * abs(s) / cfg.s_per_metre)
        assert abs(cmd.u1) <= max(bound, 1.05 * P3DX.v_quantum) + 1e-12


def test_step2_follows_the_sign_of_s():
    # pipeline convention: s > 0 ahead of the goal along its forward axis; the robot faces that axis
    for s0 in (0.2, -0.2):  # ahead of the goal, and behind it (the half of the axis from y2)
        c = ServoController(load_controller_config("robust", limits=P3DX))
        now = T0
        y2 = 0.0 if s0 > 0 else math.pi
        for _ in range(100):
            now += 100_000_000
            c.update(_meas(y2, y2, s0, now), now)
            if c.phase is Phase.STEP2:
                break
        signs = []
        # passes the goal along the axis and stays past it
        for s in (s0, s0 / 2, s0 / 4, -s0 / 4, -s0 / 4, -s0 / 4, -s0 / 4):
            now += 100_000_000
            cmd = c.update(_meas(y2, y2, s, now), now)
            signs.append(math.copysign(1.0, cmd.u1) if cmd.u1 else 0.0)
        expected = -math.copysign(1.0, s0)  # u1 = -k_t s: ahead -> backward, behind -> forward
        assert signs[0] == signs[1] == signs[2] == expected
        # once the trimmed mean of s has changed sign (past the goal): back toward it, without a restart
        assert signs[-1] == -expected
        assert c.phase is Phase.STEP2 and c.refinements == 0


# ------------------------------------------------------------------------------ closed loop
@pytest.mark.parametrize(
    "start",
    [
        (math.sqrt(2.0), math.sqrt(2.0), math.pi / 2),  # the paper's Section VI start
        (0.6, -1.8, 0.3),  # behind the goal
        (-0.4, 0.5, -2.5),  # close
        (-3.0, 3.2, 0.0),  # far corner
        (1.5, 0.0, math.pi / 2),  # beside the goal
    ],
)
def test_defaults_reach_the_goal_on_a_quantising_decelerating_base(start):
    pose, done, t, overshoot = run_on_base(start)
    err = math.hypot(pose[0], pose[1])
    head = abs(wrap(pose[2] - math.pi / 2))
    assert done, f"not done after {t:.1f} s at {pose}"
    assert err <= 0.02 and head <= math.radians(1.0), (pose, t)
    assert overshoot <= 0.01, f"overshot the goal by {overshoot * 100:.1f} cm"


@pytest.mark.parametrize("latency", [0.05, 0.2])
def test_a_rotation_in_place_ends_on_its_heading_within_the_bases_deceleration(latency):
    """The align before step 2 turns up to about 90° at up to 1.5 rad/s; a proportional turn asks to
    slow down faster than the base's yaw deceleration allows, so the base was still turning when the
    align ended and ran some 30° past the goal's heading into step 2, which then drove diagonally (a
    real-time run ended 11 cm beside the goal). Bounded by what the base can stop from, the heading
    in step 2 stays within a few degrees, with the frame-to-command latency of a busy machine."""
    trace: dict = {}
    pose, done, _t, _ = run_on_base((0.3, 0.4, math.pi / 2 + 0.4), latency=latency, trace=trace)
    assert done and math.hypot(pose[0], pose[1]) < 0.02
    assert trace["step2_heading"] < math.radians(6.0), math.degrees(trace["step2_heading"])
