"""The simulated differential-drive robot: kinematics, limits, latency, slip, odometry, config."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_hw.world import DiffDriveWorld, WorldConfig, wrap_angle

IDEAL = dict(slip_std=0.0, encoder_noise_std=0.0, max_acc_v=1.0, max_dec_v=1.0, max_acc_w=4.0,
             max_dec_w=4.0)


def run(world: DiffDriveWorld, seconds: float, dt: float = 0.01) -> None:
    for _ in range(round(seconds / dt)):
        world.step(dt)


def test_straight_line_reaches_speed_under_the_acceleration_limit():
    w = DiffDriveWorld(WorldConfig(**IDEAL))
    w.command(0.5, 0.0)
    w.step(0.2)
    assert w.motor_velocity[0] == pytest.approx(0.2, abs=1e-9)  # 1 m/s² × 0.2 s
    run(w, 1.8)
    assert w.true_velocity[0] == pytest.approx(0.5)
    # 0.5 s ramp covers 0.125 m, then 1.5 s at 0.5 m/s.
    x, y, th = w.true_pose
    assert x == pytest.approx(0.125 + 0.75, abs=1e-4)
    assert y == pytest.approx(0.0, abs=1e-12) and th == pytest.approx(0.0, abs=1e-12)


def test_positive_yaw_rate_turns_counter_clockwise_and_pins_the_world_frame():
    w = DiffDriveWorld(WorldConfig(**IDEAL, start_pose=(1.0, 2.0, math.pi / 2)))
    w.command(0.0, 1.0)
    run(w, 1.0)
    x, y, th = w.true_pose
    assert (x, y) == pytest.approx((1.0, 2.0), abs=1e-9)
    # ramp 0.25 s to 1 rad/s (0.125 rad) + 0.75 rad
    assert th == pytest.approx(math.pi / 2 + 0.875, abs=1e-4)
    # forward motion at theta = pi/2 + ... goes along +y first: check the heading sign with a drive
    w2 = DiffDriveWorld(WorldConfig(**IDEAL, start_pose=(0.0, 0.0, math.pi / 2)))
    w2.command(0.3, 0.0)
    run(w2, 1.0)
    assert w2.true_pose.y > 0.2 and abs(w2.true_pose.x) < 1e-9


def test_odometry_starts_at_zero_in_the_base_frame_and_matches_truth_without_noise():
    start = (0.7, -0.4, 2.0)
    w = DiffDriveWorld(WorldConfig(**IDEAL, start_pose=start))
    assert w.odometry() == (0.0, 0.0, 0.0)
    w.command(0.3, 0.4)
    run(w, 3.0)
    x, y, th = w.true_pose
    c, s = math.cos(start[2]), math.sin(start[2])
    dx, dy = x - start[0], y - start[1]
    expect = (c * dx + s * dy, -s * dx + c * dy, wrap_angle(th - start[2]))
    ox, oy, oth = w.odometry()
    # only the encoder quantisation (1 tick = 0.485 mm) separates them
    assert (ox, oy) == pytest.approx(expect[:2], abs=3e-3)
    assert oth == pytest.approx(expect[2], abs=5e-3)


def test_slip_and_noise_make_odometry_differ_from_truth():
    w = DiffDriveWorld(WorldConfig(slip_left=0.05, slip_std=0.02, encoder_noise_std=0.01, seed=3,
                                   odom_wheel_base_scale=1.03))
    w.command(0.4, 0.3)
    run(w, 5.0)
    x, y, th = w.true_pose
    ox, oy, oth = w.odometry()
    assert math.hypot(x - ox, y - oy) > 0.02 or abs(wrap_angle(th - oth)) > 0.02


def test_same_seed_same_run_other_seed_other_run():
    def trace(seed: int) -> tuple:
        w = DiffDriveWorld(WorldConfig(seed=seed, slip_std=0.05, encoder_noise_std=0.02))
        w.command(0.5, 0.5)
        run(w, 2.0)
        return (*w.true_pose, *w.odometry(), *w.encoder_ticks)

    assert trace(7) == trace(7)
    assert trace(7) != trace(8)


def test_latency_delays_the_command():
    w = DiffDriveWorld(WorldConfig(**IDEAL, latency=0.3))
    w.command(0.5, 0.0)
    run(w, 0.29)
    assert w.motor_velocity == (0.0, 0.0) and w.true_pose.x == 0.0
    run(w, 0.2)
    assert w.motor_velocity[0] > 0.1


def test_emergency_stop_uses_its_own_deceleration_and_ignores_latency():
    w = DiffDriveWorld(WorldConfig(**IDEAL, latency=0.5, estop_dec_v=5.0))
    w.command(1.0, 0.0)
    run(w, 2.0)
    assert w.motor_velocity[0] == pytest.approx(1.0)
    w.emergency_stop()
    run(w, 0.21)
    assert w.motor_velocity == (0.0, 0.0)


def test_wheel_targets_and_encoder_ticks():
    cfg = WorldConfig(**IDEAL)
    w = DiffDriveWorld(cfg)
    w.set_wheel_targets(-0.2, 0.2)  # spin in place CCW
    assert w.target_velocity == pytest.approx((0.0, 0.4 / cfg.wheel_base))
    run(w, 2.0)
    left, right = w.encoder_ticks
    assert left < 0 < right and abs(left + right) <= 2
    assert w.true_pose.theta > 0.5


def test_limits_clamp_the_command_keeping_curvature():
    cfg = WorldConfig(**IDEAL, max_v=1.0, max_wheel_speed=1.0)
    w = DiffDriveWorld(cfg)
    w.command(5.0, 0.0)
    assert w.target_velocity == (1.0, 0.0)
    w.command(1.0, 2.0)
    v, om = w.target_velocity
    assert om / v == pytest.approx(2.0) and max(abs(v - om * cfg.wheel_base / 2),
                                                 abs(v + om * cfg.wheel_base / 2)) == pytest.approx(1.0)


def test_stalled_wheel_does_not_turn():
    w = DiffDriveWorld(WorldConfig(**IDEAL))
    w.set_stall(True, False)
    w.command(0.3, 0.0)
    run(w, 1.0)
    assert w.encoder_ticks[0] == 0 and w.encoder_ticks[1] > 0
    assert w.true_pose.theta > 0.1  # pivots round the stalled left wheel
    assert w.stalled == (True, False)


def test_config_from_dict_and_yaml(tmp_path):
    cfg = WorldConfig.from_dict({"wheel_base": 0.4, "seed": 5, "start_pose": [1, 2, 0.5]})
    assert cfg.wheel_base == 0.4 and cfg.start_pose == (1.0, 2.0, 0.5)
    with pytest.raises(ValueError, match="wheel_bsae"):
        WorldConfig.from_dict({"wheel_bsae": 0.4})
    with pytest.raises(ValueError, match="max_acc_v must be > 0"):
        WorldConfig.from_dict({"max_acc_v": 0})
    with pytest.raises(ValueError, match="start_pose"):
        WorldConfig.from_dict({"start_pose": [1, 2]})
    p = tmp_path / "s.yaml"
    p.write_text("world:\n  latency: 0.05\n  seed: 9\n")
    assert WorldConfig.from_yaml(p, section="world").latency == 0.05
    p.write_text("world: [1, 2\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        WorldConfig.from_yaml(p)
    assert WorldConfig.from_dict(cfg.to_dict()) == cfg


def test_bad_commands_are_refused():
    w = DiffDriveWorld()
    with pytest.raises(ValueError, match="finite"):
        w.command(float("nan"), 0.0)
    with pytest.raises(ValueError, match="dt"):
        w.step(-1.0)


@settings(max_examples=60)
@given(st.lists(st.tuples(st.floats(-1.5, 1.5), st.floats(-4, 4), st.floats(0.001, 0.3)), min_size=1,
                max_size=12))
def test_speed_changes_never_exceed_the_limits(cmds):
    cfg = WorldConfig(slip_std=0.0, encoder_noise_std=0.0, max_acc_v=0.5, max_dec_v=0.8, max_acc_w=2.0,
                      max_dec_w=3.0)
    w = DiffDriveWorld(cfg)
    h = cfg.max_substep
    prev = w.motor_velocity
    for v, om, dur in cmds:
        w.command(v, om)
        for _ in range(max(1, round(dur / h))):
            w.step(h)
            cur = w.motor_velocity
            assert abs(cur[0] - prev[0]) <= max(cfg.max_acc_v, cfg.max_dec_v) * h + 1e-9
            assert abs(cur[1] - prev[1]) <= max(cfg.max_acc_w, cfg.max_dec_w) * h + 1e-9
            prev = cur


def test_wrap_angle_range():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
