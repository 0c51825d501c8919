"""MavlinkBase's documented behaviour (robot_driver/mavlink.py), pinned where the mutation check
(benchmarks/mutation.py) found single-line changes that no other test caught: the base file loader (its
errors name the file, the field, what was expected and the value found; its defaults are the documented
ones), the signing key's sources, how a configuration value is shown, the progress lines, the repr, the
e-stop and the TCP link.

Also :meth:`MavlinkBase.check_armable` in-process (elsewhere it only runs inside the ``omniservo base
check`` subprocess), against sim_hw's fake ArduPilot Rover (its own vehicle logic, pymavlink's codec):
armable or not and why, the wait, the mode put back, an armed vehicle only looked at, never an ARM sent.
The fake runs in real time; every wait on it is for a condition, with a generous deadline.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import re
import socket
import threading
import time
from pathlib import Path

import pytest

from robot_driver.base import BaseDisconnected, BaseError, Limits
from robot_driver.clock import Clock
from robot_driver.mavlink import (
    EKF_ATTITUDE,
    EKF_POS_HORIZ_ABS,
    EKF_POS_HORIZ_REL,
    EKF_PRED_POS_HORIZ_ABS,
    EKF_PRED_POS_HORIZ_REL,
    EKF_UNINITIALIZED,
    EKF_VELOCITY_HORIZ,
    MAX_KEY_FILE_BYTES,
    PROBE_PERIOD,
    ConnectProgress,
    MavlinkBase,
    ekf_has_position,
    load_signing_key,
    open_link,
)
from sim_hw.fake_rover import FakeRover, RoverBoot
from sim_hw.world import DiffDriveWorld, WorldConfig

KEY = bytes(range(32, 64))
HEAD = "protocol: mavlink\nurl: udpin:0.0.0.0:14550\n"
MANUAL, GUIDED = 0, 15
CMD_SET_MODE, CMD_ARM_DISARM, CMD_RUN_PREARM_CHECKS = 176, 400, 401


def base_file(tmp_path: Path, body: str = "", head: str = HEAD) -> Path:
    p = tmp_path / "rover.yaml"
    p.write_text(head + body)
    return p


def refused(config, **kw) -> str:
    with pytest.raises(BaseError) as e:
        MavlinkBase.from_config(config, **kw)
    return str(e.value)


# ---------------------------------------------------------------------------------------------------
# The base file: errors


#: (lines after the header, the message after "<file>: ")
BAD_FIELDS = [
    ("system_id: 300\n", "field 'system_id' must be an integer in 0..255, got 300"),
    ("component_id: 256\n", "field 'component_id' must be an integer in 0..255, got 256"),
    ("gcs_system_id: -1\n", "field 'gcs_system_id' must be an integer in 0..255, got -1"),
    ("gcs_component_id: 3.5\n", "field 'gcs_component_id' must be an integer in 0..255, got 3.5"),
    ("system_id: true\n", "field 'system_id' must be an integer in 0..255, got True"),
    ("component_id: '7'\n", "field 'component_id' must be an integer in 0..255, got '7'"),
    ("telemetry_rate: -1\n", "field 'telemetry_rate' must be a finite number > 0, got -1"),
    ("keepalive_period: 0\n", "field 'keepalive_period' must be a finite number > 0, got 0"),
    ("link_timeout: .inf\n", "field 'link_timeout' must be a finite number > 0, got inf"),
    ("arm_retry_period: .nan\n", "field 'arm_retry_period' must be a finite number > 0, got nan"),
    ("ack_timeout: true\n", "field 'ack_timeout' must be a finite number > 0, got True"),
    ("sensor_rate: fast\n", "field 'sensor_rate' must be a finite number > 0, got 'fast'"),
    ("baud: 0\n", "field 'baud' must be a positive integer (bit/s), got 0"),
    ("baud: -9600\n", "field 'baud' must be a positive integer (bit/s), got -9600"),
    ("baud: 100000001\n", "field 'baud' must be a positive integer (bit/s), got 100000001"),
    ("baud: 9600.5\n", "field 'baud' must be a positive integer (bit/s), got 9600.5"),
    ("baud: true\n", "field 'baud' must be a positive integer (bit/s), got True"),
    ("baud: fast\n", "field 'baud' must be a positive integer (bit/s), got 'fast'"),
    ("signing: abc\n", "field 'signing' must be a mapping (key_file, key_env), got 'abc'"),
    ("signing: {key_file: 5}\n", "field 'signing.key_file' must be text without NUL, got 5"),
    ('signing: {key_file: "k\\0.key"}\n',
     "field 'signing.key_file' must be text without NUL, got 'k\\x00.key'"),
    ("signing: {key_env: [A]}\n", "field 'signing.key_env' must be text without NUL, got ['A']"),
    ('signing: {key_env: "A\\0B"}\n', "field 'signing.key_env' must be text without NUL, got 'A\\x00B'"),
    ("limits: {max_v: 1}\n",
     "limits needs max_v, max_w, max_acc_v, max_acc_w (SI units): KeyError('max_w')"),
    ("limits: {max_v: 0, max_w: 1, max_acc_v: 1, max_acc_w: 1}\n",
     "limits max_v, max_w, max_acc_v, max_acc_w must be finite and > 0, "
     "got Limits(max_v=0.0, max_w=1.0, max_acc_v=1.0, max_acc_w=1.0)"),
    ("limits: {max_v: 1, max_w: -1, max_acc_v: 1, max_acc_w: 1}\n",
     "limits max_v, max_w, max_acc_v, max_acc_w must be finite and > 0, "
     "got Limits(max_v=1.0, max_w=-1.0, max_acc_v=1.0, max_acc_w=1.0)"),
    ("limits: {max_v: 1, max_w: 1, max_acc_v: 1, max_acc_w: .inf}\n",
     "limits max_v, max_w, max_acc_v, max_acc_w must be finite and > 0, "
     "got Limits(max_v=1.0, max_w=1.0, max_acc_v=1.0, max_acc_w=inf)"),
]


def _ids(texts) -> list[str]:
    """Test ids of letters, digits and '_' only: a test is then selected by its id on a command line (the
    mutation check's runner selects each test by id; brackets or quotes inside one break that)."""
    return [f"{i}_" + re.sub(r"\W+", "_", t).strip("_")[:40] for i, t in enumerate(texts)]


@pytest.mark.parametrize(("body", "message"), BAD_FIELDS, ids=_ids(b for b, _ in BAD_FIELDS))
def test_a_bad_field_is_refused_naming_the_file_the_field_what_was_expected_and_the_value(tmp_path, body,
                                                                                          message):
    cfg = base_file(tmp_path, body)
    assert refused(cfg) == f"{cfg}: {message}"


HEADS = [
    ("protocol: arcos\nurl: /dev/ttyUSB0\n", "protocol is 'arcos', expected 'mavlink'"),
    ("protocol: mavlink\n", "no link URL (set url: or pass a port)"),
    ("protocol: mavlink\nurl: 5\n", "field 'url' must be text (a link URL), got 5"),
]


@pytest.mark.parametrize(("head", "message"), HEADS, ids=_ids(h for h, _ in HEADS))
def test_the_protocol_and_the_url_are_checked_naming_the_file(tmp_path, head, message):
    cfg = base_file(tmp_path, head=head)
    assert refused(cfg) == f"{cfg}: {message}"


def test_an_unreadable_or_non_mapping_file_is_refused_naming_it(tmp_path):
    missing = tmp_path / "nope.yaml"
    msg = refused(missing)
    assert msg.startswith(f"base configuration {missing}: cannot read (") and os.strerror(errno.ENOENT) in msg
    listed = base_file(tmp_path, head="- protocol: mavlink\n")
    assert refused(listed) == f"base configuration {listed}: expected a mapping at the top level"


def test_a_mapping_is_named_base_configuration_in_its_errors():
    assert refused({"url": 5}) == "base configuration: field 'url' must be text (a link URL), got 5"
    assert refused({"protocol": "arcos"}) == "base configuration: protocol is 'arcos', expected 'mavlink'"


# ---------------------------------------------------------------------------------------------------
# How a value is shown in an error: short, and never an int too long to print

SHOWN = [
    (300, "300"),
    (10**18, "1000000000000000000"),  # the largest integer shown in digits
    (10**18 + 1, "an integer of 60 bits"),
    (-(10**30), "an integer of 100 bits"),
    (10**5000, "an integer of 16610 bits"),
    ([10**5000], "a list"),  # holds an int too long to print
    ([1] * 20, repr([1] * 20)),  # 60 characters: shown whole
    ([10] + [1] * 19, repr([10] + [1] * 19)[:57] + "..."),  # 61: cut to 60
    (list(range(100)), repr(list(range(100)))[:57] + "..."),
]


@pytest.mark.parametrize(("value", "shown"), SHOWN, ids=_ids(s for _, s in SHOWN))
def test_a_bad_value_is_shown_whole_up_to_60_characters_and_a_huge_integer_by_its_size(value, shown):
    assert len(shown) <= 60
    msg = refused({"url": value})
    assert msg == f"base configuration: field 'url' must be text (a link URL), got {shown}"


# ---------------------------------------------------------------------------------------------------
# The base file: what it sets, and the defaults


def test_a_minimal_base_file_gives_the_documented_defaults(tmp_path):
    b = MavlinkBase.from_config(base_file(tmp_path))
    assert (b.url, b.baud) == ("udpin:0.0.0.0:14550", 115200)
    assert (b.system_id, b.component_id, b.gcs_system_id, b.gcs_component_id) == (1, 1, 255, 190)
    assert (b.telemetry_rate, b.keepalive_period, b.link_timeout, b.arm_retry_period, b.ack_timeout,
            b.arm_timeout, b.mode_retry_period, b.sensor_rate) == (10.0, 0.1, 3.0, 1.0, 1.0, 90.0, 1.0, 20.0)
    assert b.limits is None and b.sensors is None and not b.signing


def test_a_file_without_protocol_is_a_mavlink_one():
    b = MavlinkBase.from_config({"url": "tcp:127.0.0.1:5760"})
    assert b.url == "tcp:127.0.0.1:5760"


def test_every_option_of_the_file_is_applied_and_the_limits_of_the_ranges_are_inclusive(tmp_path):
    cfg = base_file(tmp_path, "system_id: 0\ncomponent_id: 255\ngcs_system_id: 254\ngcs_component_id: 191\n"
                    "telemetry_rate: 4.5\nkeepalive_period: 0.15\nlink_timeout: 7\narm_retry_period: 0.7\n"
                    "ack_timeout: 0.4\narm_timeout: 33\nmode_retry_period: 2.5\nsensor_rate: 12\n"
                    "baud: 57600\n"
                    "limits: {max_v: 0.5, max_w: 1.25, max_acc_v: 0.7, max_acc_w: 2.5}\n")
    b = MavlinkBase.from_config(cfg)
    assert (b.system_id, b.component_id, b.gcs_system_id, b.gcs_component_id) == (0, 255, 254, 191)
    assert (b.telemetry_rate, b.keepalive_period, b.link_timeout, b.arm_retry_period, b.ack_timeout,
            b.arm_timeout, b.mode_retry_period, b.sensor_rate) == (4.5, 0.15, 7.0, 0.7, 0.4, 33.0, 2.5, 12.0)
    assert b.baud == 57600 and b.limits == Limits(0.5, 1.25, 0.7, 2.5)
    for baud in (1, 100_000_000):  # a positive integer, up to 100 Mbit/s
        assert MavlinkBase.from_config(base_file(tmp_path, f"baud: {baud}\n")).baud == baud
    assert MavlinkBase.from_config(cfg, port="/dev/ttyACM0", baud=9600).baud == 9600


class _FixedClock(Clock):
    simulated = True

    def monotonic(self) -> float:
        return 1000.0

    def time_ns(self) -> int:
        return 1_234_567_890

    def sleep(self, seconds: float) -> None:
        pass


def test_the_clock_given_is_the_one_the_base_reads():
    b = MavlinkBase.from_config({"url": "udpin:0.0.0.0:14550"}, clock=_FixedClock())
    assert b.status.stamp_ns == 1_234_567_890


# ---------------------------------------------------------------------------------------------------
# The base file: signing


def test_a_relative_key_file_of_a_mapping_is_relative_to_the_working_directory(tmp_path, monkeypatch):
    (tmp_path / "rover.key").write_bytes(KEY)
    monkeypatch.chdir(tmp_path)
    b = MavlinkBase.from_config({"url": "udpin:0.0.0.0:14550", "signing": {"key_file": "rover.key"}})
    assert b.signing


def test_the_key_env_of_the_file_names_the_variable_holding_the_key(tmp_path, monkeypatch):
    cfg = base_file(tmp_path, "signing: {key_env: OMNISERVO_TEST_ROVER_KEY}\n")
    monkeypatch.delenv("OMNISERVO_TEST_ROVER_KEY", raising=False)
    assert not MavlinkBase.from_config(cfg).signing
    monkeypatch.setenv("OMNISERVO_TEST_ROVER_KEY", KEY.hex())
    assert MavlinkBase.from_config(cfg).signing


# ---------------------------------------------------------------------------------------------------
# The base file: the obstacle guard's blocks

SENSORS = ("footprint: {front: 0.25, rear: 0.25, width: 0.4}\n"
           "sensors:\n  rangefinders:\n    - {id: 0, x: 0.25, y: 0.0, heading_deg: 0}\n"
           "guard: {enabled: true}\n")


def test_the_guard_blocks_are_read_and_its_decelerations_default_to_the_limits(tmp_path):
    cfg = base_file(tmp_path, SENSORS + "limits: {max_v: 0.5, max_w: 1.0, max_acc_v: 0.7, max_acc_w: 2.5}\n")
    s = MavlinkBase.from_config(cfg).sensors
    assert s is not None and s.enabled and s.rangefinder_index == {0: 0}
    assert (s.guard.deceleration, s.guard.rotation_deceleration) == (0.7, 2.5)
    # without limits in the file, 1 m/s² and 1 rad/s² stand in for them
    s = MavlinkBase.from_config(base_file(tmp_path, SENSORS)).sensors
    assert s is not None and s.rangefinder_index == {0: 0}
    assert (s.guard.deceleration, s.guard.rotation_deceleration) == (1.0, 1.0)


def test_each_guard_block_alone_is_read_and_its_errors_name_the_file(tmp_path):
    cfg = base_file(tmp_path, "footprint: {front: 0.25, rear: 0.25, width: 0.4}\n")
    assert refused(cfg) == (f"{cfg}: missing field 'sensors' (sonar, rangefinders or obstacle_distance) for "
                            "the obstacle guard (or set guard.enabled: false)")
    cfg = base_file(tmp_path, "sensors:\n  rangefinders:\n    - {id: 0, x: 0.25, y: 0.0, heading_deg: 0}\n")
    assert refused(cfg) == (f"{cfg}: missing field 'footprint' (front, rear, width in m) for the obstacle "
                            "guard (or set guard.enabled: false)")
    s = MavlinkBase.from_config(base_file(tmp_path, "guard: {enabled: false}\n")).sensors
    assert s is not None and not s.enabled


# ---------------------------------------------------------------------------------------------------
# The signing key


def test_a_missing_key_file_is_named_with_the_systems_reason(tmp_path):
    p = tmp_path / "none.key"
    with pytest.raises(BaseError) as e:
        load_signing_key(p)
    assert str(e.value) == f"signing key file {p}: cannot read ({os.strerror(errno.ENOENT)})"


def test_a_key_file_of_exactly_the_limit_is_read_and_one_byte_more_is_refused(tmp_path):
    p = tmp_path / "padded.key"
    text = KEY.hex() + "\n"
    p.write_text(text + " " * (MAX_KEY_FILE_BYTES - len(text)))
    assert p.stat().st_size == MAX_KEY_FILE_BYTES and load_signing_key(p) == KEY
    p.write_text(text + " " * (MAX_KEY_FILE_BYTES + 1 - len(text)))
    with pytest.raises(BaseError) as e:
        load_signing_key(p)
    assert str(e.value) == (f"signing key file {p}: more than {MAX_KEY_FILE_BYTES} bytes; expected 32 raw "
                            "bytes or 64 hex digits")


def test_an_endless_key_file_is_refused_without_waiting_for_its_end(tmp_path):
    """A FIFO whose writer keeps it open: the key is refused after the first 4 KiB, while the writer still
    holds the file (reading to its end would wait for the writer)."""
    fifo = tmp_path / "endless.key"
    os.mkfifo(fifo)
    done = threading.Event()
    released = []

    def writer() -> None:
        with open(fifo, "wb") as f:
            f.write(bytes(2 * MAX_KEY_FILE_BYTES))
            f.flush()
            released.append(done.wait(30.0))  # True: let go by the test, after the key was refused

    t = threading.Thread(target=writer, daemon=True)
    t.start()
    try:
        with pytest.raises(BaseError, match=f"more than {MAX_KEY_FILE_BYTES} bytes"):
            load_signing_key(fifo)
    finally:
        done.set()
        t.join(35.0)
    assert released == [True]


def test_a_bad_key_in_the_environment_names_the_variable(monkeypatch):
    monkeypatch.setenv("OMNISERVO_TEST_ROVER_KEY", "abc123")
    with pytest.raises(BaseError) as e:
        load_signing_key(None, "OMNISERVO_TEST_ROVER_KEY")
    assert str(e.value) == ("signing key in environment variable OMNISERVO_TEST_ROVER_KEY: expected 32 raw "
                            "bytes or 64 hex digits, got 6 bytes")


def test_a_key_in_the_environment_that_is_not_utf8_is_a_base_error_naming_the_variable(monkeypatch):
    """Bytes that are not UTF-8 in the environment (a raw key pasted there) are replaced, not raised as
    UnicodeEncodeError: 64 characters, but not hexadecimal."""
    monkeypatch.setenv("OMNISERVO_TEST_ROVER_KEY", os.fsdecode(b"\xff" * 64))
    with pytest.raises(BaseError) as e:
        load_signing_key(None, "OMNISERVO_TEST_ROVER_KEY")
    assert str(e.value) == ("signing key in environment variable OMNISERVO_TEST_ROVER_KEY: 64 characters but "
                            "not hexadecimal")


# ---------------------------------------------------------------------------------------------------
# The vehicle's state in words, the progress lines, the repr


def test_an_uninitialised_ekf_has_no_position_whatever_its_other_flags_say():
    flags = EKF_UNINITIALIZED | EKF_ATTITUDE | EKF_VELOCITY_HORIZ | EKF_POS_HORIZ_ABS | EKF_POS_HORIZ_REL
    for pred in (EKF_PRED_POS_HORIZ_ABS, EKF_PRED_POS_HORIZ_REL):
        assert not ekf_has_position(flags | pred) and not ekf_has_position(flags | pred, armed=True)


PROGRESS_LINES = [
    (ConnectProgress("link", 0.04, 0.04, 10.0, "tcp:127.0.0.1:5760"), "[  0.0 s] link: tcp:127.0.0.1:5760"),
    (ConnectProgress("armed", 12.34, 3.0, 10.0, "GUIDED, armed"), "[ 12.3 s] armed: GUIDED, armed"),
    (ConnectProgress("telemetry", 1.0, 1.0, 10.0), "[  1.0 s] telemetry (1/10 s)"),
    (ConnectProgress("pre-arm wait", 5.0, 2.6, 90.0, ""), "[  5.0 s] pre-arm wait (3/90 s)"),
]


@pytest.mark.parametrize(("progress", "line"), PROGRESS_LINES, ids=_ids(p.phase for p, _ in PROGRESS_LINES))
def test_a_progress_line_has_the_budget_except_for_link_and_armed_and_no_colon_without_detail(progress, line):
    assert progress.line() == line


def test_the_repr_shows_url_baud_system_and_whether_signing_is_on_never_the_key():
    assert repr(MavlinkBase("udpin:0.0.0.0:14550", baud=57600, system_id=3)) == (
        "MavlinkBase(url='udpin:0.0.0.0:14550', baud=57600, system=3, signing=off)")
    signed = repr(MavlinkBase("tcp:127.0.0.1:5760", signing_key=KEY))
    assert signed == "MavlinkBase(url='tcp:127.0.0.1:5760', baud=115200, system=1, signing=on)"


# ---------------------------------------------------------------------------------------------------
# The TCP link


def _listener() -> tuple[socket.socket, str]:
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    return srv, f"tcp:127.0.0.1:{srv.getsockname()[1]}"


def test_a_tcp_link_closed_by_the_vehicle_raises_naming_its_url():
    srv, url = _listener()
    try:
        link = open_link(url, timeout=5.0)
        conn, _ = srv.accept()
        conn.close()
        assert link.url == url
        end = time.monotonic() + 10.0
        with pytest.raises(BaseDisconnected) as e:
            while time.monotonic() < end:
                link.read(0.1)
        assert str(e.value) == f"TCP link {url}: closed by the vehicle"
        link.close()
    finally:
        srv.close()


def test_a_refused_tcp_connect_names_the_url_and_the_reason():
    srv, url = _listener()
    srv.close()  # nobody listens there now
    with pytest.raises(BaseError) as e:
        open_link(url, timeout=5.0)
    reason = f"[Errno {errno.ECONNREFUSED}] {os.strerror(errno.ECONNREFUSED)}"
    assert str(e.value) == f"cannot connect to {url}: {reason}"


def test_the_tcp_connect_is_bounded_by_the_timeout_asked_and_at_least_a_tenth_of_a_second(monkeypatch):
    """The bound is handed to the operating system as the connect's timeout (a blocking connect to a host
    that does not answer would otherwise wait for minutes)."""
    real = socket.create_connection
    asked = []

    def create_connection(address, *args, **kw):
        asked.append(kw.get("timeout", args[0] if args else None))
        return real(address, *args, **kw)

    monkeypatch.setattr(socket, "create_connection", create_connection)
    srv, url = _listener()
    try:
        for timeout in (0.3, 0.0):
            open_link(url, timeout=timeout).close()
    finally:
        srv.close()
    assert asked == [0.3, 0.1]


# ---------------------------------------------------------------------------------------------------
# Against the fake rover: e-stop, check_armable


def _rover(**kw) -> FakeRover:
    world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
    kw.setdefault("tcp_port", 0)
    return FakeRover(world, log=lambda m: None, **kw)


def _wait_for(predicate, what: str, timeout: float = 15.0) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError(f"not within {timeout:g} s: {what}")
        time.sleep(0.01)


def test_estop_disarms_logs_each_time_and_latches_one_fault(caplog):
    with _rover(ready_delay=0.0) as rv:
        url = f"tcp:127.0.0.1:{rv.tcp_port}"
        base = MavlinkBase(url, arm_retry_period=0.2, ack_timeout=1.0)
        try:
            base.connect(timeout=10.0)
            assert rv.armed
            with caplog.at_level(logging.WARNING, logger="robot_driver.mavlink"):
                base.estop()
                base.estop()
            _wait_for(lambda: not rv.armed, "the fake disarmed")
            assert base.status.faults.count("e-stop: disarmed") == 1 and not base.status.ready
            said = [r.getMessage() for r in caplog.records if "e-stop" in r.getMessage()]
            assert said == [f"MAVLink {url}: e-stop, disarming"] * 2
        finally:
            base.close()


def _phases(progress: list[ConnectProgress]) -> list[str]:
    return [p.phase for p in progress]


def _never_armed(rv: FakeRover) -> None:
    assert rv.arm_events == [] and not rv.armed
    assert all(cmd != CMD_ARM_DISARM for cmd, _ in rv.acks)  # not even asked


@contextlib.contextmanager
def _checking(**rover):
    """A fake rover (``rover``: its options) and a MavlinkBase on its TCP port, closed afterwards, with the
    list the base's progress reports go to: ``(rover, base, progress)``."""
    with _rover(**rover) as rv:
        base = MavlinkBase(f"tcp:127.0.0.1:{rv.tcp_port}")
        try:
            yield rv, base, []
        finally:
            base.close()


def test_check_armable_of_a_ready_vehicle_says_armable_and_puts_it_back_in_its_mode_unarmed():
    with _checking(ready_delay=0.0) as (rv, base, progress):
        st = base.check_armable(timeout=10.0, on_progress=progress.append)
        assert (st.mode, st.armed, st.armable, st.prearm_check) == ("GUIDED", False, True, True)
        assert st.reasons == ()  # once its checks pass, what it said before is resolved
        assert st.ekf == "attitude, velocity, position (absolute)" and st.gps == "3D fix, 10 satellites"
        phases = _phases(progress)
        assert phases[:4] == ["link", "vehicle found", "telemetry", "mode GUIDED"]
        assert phases[-1] == "pre-arm wait" and "| armable |" in progress[-1].detail
        assert progress[-1].budget == PROBE_PERIOD  # not asked to wait: the probe's own period
        assert "MANUAL, disarmed" in progress[1].detail
        # the link stays open, with what was found
        assert base.status.connected and base.info is not None and base.info.firmware.startswith("4.7.0")
        _wait_for(lambda: rv.mode == MANUAL, "back in MANUAL")
        assert [(a, b, who) for _, a, b, who in rv.mode_changes] == [(MANUAL, GUIDED, "gcs"),
                                                                     (GUIDED, MANUAL, "gcs")]
        _never_armed(rv)


def test_check_armable_of_a_vehicle_without_position_says_why_and_returns_without_waiting():
    # the vehicle also says its reasons unasked every second (as ArduPilot does every 30 s)
    boot = RoverBoot(initialising_s=0.0, manual_arm_s=0.2, prearm_s=300.0, prearm_report_s=1.0)
    with _checking(boot=boot) as (rv, base, progress):
        st = base.check_armable(timeout=10.0, on_progress=progress.append)
        assert (st.mode, st.armed, st.armable, st.prearm_check) == ("GUIDED", False, False, False)
        assert "AHRS: waiting for home" in st.reasons
        assert st.ekf == "attitude, velocity; no horizontal position (constant-position mode)"
        assert st.gps == "no fix, 0 satellites"
        assert st.summary().startswith("GUIDED, disarmed | pre-arm checks failing | vehicle says: ")
        assert all(p.budget == PROBE_PERIOD for p in progress if p.phase == "pre-arm wait")
        # it asked the vehicle to run its checks (answered with the PreArm: texts)
        _wait_for(lambda: (CMD_RUN_PREARM_CHECKS, 0) in rv.acks, "RUN_PREARM_CHECKS answered")
        assert "PreArm: AHRS: waiting for home" in rv.statustexts
        _wait_for(lambda: rv.mode == MANUAL, "back in MANUAL")
        _never_armed(rv)


def test_check_armable_with_wait_waits_until_the_vehicle_is_armable():
    boot = RoverBoot(initialising_s=0.0, manual_arm_s=0.2, prearm_s=3.0, prearm_report_s=30.0)
    with _checking(boot=boot) as (rv, base, progress):
        st = base.check_armable(timeout=10.0, wait=60.0, on_progress=progress.append)
        assert (st.armable, st.prearm_check, st.reasons, st.armed) == (True, True, (), False)
        assert rv.ready  # armable only once the vehicle was
        waits = [p for p in progress if p.phase == "pre-arm wait"]
        assert waits and all(p.budget == 60.0 for p in waits)
        assert any("pre-arm checks failing" in p.detail for p in waits)  # it waited through them
        _wait_for(lambda: rv.mode == MANUAL, "back in MANUAL")
        _never_armed(rv)


def test_check_armable_leaves_a_vehicle_found_initialising_in_guided_not_in_initialising():
    """INITIALISING is the boot's own mode: nobody can set it, so it is not asked for again."""
    boot = RoverBoot(initialising_s=60.0, manual_arm_s=60.0, prearm_s=60.0, prearm_report_s=30.0)
    with _checking(boot=boot) as (rv, base, progress):
        st = base.check_armable(timeout=10.0, on_progress=progress.append)
        assert "INITIALISING, disarmed" in progress[1].detail
        assert st.armable is False and st.mode == "GUIDED"
        # GUIDED asked for and accepted; INITIALISING never asked for (it would be refused)
        assert [(a, b, who) for _, a, b, who in rv.mode_changes] == [(16, GUIDED, "gcs")]
        assert [c for c in rv.acks if c[0] == CMD_SET_MODE] != []
        assert all(result == 0 for cmd, result in rv.acks if cmd == CMD_SET_MODE)
        assert "Flight mode change failed" not in rv.statustexts
        _never_armed(rv)


def test_check_armable_of_an_armed_vehicle_only_looks_at_it():
    with _rover(ready_delay=0.0, udp_port=0) as rv:
        driver = MavlinkBase(f"udpout:127.0.0.1:{rv.udp_port}", arm_retry_period=0.2, ack_timeout=1.0)
        checker = MavlinkBase(f"tcp:127.0.0.1:{rv.tcp_port}")
        try:
            driver.connect(timeout=10.0)
            changes, acks = list(rv.mode_changes), list(rv.acks)
            st = checker.check_armable(timeout=10.0)
            assert (st.mode, st.armed, st.armable, st.reasons) == ("GUIDED", True, None, ())
            assert rv.armed and rv.mode == GUIDED and rv.mode_changes == changes
            assert [c for c in rv.acks[len(acks):] if c[0] in (CMD_SET_MODE, CMD_RUN_PREARM_CHECKS)] == []
        finally:
            checker.close()
            driver.close()


def test_closing_after_checking_an_armed_vehicle_leaves_it_armed():
    """``omniservo base check`` on a rover another link is driving (armed in GUIDED): the check only looks,
    and its close() neither zeroes the setpoint nor disarms (it did: close() disarmed whatever was armed
    in GUIDED, also a vehicle this base never armed)."""
    with _rover(ready_delay=0.0, udp_port=0) as rv:
        driver = MavlinkBase(f"udpout:127.0.0.1:{rv.udp_port}", arm_retry_period=0.2, ack_timeout=1.0)
        checker = MavlinkBase(f"tcp:127.0.0.1:{rv.tcp_port}", ack_timeout=5.0)
        try:
            driver.connect(timeout=10.0)
            n_acks = len(rv.acks)
            assert checker.check_armable(timeout=10.0).armed
            checker.close()
            # close() waits for the answer to a disarm it sends; the driver's own ARM acks are before n_acks
            assert all(cmd != CMD_ARM_DISARM for cmd, _ in rv.acks[n_acks:])
            assert rv.armed
        finally:
            checker.close()
            driver.close()
