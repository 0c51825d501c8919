"""Messages: CDR round trips, the ROS 2 field meanings, and clear errors on bad bytes."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from mcap_ros2._dynamic import generate_dynamic

from omniservo import messages as M

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
stamps = st.integers(min_value=0, max_value=2**31 * 10**9 - 1)
seqs = st.integers(min_value=0, max_value=2**40)


@given(stamps, seqs, finite, finite)
def test_velocity_command_round_trip(stamp, seq, u1, u2):
    m = M.VelocityCommand(stamp=stamp, seq=seq, u1=u1, u2=u2)
    assert M.decode("VelocityCommand", M.encode(m), seq=seq) == m


@given(stamps, seqs, finite, finite, st.floats(min_value=-3.14, max_value=3.14), finite, finite)
def test_odometry_round_trip(stamp, seq, x, y, theta, v, w):
    back = M.decode(
        "Odometry", M.encode(M.Odometry(stamp=stamp, seq=seq, x=x, y=y, theta=theta, v=v, w=w)), seq
    )
    assert (back.stamp, back.seq, back.x, back.y, back.v, back.w) == (stamp, seq, x, y, v, w)
    assert back.theta == pytest.approx(theta, abs=1e-12)


@given(
    stamps,
    seqs,
    st.lists(st.tuples(st.floats(0, 640, width=32), st.floats(0, 480, width=32)), max_size=50),
    st.sampled_from(M.EpipolarMeasurement.QUALITIES),
    finite,
    finite,
)
def test_measurement_round_trip(stamp, seq, pts, quality, y1, y2):
    flat = tuple(v for p in pts for v in p)
    m = M.EpipolarMeasurement(
        stamp=stamp,
        seq=seq,
        y1=y1,
        y2=y2,
        e_goal=(0.0, 0.6, 0.8),
        e_current=(1.0, 0.0, 0.0),
        s=0.1,
        s_px=3.5,
        inliers=len(pts),
        quality=quality,
        latency_s=0.02,
        goal_uv=flat,
        current_uv=tuple(reversed(flat)),
        inlier_mask=tuple([1] * len(pts)),
    )
    assert M.decode("EpipolarMeasurement", M.encode(m)) == m


@given(stamps, seqs, st.binary(max_size=5000))
def test_frame_round_trip(stamp, seq, data):
    m = M.Frame(stamp=stamp, seq=seq, format="jpeg", data=data)
    assert M.decode(M.Frame, M.encode(m), seq=seq) == m


def test_every_type_round_trips_with_defaults():
    for name, cls in M.TYPES.items():
        m = cls(stamp=1_700_000_000_123_456_789, seq=7)
        if name == "BaseStatus":
            m = m.replace(battery_v=12.5, faults=("left in HOLD",))
        assert M.decode(name, M.encode(m), seq=7) == m, name


def test_ros2_field_meaning_of_standard_types():
    """Tools read twist.angular.z as the CCW yaw rate, header.stamp as sec+nanosec, the yaw quaternion."""
    cmd = M.VelocityCommand(stamp=1_500_000_000_250_000_000, seq=0, u1=0.3, u2=-0.2)
    ros = generate_dynamic(cmd.ros_type, cmd.schema_text)[cmd.ros_type](M.encode(cmd))
    assert ros.twist.linear.x == 0.3 and ros.twist.angular.z == -0.2
    assert (ros.header.stamp.sec, ros.header.stamp.nanosec) == (1_500_000_000, 250_000_000)
    odo = M.Odometry(stamp=1, seq=0, x=1.0, y=2.0, theta=math.pi / 2)
    ros = generate_dynamic(odo.ros_type, odo.schema_text)[odo.ros_type](M.encode(odo))
    q = ros.pose.pose.orientation
    assert (
        (q.x, q.y) == (0.0, 0.0)
        and q.z == pytest.approx(math.sqrt(0.5))
        and q.w == pytest.approx(math.sqrt(0.5))
    )
    assert ros.header.frame_id == "odom" and ros.child_frame_id == "base_link"


def test_truncated_bytes_raise_naming_the_type():
    data = M.encode(M.GroundTruth(stamp=5, seq=1, x=1.0))
    with pytest.raises(M.MessageError, match="GroundTruth"):
        M.decode("GroundTruth", data[:10])


def test_bad_fields_are_refused():
    with pytest.raises(M.MessageError, match="quality"):
        M.EpipolarMeasurement(stamp=0, seq=0, quality="excellent")
    with pytest.raises(M.MessageError, match="stamp"):
        M.encode(M.Log(stamp=-1, seq=0))
    with pytest.raises(M.MessageError, match="unknown topic"):
        M.topic_type("nowhere")


def test_topics_and_envelope():
    assert M.topic_type("heartbeat/vision") is M.Heartbeat
    assert M.topic_type("controller/cmd_vel") is M.VelocityCommand
    assert M.parse_envelope(M.envelope(3, 99, "Odometry")) == (3, 99, "Odometry")
    with pytest.raises(M.MessageError, match="envelope"):
        M.parse_envelope(b"\x01")


@given(stamps, seqs, finite, finite, st.floats(min_value=-3.14, max_value=3.14), st.text(max_size=40))
def test_teleport_and_restart_round_trip(stamp, seq, x, y, theta, text):
    tp = M.SimTeleport(stamp=stamp, seq=seq, x=x, y=y, theta=theta, source="soak", reason=text)
    assert M.decode("SimTeleport", M.encode(tp)) == tp
    rs = M.ServoRestart(stamp=stamp, seq=seq, source=text, reason="next goal")
    assert M.decode("ServoRestart", M.encode(rs)) == rs


def test_teleport_and_restart_topics_ros_fields_and_age():
    assert M.topic_type("sim/teleport") is M.SimTeleport
    assert M.topic_type("controller/restart") is M.ServoRestart
    tp = M.SimTeleport(stamp=1_500_000_000_250_000_000, seq=4, x=1.5, y=-2.0, theta=0.25)
    ros = generate_dynamic(tp.ros_type, tp.schema_text)[tp.ros_type](M.encode(tp))
    assert (ros.x, ros.y, ros.theta, ros.seq) == (1.5, -2.0, 0.25, 4)
    assert ros.header.frame_id == "goal"  # a pose in the paper's goal (world) frame
    assert (ros.header.stamp.sec, ros.header.stamp.nanosec) == (1_500_000_000, 250_000_000)
    # a request is judged by its stamp against the receiver's clock
    assert M.request_age_s(tp, tp.stamp + 2_000_000_000) == pytest.approx(2.0)
    assert M.request_age_s(tp, tp.stamp - 500_000_000) == pytest.approx(-0.5)
    with pytest.raises(M.MessageError, match="ServoRestart"):
        M.decode("ServoRestart", M.encode(M.ServoRestart(stamp=1, seq=0, source="x"))[:9])
