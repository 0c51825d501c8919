"""MavlinkBase's documented behaviour (robot_driver/mavlink.py), pinned where the mutation check
(benchmarks/mutation.py) found single-line changes that no other test caught: the base file loader (its
errors name the file, the field, what was expected and the value found; its defaults are the documented
ones), the signing key's sources, how a configuration value is shown, the progress lines, the repr, the
e-stop and the TCP link.

Also :meth:`MavlinkBase.check_armable` in-process (elsewhere it only runs inside the ``omniservo base
check`` subprocess), against sim_hw's fake ArduPilot Rover (its own vehicle logic, pymavlink's codec):
armable or not and why, the wait, the mode put back, an armed vehicle only looked at, never an ARM sent.
The fake runs in real time; every wait on it is for a condition, with a generous deadline.

And against the same fake in lockstep (simulated time, one thread, over a ``lockstep://`` datagram link,
as ``omniservo sim --lockstep`` runs it; what each side sends is decoded with pymavlink), where the times
are exact and nothing depends on the machine's load: the pre-arm timeout's message, the texts a fault
names, :meth:`MavlinkBase.resume`, the e-stop's disarms, close(), the setpoint and heartbeat on the wire,
the lost link, connect()'s arguments, phases and refusals (GUIDED refused, a vehicle armed by someone
else, an ARM not sent when a heartbeat of another mode arrives just before it).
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

import omniservo.lockstep  # noqa: F401  (registers the lockstep:// link scheme)
from omniservo.lockstep.lines import DatagramPort, Line, register, unregister
from omniservo.lockstep.scheduler import Scheduler, to_ns
from robot_driver.base import BaseDisconnected, BaseError, BaseInfo, Limits
from robot_driver.clock import Clock
from robot_driver.mavlink import (
    EKF_ATTITUDE,
    EKF_POS_HORIZ_ABS,
    EKF_POS_HORIZ_REL,
    EKF_PRED_POS_HORIZ_ABS,
    EKF_PRED_POS_HORIZ_REL,
    EKF_UNINITIALIZED,
    EKF_VELOCITY_HORIZ,
    LINK_SCHEMES,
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


# ---------------------------------------------------------------------------------------------------
# Against the fake rover in lockstep: the pre-arm timeout's message, the texts a fault names, resume()

HOLD = 4
MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_FAILED = 0, 2, 4
FORCE_DISARM = 21196.0
TAIL = "(a vehicle just switched on may need a minute: raise arm_timeout in the base file or --arm-timeout)"
NO_POSITION = ("EKF: attitude, velocity; no horizontal position (constant-position mode); "
               "GPS: no fix, 0 satellites")


class _Rover(FakeRover):
    """sim_hw's fake rover, which also records every COMMAND_LONG it is given ((s since power-on, command,
    params)), and can behave as vehicles the fake does not model: ``refuse_guided`` (answers FAILED to
    GUIDED, without a text: a vehicle that has no position yet, behind a link that drops STATUSTEXT),
    ``guided_answers`` (its answers to the next requests for GUIDED, None: none),
    ``refuse_arm`` (answers FAILED to every ARM, saying why), ``pilot_at_arm`` (the pilot's mode switch
    moves to that mode just as it arms), ``refuse_soft_disarm`` (refuses a disarm that is not forced),
    ``heartbeat_on_request`` (False: a HEARTBEAT asked for is refused; its own come once a second)."""

    refuse_guided = False
    refuse_arm = False
    pilot_at_arm: int | None = None
    refuse_soft_disarm = False
    heartbeat_on_request = True

    def __init__(self, *a, system: int = 1, component: int = 1, **kw) -> None:
        self.system, self.component = system, component  # its MAVLink ids (the fake's own are 1, 1)
        super().__init__(*a, **kw)
        self.commands: list[tuple[float, int, tuple[float, ...]]] = []
        self.guided_answers: list[int] = []  #: its answers to the next requests for GUIDED (then its own)

    def _new_peer(self, link):
        peer = super()._new_peer(link)
        peer.mav.srcSystem, peer.mav.srcComponent = self.system, self.component
        return peer

    def _for_us(self, m) -> bool:
        return getattr(m, "target_system", 0) in (0, self.system) and getattr(m, "target_component", 0) in (
            0, self.component)

    def _command(self, p, cmd, prm, t):
        self.commands.append((t, cmd, tuple(prm)))
        if cmd == CMD_SET_MODE and self.refuse_guided and int(prm[1]) == GUIDED:
            return MAV_RESULT_FAILED
        if cmd == CMD_SET_MODE and self.guided_answers and int(prm[1]) == GUIDED:
            return self.guided_answers.pop(0)
        if cmd == 512 and prm[0] == 0.0 and not self.heartbeat_on_request:
            return MAV_RESULT_DENIED
        if cmd == CMD_ARM_DISARM and prm[0] == 1.0 and self.refuse_arm:
            self._text(2, "Arm: Battery 1 below minimum arming voltage")
            return MAV_RESULT_FAILED
        if (cmd == CMD_ARM_DISARM and prm[0] == 0.0 and self.refuse_soft_disarm and self.armed
                and prm[1] != FORCE_DISARM):
            return MAV_RESULT_DENIED
        return super()._command(p, cmd, prm, t)

    def _ack(self, p, m, command, result) -> None:
        if result is not None:  # None: no answer at all
            super()._ack(p, m, command, result)

    def _arm(self, force, t):
        result = super()._arm(force, t)
        if self.pilot_at_arm is not None and self.armed:
            self._set_mode(self.pilot_at_arm, "pilot")
        return result

    def arm_disarms(self, since: float = 0.0) -> list[tuple[float, float]]:
        """(param1, param2) of every ARM_DISARM since ``since`` (s since power-on): (1, 0) an ARM, (0, 0)
        a disarm, (0, 21196) a forced one."""
        return [prm[:2] for t, cmd, prm in self.commands if cmd == CMD_ARM_DISARM and t >= since]


class _Lockstep:
    """A :class:`_Rover` and the bases on one simulated clock (``sched``), over a lockstep datagram link
    of ``latency`` s each way; the fake's loop runs every 10 ms and when a datagram reaches it."""

    _n = 0

    def __init__(self, latency: float = 0.0002, **rover) -> None:
        _Lockstep._n += 1
        self.sched = Scheduler()
        self.name = f"mutants{_Lockstep._n}"
        self.proc = self.sched.process("rover")
        self.alive = True  #: False: the vehicle is gone (power cut, out of radio range)
        self.line = Line(self.sched, self.name, latency_s=latency, datagrams=True, base_process=self.proc,
                         on_arrival=lambda: self.proc.at(self.sched.t_ns, self._tick, timer=False))
        register(self.name, self.line)
        self.up: list[tuple[float, bytes]] = []  #: (s, datagram) of everything the bases sent
        to_base = self.line.to_base

        def record(data: bytes) -> None:
            self.up.append((self.t, bytes(data)))
            to_base(data)

        self.line.to_base = record
        self.down: list[tuple[float, bytes]] = []  #: (s, datagram) of everything the fake sent
        to_driver = self.line.to_driver

        def record_down(data: bytes) -> None:
            self.down.append((self.t, bytes(data)))
            to_driver(data)

        self.line.to_driver = record_down
        world = DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))
        kw = {"ready_delay": 0.0, **rover}
        self.rover = _Rover(world, links=[self.line.base], clock=self.sched, log=lambda m: None, **kw)
        self.rover.begin()
        self.proc.every(0.01, self._tick)
        self.url = f"lockstep://{self.name}"

    def _tick(self) -> None:
        if self.alive:
            self.rover.tick()

    @property
    def t(self) -> float:
        return self.sched.t

    def at(self, t: float, fn) -> None:
        """Run ``fn`` in the fake's loop at ``t`` s of simulated time."""
        self.sched.at(to_ns(t), fn, process=self.proc, timer=False)

    def base(self, **kw) -> MavlinkBase:
        return MavlinkBase(self.url, clock=self.sched, **kw)

    @contextlib.contextmanager
    def connected(self, **kw):
        """A base on this link, connected (within 5 s), closed afterwards whatever the test did."""
        base = self.base(**kw)
        base.connect(timeout=5.0)
        try:
            yield base
        finally:
            base.close()

    def drive(self, base: MavlinkBase, until: float, u1: float = 0.2) -> None:
        """The driver loop: a setpoint every 0.1 s, polling in between, until ``until`` s."""
        while self.t < until:
            base.send_velocity(u1, 0.0)
            base.poll(min(0.1, until - self.t))

    def sent(self, since: float = 0.0, kind: str | None = None) -> list[tuple[float, object]]:
        """(s, message) of what the bases sent from ``since`` s on (of type ``kind``), decoded with
        pymavlink as the vehicle decodes it."""

        return self._decoded(self.up, since, kind)

    def received(self, since: float = 0.0, kind: str | None = None) -> list[tuple[float, object]]:
        """The same of what the fake sent."""
        return self._decoded(self.down, since, kind)

    @staticmethod
    def _decoded(frames, since: float, kind: str | None) -> list[tuple[float, object]]:
        from pymavlink.dialects.v20 import ardupilotmega

        mav = ardupilotmega.MAVLink(None)
        mav.robust_parsing = True
        out = []
        for t, data in frames:
            for m in mav.parse_buffer(data) or []:
                if t >= since and m.get_type() != "BAD_DATA" and kind in (None, m.get_type()):
                    out.append((t, m))
        return out

    def close(self) -> None:
        unregister(self.name)


@pytest.fixture
def lockstep():
    made: list[_Lockstep] = []

    def make(**kw) -> _Lockstep:
        made.append(_Lockstep(**kw))
        return made[-1]

    yield make
    for ls in made:
        ls.close()


def _refused(fn) -> str:
    with pytest.raises(BaseError) as e:
        fn()
    return str(e.value)


def test_the_pre_arm_timeout_of_a_vehicle_that_is_never_armable_names_its_reasons_and_its_checks(lockstep,
                                                                                                caplog):
    ls = lockstep(ready_delay=1000.0)
    with caplog.at_level(logging.INFO, logger="robot_driver.mavlink"):
        msg = _refused(lambda: ls.base().connect(timeout=5.0, arm_timeout=2.0))
    # each refusal logged with the vehicle's last text (its last reason)
    refusal = f"MAVLink {ls.url}: arming refused (FAILED); vehicle said: 'Arm: AHRS: waiting for home'"
    assert caplog.messages == [refusal] * 2
    assert msg == (
        f"MAVLink vehicle on {ls.url} not armed in GUIDED within 2 s of pre-arm wait: 2 arming attempts, "
        "refused 2 times (last answer FAILED); 1 requests for GUIDED (last answer ACCEPTED), now GUIDED, "
        "disarmed; vehicle says: AHRS: waiting for home; Gyros inconsistent; Accels inconsistent (pre-arm "
        f"checks failing); {NO_POSITION} {TAIL}")
    assert not ls.rover.armed


@pytest.mark.parametrize("texts", [(), ("Barometer calibration", "RC: no signal", "GPS 1: detected u-blox")],
                         ids=["silent", "three_texts"])
def test_the_pre_arm_timeout_of_a_vehicle_refusing_guided_names_no_arming_attempt_and_its_last_text(lockstep,
                                                                                                   texts):
    ls = lockstep(ready_delay=1000.0)
    ls.rover.refuse_guided = True
    for i, text in enumerate(texts):
        ls.at(0.3 * (i + 1), lambda text=text: ls.rover.say(text))
    msg = _refused(lambda: ls.base().connect(timeout=5.0, arm_timeout=2.0))
    last = f" (last text {texts[-1]!r})" if texts else ""
    assert msg == (
        f"MAVLink vehicle on {ls.url} not armed in GUIDED within 2 s of pre-arm wait: no arming attempt: it "
        "never stayed in GUIDED; 2 requests for GUIDED (last answer FAILED), now MANUAL, disarmed; no "
        f"Arm:/PreArm: reason from the vehicle{last} (pre-arm checks failing); {NO_POSITION} {TAIL}")
    assert ls.rover.arm_disarms() == []


def test_a_vehicle_armed_by_us_in_another_mode_that_refuses_to_disarm_is_named_armed_then_force_disarmed(
        lockstep, caplog):
    """Our ARM was accepted just as the pilot's switch went to MANUAL; the vehicle refuses the plain
    disarms of the pre-arm wait: its timeout says it is armed in MANUAL, and the abandoned connect insists
    (a forced disarm after a refusal)."""
    ls = lockstep(stream_rates={0: 50.0})  # heartbeats while the abandoned connect disarms, too
    ls.rover.pilot_at_arm, ls.rover.refuse_soft_disarm = MANUAL, True
    base = ls.base()
    with caplog.at_level(logging.WARNING, logger="robot_driver.mavlink"):
        msg = _refused(lambda: base.connect(timeout=5.0, arm_timeout=2.0))
    # a plain disarm every ack_timeout of the wait, each said
    assert caplog.messages == [f"MAVLink {ls.url}: armed in MANUAL, not GUIDED: disarming it"] * 2
    assert msg == (
        f"MAVLink vehicle on {ls.url} not armed in GUIDED within 2 s of pre-arm wait: 1 arming attempts, "
        "refused 0 times (last answer ACCEPTED); 1 requests for GUIDED (last answer ACCEPTED), now MANUAL, "
        "armed; no Arm:/PreArm: reason from the vehicle (last text 'Throttle armed'); EKF: attitude, "
        f"velocity, position (absolute); GPS: 3D fix, 10 satellites {TAIL}")
    # the ARM; a plain disarm every ack_timeout in the wait; then the abandoned connect's: plain, then forced
    assert ls.rover.arm_disarms() == [(1.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, FORCE_DISARM)]
    assert not ls.rover.armed
    assert base.status.faults == ()  # our own disarm is no fault of the vehicle's


LEFT = (
    "vehicle left GUIDED while armed: now HOLD (the pilot's switch or a failsafe); setpoints stopped, "
    "not taking it back")


@pytest.mark.parametrize(("before", "said"), [(0.5, True), (1.0, True), (1.5, False)],
                         ids=["half_a_second", "exactly_one_second", "one_and_a_half_seconds"])
def test_leaving_guided_names_the_vehicles_text_of_the_last_second_and_no_older_one(lockstep, before, said):
    """The text a failsafe announces itself with, up to 1 s (inclusive) before the mode change."""
    ls = lockstep(latency=0.0)  # arrivals at the exact times the fake sends
    with ls.connected() as base:
        ls.at(4.0 - before, lambda: ls.rover.say("Failsafe: radio"))
        ls.at(4.0, lambda: ls.rover.pilot_set_mode(HOLD))
        ls.drive(base, 4.5)
        assert base.status.faults == ((LEFT + "; vehicle said: 'Failsafe: radio'") if said else LEFT,)


def test_a_disarm_names_the_vehicles_latest_text_that_is_not_about_arming(lockstep):
    """Of the texts of the last second: not the arming reasons, not the fake's own 'Throttle disarmed'."""
    ls = lockstep(stream_rates={0: 20.0})  # a heartbeat every 50 ms shows the disarm at once
    with ls.connected() as base:
        ls.at(2.0, lambda: ls.rover.say("Battery 1 is critical"))
        ls.at(2.1, lambda: ls.rover.say("PreArm: Battery 1 below minimum arming voltage"))
        ls.at(2.2, lambda: ls.rover.set_stop_button(True))
        ls.drive(base, 2.6)
        assert "Throttle disarmed" in ls.rover.statustexts[-1]
        assert base.status.faults == ("vehicle disarmed; vehicle said: 'Battery 1 is critical'",)


def test_resume_after_an_estop_rearms_reports_its_progress_and_sends_only_zero(lockstep):
    ls = lockstep()
    with ls.connected() as base:
        ls.drive(base, 1.0)
        base.estop()
        assert not ls.rover.armed and not base.status.ready
        progress: list[ConnectProgress] = []
        t0 = ls.t
        base.resume(timeout=5.0, on_progress=progress.append)
        assert base.status.ready and ls.rover.armed and base.status.faults == ()
        assert progress and all(0.0 <= p.elapsed <= ls.t - t0 for p in progress)
        ls.sched.run_until(ls.sched.t_ns + to_ns(0.05))  # what resume() sent has arrived
        after = [vx for t, _mode, _armed, vx, _w in ls.rover.setpoints if t >= t0]
        assert after and all(vx == 0.0 for vx in after)  # resumed at a standstill, not at a speed


def test_resume_of_a_vehicle_back_in_guided_and_still_armed_neither_disarms_nor_arms_it(lockstep):
    ls = lockstep()
    with ls.connected() as base:
        ls.at(1.0, lambda: ls.rover.pilot_set_mode(HOLD))
        ls.at(1.5, lambda: ls.rover.pilot_set_mode(GUIDED))
        ls.drive(base, 2.0)
        assert base.status.faults == (LEFT,) and ls.rover.armed
        t0 = ls.t
        base.resume(timeout=5.0)
        assert base.status.ready and ls.rover.armed
        assert ls.rover.arm_disarms(since=t0) == [] and len(ls.rover.arm_events) == 1


def test_resume_of_a_vehicle_armed_in_hold_disarms_it_unforced_before_asking_for_guided(lockstep):
    ls = lockstep()
    with ls.connected() as base:
        ls.at(1.0, lambda: ls.rover.pilot_set_mode(HOLD))
        ls.drive(base, 1.5)
        t0 = ls.t
        base.resume(timeout=5.0)
        assert base.status.ready and ls.rover.armed and ls.rover.mode == GUIDED
        sent = [(cmd, prm[:2]) for t, cmd, prm in ls.rover.commands if t >= t0 and cmd in (CMD_SET_MODE,
                                                                                            CMD_ARM_DISARM)]
        assert sent[:3] == [(CMD_ARM_DISARM, (0.0, 0.0)), (CMD_SET_MODE, (1.0, GUIDED)),
                            (CMD_ARM_DISARM, (1.0, 0.0))]


def test_resume_of_a_vehicle_that_refuses_to_arm_gives_up_after_its_default_ten_seconds(lockstep):
    ls = lockstep()
    with ls.connected() as base:
        base.estop()
        ls.rover.refuse_arm = True
        t0 = ls.t
        msg = _refused(base.resume)
        assert 10.0 <= ls.t - t0 < 10.1
        assert re.fullmatch(
            rf"MAVLink vehicle on {ls.url} not armed in GUIDED within 9\.\d+ s of pre-arm wait: \d+ arming "
            r"attempts, refused \d+ times \(last answer FAILED\); 0 requests for GUIDED \(last answer no "
            r"answer\), now GUIDED, disarmed; .*", msg)
        assert base.status.ready is False and not ls.rover.armed


def test_resume_without_a_heartbeat_gives_up_after_two_seconds_naming_the_link(lockstep):
    ls = lockstep()
    with ls.connected() as base:
        base.estop()
        ls.alive = False
        t0 = ls.t
        assert _refused(base.resume) == f"MAVLink vehicle on {ls.url}: no heartbeat, cannot resume"
        assert 2.0 <= ls.t - t0 < 2.05


def test_resume_counts_a_heartbeat_read_at_that_instant_and_keeps_a_millisecond_with_no_time_left(lockstep):
    """The driver read a heartbeat (buffered meanwhile) just before resume(): that one is fresh. With the
    time left used up, the arming wait still gets 1 ms (one ARM, the answer not yet back), not more."""
    ls = lockstep(latency=0.001, stream_rates={0: 20.0})
    with ls.connected() as base:
        base.estop()
        ls.rover.refuse_arm = True
        ls.sched.run_until(ls.sched.t_ns + to_ns(0.2))  # heartbeats arrive; the driver reads them now
        base.poll(0.0)
        msg = _refused(lambda: base.resume(timeout=1e-4))
        assert msg.startswith(f"MAVLink vehicle on {ls.url} not armed in GUIDED within 0.001 s of pre-arm "
                              "wait: 1 arming attempts, refused 0 times (last answer no answer); ")


def test_an_estop_of_a_vehicle_that_does_not_answer_sends_two_forced_disarms_and_waits_two_ack_timeouts(
        lockstep, caplog):
    ls = lockstep()
    with ls.connected() as base:
        ls.drive(base, 1.0)
        ls.alive = False
        t0 = ls.t
        with caplog.at_level(logging.WARNING, logger="robot_driver.mavlink"):
            base.estop()
        assert 2.0 <= ls.t - t0 < 2.05  # base.ack_timeout (1 s) for each
        commands = [(m.command, m.param1, m.param2, m.confirmation) for _, m in ls.sent(t0, "COMMAND_LONG")]
        assert commands == [(CMD_ARM_DISARM, 0.0, FORCE_DISARM, 0), (CMD_ARM_DISARM, 0.0, FORCE_DISARM, 1)]
        setpoints = [m for _, m in ls.sent(t0, "SET_POSITION_TARGET_LOCAL_NED")]
        assert len(setpoints) == 1 and (setpoints[0].vx, setpoints[0].yaw_rate) == (0.0, 0.0)
        assert caplog.messages == [
            f"MAVLink {ls.url}: e-stop, disarming",
            f"MAVLink {ls.url}: disarm not acknowledged; vehicle said: 'Throttle armed'"]
        assert "e-stop: disarmed" in base.status.faults and not base.status.ready


def test_a_setpoint_on_the_wire_has_every_field_for_the_vehicle_it_drives(lockstep):
    """A vehicle of system 7, component 3: SET_POSITION_TARGET_LOCAL_NED to it, from the ground station's
    ids, stamped in ms since the link opened, velocity and yaw rate only (BODY_NED, mask 1511: the
    position, acceleration and yaw fields zero and ignored), yaw rate clockwise."""
    ls = lockstep(system=7, component=3)
    with ls.connected(system_id=7, component_id=3, gcs_system_id=250, gcs_component_id=191) as base:
        ls.drive(base, 1.234)
        t = ls.t
        base.send_velocity(0.25, -0.5)
        [(_, m)] = ls.sent(t, "SET_POSITION_TARGET_LOCAL_NED")
        assert (m.get_srcSystem(), m.get_srcComponent()) == (250, 191)
        assert (m.target_system, m.target_component) == (7, 3)
        assert m.time_boot_ms == int(t * 1000)  # the link opened at 0 s
        assert (m.coordinate_frame, m.type_mask) == (8, 1511)
        assert (m.x, m.y, m.z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw, m.yaw_rate) == (
            0.0, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5)
        assert ls.rover.armed and base.status.ready


def test_heartbeats_go_once_a_second_from_the_ground_station_whatever_the_loop_calls(lockstep):
    ls = lockstep(system=7, component=3)
    with ls.connected(system_id=7, component_id=3, gcs_system_id=250, gcs_component_id=191) as base:
        ls.drive(base, 1.0)
        t0 = ls.t
        ls.drive(base, t0 + 2.0)
        while ls.t < t0 + 4.0:  # polling only
            base.poll(0.05)
        hbs = ls.sent(t0, "HEARTBEAT")
        assert len(hbs) >= 4 and all(b - a == pytest.approx(1.0, abs=1e-6)
                                     for (a, _), (b, _) in zip(hbs, hbs[1:], strict=False))
        for _, m in hbs:
            assert (m.get_srcSystem(), m.get_srcComponent()) == (250, 191)
            assert (m.type, m.autopilot, m.base_mode, m.custom_mode, m.system_status) == (6, 8, 0, 0, 4)


def test_an_estop_the_vehicle_acknowledges_sends_one_forced_disarm_and_returns_with_its_answer(lockstep,
                                                                                             caplog):
    ls = lockstep()
    with ls.connected() as base:
        ls.drive(base, 1.0)
        t0 = ls.t
        with caplog.at_level(logging.WARNING, logger="robot_driver.mavlink"):
            base.estop()
        assert ls.t - t0 < 0.05 and not ls.rover.armed  # the answer's round trip, not an ack timeout
        commands = [(m.command, m.param1, m.param2, m.confirmation) for _, m in ls.sent(t0, "COMMAND_LONG")]
        assert commands == [(CMD_ARM_DISARM, 0.0, FORCE_DISARM, 0)]
        assert caplog.messages == [f"MAVLink {ls.url}: e-stop, disarming"]
        assert base.status.motors_enabled is False and base.status.faults == ("e-stop: disarmed",)


def test_while_not_ready_every_setpoint_is_zero_and_outside_guided_there_is_none(lockstep):
    ls = lockstep()
    with ls.connected() as base:
        ls.drive(base, 1.0, u1=0.4)
        base.estop()
        t0 = ls.t
        ls.drive(base, t0 + 0.5, u1=0.4)  # the loop still commands 0.4 m/s
        sps = [m for _, m in ls.sent(t0, "SET_POSITION_TARGET_LOCAL_NED")]
        assert len(sps) >= 5 and all((m.vx, m.vy, m.yaw_rate) == (0.0, 0.0, 0.0) for m in sps)
        ls.at(t0 + 0.55, lambda: ls.rover.pilot_set_mode(HOLD))
        ls.drive(base, t0 + 0.6, u1=0.4)
        t1 = ls.t
        ls.drive(base, t1 + 0.5, u1=0.4)
        assert base.mode == "HOLD" and ls.sent(t1, "SET_POSITION_TARGET_LOCAL_NED") == []


def test_a_silent_vehicle_is_lost_after_link_timeout_logged_once_and_poll_raises_naming_the_link(lockstep,
                                                                                                 caplog):
    ls = lockstep()
    base = ls.base(link_timeout=2.5)
    base.connect(timeout=5.0)
    ls.drive(base, 1.5)
    ls.alive = False
    last_hb = ls.received(kind="HEARTBEAT")[-1][0]
    with caplog.at_level(logging.INFO, logger="robot_driver.mavlink"), pytest.raises(BaseDisconnected) as e:
        while True:
            base.send_velocity(0.2, 0.0)
            base.poll(0.05)
    assert str(e.value) == f"MAVLink vehicle on {ls.url}: no heartbeat for more than 2.5 s"
    assert last_hb + 2.5 < ls.t <= last_hb + 2.5 + 0.05 + 1e-6
    with caplog.at_level(logging.INFO, logger="robot_driver.mavlink"), pytest.raises(BaseDisconnected):
        base.poll(0.05)
    assert [r.getMessage() for r in caplog.records if "heartbeat" in r.getMessage()] == [
        f"MAVLink {ls.url}: no vehicle heartbeat for 2.5 s"]
    st = base.status
    assert not st.connected and not st.ready
    assert st.faults == (f"no heartbeat from the vehicle for more than 2.5 s on {ls.url}",)
    # the vehicle is back: so is the link (the fault latched by the loss is the driver's to clear)
    ls.alive = True
    with caplog.at_level(logging.INFO, logger="robot_driver.mavlink"):
        base.poll(1.2)
    assert base.status.connected and f"MAVLink {ls.url}: vehicle heartbeat back" in caplog.messages
    base.close()


def test_close_after_losing_the_vehicle_sends_one_disarm_without_waiting(lockstep):
    ls = lockstep()
    base = ls.base(link_timeout=2.5)
    base.connect(timeout=5.0)
    ls.drive(base, 1.0)
    ls.alive = False
    with pytest.raises(BaseDisconnected):
        ls.drive(base, 5.0)
    t0 = ls.t
    base.close()
    assert ls.t == t0  # no wait for an answer that cannot come
    commands = [(m.command, m.param1, m.param2) for _, m in ls.sent(t0, "COMMAND_LONG")]
    assert commands == [(CMD_ARM_DISARM, 0.0, 0.0)]
    assert not base.status.connected
    base.close()  # twice is fine: nothing more is sent
    assert len(ls.sent(t0, "COMMAND_LONG")) == 1


def test_a_resume_that_ran_out_of_time_disarms_the_vehicle_its_late_arm_armed(lockstep, caplog):
    """resume()'s ARM went out, its answer came after the deadline: resume() disarms after it (never
    leaves the vehicle armed by us), keeps a fault saying so, and close() has nothing left to undo."""
    ls = lockstep(latency=0.001, stream_rates={0: 20.0})
    base = ls.base()
    base.connect(timeout=5.0)
    base.estop()
    ls.sched.run_until(ls.sched.t_ns + to_ns(0.2))
    base.poll(0.0)
    t_resume = ls.t
    with pytest.raises(BaseError, match="not armed in GUIDED within 0.001 s"):
        base.resume(timeout=1e-4)
    base.poll(0.1)
    assert not ls.rover.armed and not base.status.ready
    assert ls.rover.arm_events and ls.rover.arm_events[-1][0] >= t_resume  # it armed late; disarmed since
    sent = [(m.param1, m.param2) for _, m in ls.sent(t_resume, "COMMAND_LONG") if m.command == CMD_ARM_DISARM]
    assert sent == [(1.0, 0.0), (0.0, 0.0)]  # the ARM, then the disarm after it
    assert len(base.status.faults) == 1 and base.status.faults[0].startswith(
        "resume failed: MAVLink vehicle on ")
    t0 = ls.t
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="robot_driver.mavlink"):
        base.close()
    assert not ls.rover.armed
    assert [m for _, m in ls.sent(t0, "COMMAND_LONG") if m.command == CMD_ARM_DISARM] == []


def test_close_leaves_a_vehicle_armed_by_someone_else_or_in_another_mode_as_it_is_and_says_so(lockstep,
                                                                                               caplog):
    ls = lockstep()
    ls.rover.armed, ls.rover.mode = True, GUIDED  # armed in GUIDED by someone else (at its transmitter)
    checker = ls.base()
    assert checker.check_armable(timeout=5.0).armed
    t0 = ls.t
    with caplog.at_level(logging.INFO, logger="robot_driver.mavlink"):
        checker.close()
    assert ls.rover.armed and ls.sent(t0, "COMMAND_LONG") == []
    assert caplog.messages == [
        f"MAVLink {ls.url}: closing; the vehicle is armed in GUIDED by someone else: left as it is"]
    caplog.clear()
    ls2 = lockstep()
    base = ls2.base()
    base.connect(timeout=5.0)
    ls2.at(1.0, lambda: ls2.rover.pilot_set_mode(HOLD))
    ls2.drive(base, 1.5)
    t0 = ls2.t
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="robot_driver.mavlink"):
        base.close()
    assert ls2.rover.armed and ls2.sent(t0, "COMMAND_LONG") == []
    assert caplog.messages == [f"MAVLink {ls2.url}: closing; the vehicle is armed in HOLD, not GUIDED: left "
                               "to whoever switched it (not disarmed)"]


@pytest.mark.parametrize("bad", [0.0, -1.0, float("inf"), float("nan")],
                         ids=["zero", "negative", "inf", "nan"])
def test_connect_refuses_an_arm_timeout_that_is_not_a_finite_positive_number_before_opening_the_link(lockstep,
                                                                                                    bad):
    ls = lockstep()
    base = ls.base()
    assert _refused(lambda: base.connect(timeout=5.0, arm_timeout=bad)) == (
        f"arm_timeout must be a finite number of seconds > 0, got {bad!r}")
    assert ls.up == [] and not base.status.connected
    base.connect(timeout=5.0, arm_timeout=0.5)  # any positive number: half a second is enough here
    base.close()


def test_connect_reports_its_phases_returns_the_vehicles_info_and_ends_at_a_standstill(lockstep, caplog):
    ls = lockstep(ready_delay=0.5)
    base = ls.base(arm_retry_period=0.2)
    progress: list[ConnectProgress] = []
    with caplog.at_level(logging.WARNING, logger="robot_driver.mavlink"):
        info = base.connect(timeout=4.0, arm_timeout=3.0, on_progress=progress.append)
    try:
        assert caplog.messages == []  # no warning: the link was never lost, nothing left GUIDED
        assert info == base.info == BaseInfo("mavlink", "sys1", "GROUND_ROVER", "ARDUPILOTMEGA", "4.7.0")
        phases = [p.phase for p in progress]
        assert phases[:4] == ["link", "vehicle found", "telemetry", "mode GUIDED"]
        assert phases[-2:] == ["pre-arm wait", "armed"]
        last = progress[-1]
        assert (last.phase, last.budget, last.detail) == ("armed", 4.0, "GUIDED, armed")
        assert last.elapsed == last.waited == pytest.approx(ls.t)  # the link phases' budget began at 0 s
        assert all(p.budget == 3.0 for p in progress if p.phase in ("mode GUIDED", "pre-arm wait"))
        assert all(p.budget == 4.0 for p in progress if p.phase in ("link", "vehicle found", "telemetry"))
        sps = [m for _, m in ls.sent(0.0, "SET_POSITION_TARGET_LOCAL_NED")]
        assert len(sps) == 1 and (sps[0].vx, sps[0].yaw_rate) == (0.0, 0.0)  # connect()'s own, zero
        assert base.status.ready and ls.rover.armed
    finally:
        base.close()


def test_connect_does_not_take_over_a_vehicle_armed_in_another_mode(lockstep):
    ls = lockstep()
    ls.rover.armed = True  # armed in MANUAL by its pilot
    base = ls.base()
    assert _refused(lambda: base.connect(timeout=5.0)) == (
        f"MAVLink vehicle on {ls.url} is armed in MANUAL: someone else is driving it; disarm it (or switch "
        "it to GUIDED) first")
    assert ls.rover.armed and ls.rover.mode == MANUAL
    commands = [m.command for _, m in ls.sent(0.0, "COMMAND_LONG")]
    assert CMD_SET_MODE not in commands and CMD_ARM_DISARM not in commands
    assert not base.status.connected


def test_an_exception_of_the_progress_callback_ends_the_connect_disarming_what_it_armed(lockstep):
    ls = lockstep()
    base = ls.base()

    def stop_at_armed(p: ConnectProgress) -> None:
        if p.phase == "armed":
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        base.connect(timeout=5.0, on_progress=stop_at_armed)
    assert not ls.rover.armed and ls.rover.arm_disarms()[-1] == (0.0, 0.0)
    assert not base.status.connected and not base.status.ready


def test_each_fault_of_the_vehicle_is_latched_and_logged_once_however_often_it_happens(lockstep, caplog):
    ls = lockstep(stream_rates={0: 20.0})
    with ls.connected() as base:
        for t, mode in ((1.0, HOLD), (1.5, GUIDED), (2.0, HOLD), (2.5, GUIDED)):
            ls.at(t, lambda mode=mode: ls.rover.pilot_set_mode(mode))
        ls.at(3.0, lambda: ls.rover.set_stop_button(True))
        ls.at(3.2, lambda: setattr(ls.rover, "armed", True))  # armed again at its transmitter
        ls.at(3.4, lambda: ls.rover.set_stop_button(True))
        ls.at(3.6, lambda: ls.rover.pilot_set_mode(HOLD))
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="robot_driver.mavlink"):
            ls.drive(base, 4.0)
        assert base.status.faults == (LEFT, "vehicle disarmed")
        assert caplog.messages == [f"MAVLink {ls.url}: {LEFT}", f"MAVLink {ls.url}: vehicle disarmed"]


def test_leaving_guided_while_disarmed_after_an_estop_is_latched_as_disarmed(lockstep):
    ls = lockstep()
    with ls.connected() as base:
        ls.drive(base, 1.0)
        base.estop()
        ls.at(1.5, lambda: ls.rover.pilot_set_mode(HOLD))
        ls.drive(base, 2.0)
        assert base.status.faults == (
            "e-stop: disarmed",
            "vehicle left GUIDED while disarmed: now HOLD (the pilot's switch or a failsafe); setpoints "
            "stopped, not taking it back")
        assert base.status.mode == "HOLD" and base.status.motors_enabled is False


def test_poll_says_whether_new_odometry_arrived(lockstep):
    ls = lockstep()
    with ls.connected() as base:
        assert base.poll(0.3) is True  # LOCAL_POSITION_NED and ATTITUDE at 10 Hz
        ls.alive = False
        base.poll(0.05)  # what was on its way
        assert base.poll(0.3) is False


def test_connect_waits_ten_seconds_for_a_vehicle_by_default_and_its_arm_timeout_is_the_bases(lockstep):
    ls = lockstep()
    ls.alive = False  # nobody there
    base = ls.base()
    assert _refused(base.connect) == (
        f"no MAVLink vehicle heartbeat on {ls.url}: received nothing (is the vehicle on, the link URL "
        "right?)")
    assert 10.0 <= ls.t < 10.05
    ls2 = lockstep(ready_delay=1000.0)
    msg = _refused(ls2.base(arm_timeout=1.5).connect)
    assert "not armed in GUIDED within 1.5 s of pre-arm wait" in msg


class _RacingPort(DatagramPort):
    """A lockstep link on which what the vehicle sends from its first heartbeat in a mode other than GUIDED
    on (once the driver has seen GUIDED) reaches the driver only just after its next read that found
    nothing: between that read and what the driver does next (the heartbeat of a mode change that arrives
    while the driver decides to send ARM)."""

    def __init__(self, url: str) -> None:
        super().__init__(url)
        from pymavlink.dialects.v20 import ardupilotmega

        self._mav = ardupilotmega.MAVLink(None)
        self.seen_guided = False
        self.held: list[bytes] | None = None  #: None: not holding (yet); then what is held back
        self.released_at: float | None = None
        self._empty = False

    def read(self, timeout: float) -> bytes:
        if self.held is not None and self.released_at is None:
            if self._empty and timeout == 0.0:
                self.released_at = self._line.scheduler.t
                return b"".join(self.held)
            data = super().read(timeout)
            if data:
                self.held.append(data)
            self._empty = timeout == 0.0  # the driver found nothing (a drain, at the end of a wait)
            return b""
        data = super().read(timeout)
        if self.held is None and self.released_at is None and data:
            for m in self._mav.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                    if m.custom_mode == GUIDED:
                        self.seen_guided = True
                    elif self.seen_guided:
                        self.held = [data]
                        self._empty = False
                        return b""
        return data


def test_an_arm_is_not_sent_when_a_heartbeat_of_another_mode_arrived_just_before_it(lockstep, monkeypatch):
    """GUIDED was accepted during the boot; the boot's end puts the vehicle in MANUAL, where it already
    arms, and its heartbeat arrives just as the driver is about to send its next ARM: the driver reads it
    first, sends no ARM, asks for GUIDED again, and arms in GUIDED only."""
    ports: list[_RacingPort] = []

    def racing(url: str) -> _RacingPort:
        ports.append(_RacingPort(url.replace("lockrace://", "lockstep://")))
        return ports[-1]

    monkeypatch.setitem(LINK_SCHEMES, "lockrace", racing)
    ls = lockstep(boot=RoverBoot(initialising_s=0.5, manual_arm_s=0.6, prearm_s=3.0, prearm_report_s=30.0))
    base = MavlinkBase(ls.url.replace("lockstep://", "lockrace://"), clock=ls.sched)
    base.connect(timeout=5.0, arm_timeout=8.0)
    try:
        [port] = ports
        assert port.released_at is not None  # the race happened
        arms = ls.rover.arm_disarms(since=port.released_at - 0.01)
        assert arms and ls.rover.arm_events and all(mode == GUIDED for _, mode in ls.rover.arm_events)
        assert base.status.ready and ls.rover.mode == GUIDED
    finally:
        base.close()


MAV_RESULT_UNSUPPORTED = 3


@pytest.mark.parametrize(("answer", "name"),
                         [(MAV_RESULT_DENIED, "DENIED"), (MAV_RESULT_UNSUPPORTED, "UNSUPPORTED")],
                         ids=["denied", "unsupported"])
def test_guided_refused_three_times_in_a_row_is_given_up_naming_the_answer(lockstep, answer, name):
    ls = lockstep(ready_delay=1000.0)
    ls.rover.guided_answers = [answer] * 10
    msg = _refused(lambda: ls.base().connect(timeout=5.0, arm_timeout=20.0))
    assert msg == f"MAVLink vehicle on {ls.url} refuses GUIDED: answered {name} 3 times in a row (now MANUAL)"
    asked = [(t, prm[:2]) for t, cmd, prm in ls.rover.commands if cmd == CMD_SET_MODE]
    assert [p for _, p in asked] == [(1.0, GUIDED)] * 3
    gaps = [b - a for (a, _), (b, _) in zip(asked, asked[1:], strict=False)]
    assert gaps == [pytest.approx(1.0, abs=0.03)] * 2  # mode_retry_period
    assert [m.confirmation for _, m in ls.sent(0.0, "COMMAND_LONG") if m.command == CMD_SET_MODE] == [0, 1, 2]
    assert ls.rover.arm_disarms() == []


def test_refusals_of_guided_count_only_in_a_row_and_not_while_the_vehicle_initialises(lockstep):
    # two refusals, another answer, two more: never three in a row
    ls = lockstep()
    ls.rover.guided_answers = [MAV_RESULT_DENIED, MAV_RESULT_DENIED, MAV_RESULT_FAILED, MAV_RESULT_DENIED,
                               MAV_RESULT_DENIED]
    base = ls.base()
    base.connect(timeout=5.0, arm_timeout=10.0)
    base.close()
    assert ls.rover.guided_answers == [] and ls.rover.arm_events[-1][1] == GUIDED
    # requests for GUIDED that are not answered at all: asked again every mode_retry_period
    ls = lockstep()
    ls.rover.guided_answers = [None, None]
    base = ls.base()
    base.connect(timeout=5.0, arm_timeout=10.0)
    base.close()
    asked = [t for t, cmd, prm in ls.rover.commands if cmd == CMD_SET_MODE and prm[1] == GUIDED]
    assert len(asked) == 3 and asked[2] - asked[0] == pytest.approx(2.0, abs=0.05)
    assert ls.rover.guided_answers == [] and ls.rover.arm_events[-1][1] == GUIDED
    # four refusals while the vehicle is still INITIALISING (its boot's own mode) do not count
    ls = lockstep(boot=RoverBoot(initialising_s=3.5, manual_arm_s=3.5, prearm_s=3.5, prearm_report_s=30.0))
    ls.rover.guided_answers = [MAV_RESULT_DENIED] * 4
    base = ls.base()
    base.connect(timeout=5.0, arm_timeout=10.0)
    base.close()
    assert ls.rover.guided_answers == [] and ls.rover.arm_events[-1][1] == GUIDED


def test_a_vehicle_armed_by_someone_else_before_any_arm_of_ours_is_not_taken_over_nor_disarmed(lockstep):
    ls = lockstep(ready_delay=1000.0)
    ls.rover.refuse_guided = True  # still in MANUAL when its pilot arms it
    ls.at(1.5, lambda: setattr(ls.rover, "armed", True))
    msg = _refused(lambda: ls.base().connect(timeout=5.0, arm_timeout=10.0))
    assert msg == (f"MAVLink vehicle on {ls.url} was armed in MANUAL by someone else while the driver waited "
                   "to arm it in GUIDED: not taking it over")
    assert 1.5 < ls.t < 2.6 and ls.rover.armed and ls.rover.arm_disarms() == []


def test_an_accepted_arm_asks_for_a_heartbeat_at_once_and_the_retries_count_the_refusals(lockstep):
    ls = lockstep(ready_delay=1.0)
    base = ls.base(arm_retry_period=0.3)
    base.connect(timeout=5.0, arm_timeout=5.0)
    try:
        sent = [(t, m) for t, m in ls.sent(0.0, "COMMAND_LONG") if m.command in (CMD_ARM_DISARM, 512)]
        arms = [(t, m) for t, m in sent if m.command == CMD_ARM_DISARM]
        # refused until the vehicle was ready, each retry's confirmation counting the refusals
        assert len(arms) >= 3 and [m.confirmation for _, m in arms] == list(range(len(arms)))
        assert all((m.param1, m.param2) == (1.0, 0.0) for _, m in arms)
        # the accepted one: a HEARTBEAT asked for on its answer (MAV_CMD_REQUEST_MESSAGE 0)
        [(t_req, _)] = [(t, m) for t, m in sent if m.command == 512 and m.param1 == 0.0]
        assert 0.0 < t_req - arms[-1][0] <= 0.021  # within the wait slice that brought the answer
    finally:
        base.close()


def test_once_the_vehicle_reports_its_checks_passing_the_arm_is_retried_within_a_quarter_second(lockstep):
    """Refused while not ready, an ARM every arm_retry_period (1 s); the vehicle ready at 2.25 s (its
    SYS_STATUS pre-arm bit): the next ARM goes 0.25 s after the last refusal, not a second."""
    ls = lockstep(boot=RoverBoot(initialising_s=0.0, manual_arm_s=0.0, prearm_s=2.25, prearm_report_s=30.0))
    base = ls.base()
    base.connect(timeout=5.0, arm_timeout=10.0)
    try:
        arms = [t for t, cmd, prm in ls.rover.commands if cmd == CMD_ARM_DISARM and prm[0] == 1.0]
        assert [b - a for a, b in zip(arms, arms[1:], strict=False)] == [
            pytest.approx(1.0, abs=0.03), pytest.approx(1.0, abs=0.03), pytest.approx(0.25, abs=0.03)]
        assert [mode for _, mode in ls.rover.arm_events] == [GUIDED] and ls.rover.arm_events[0][0] < 2.5
    finally:
        base.close()


def test_an_accepted_arm_is_not_repeated_while_the_heartbeat_showing_it_armed_is_on_its_way(lockstep):
    ls = lockstep()
    ls.rover.heartbeat_on_request = False  # armed shows in its next heartbeat, up to a second later
    base = ls.base(arm_retry_period=0.2)
    base.connect(timeout=5.0, arm_timeout=5.0)
    try:
        assert ls.rover.arm_disarms() == [(1.0, 0.0)] and len(ls.rover.arm_events) == 1
        assert base.status.ready
    finally:
        base.close()


def test_the_pre_arm_wait_is_reported_on_entering_it_and_once_a_second_with_the_vehicles_state(lockstep):
    ls = lockstep(ready_delay=1000.0)
    progress: list[ConnectProgress] = []
    with pytest.raises(BaseError):
        ls.base().connect(timeout=5.0, arm_timeout=3.5, on_progress=progress.append)
    waits = [p for p in progress if p.phase == "pre-arm wait"]
    assert [round(p.waited, 1) for p in waits] == [pytest.approx(w, abs=0.15) for w in (0.0, 1.0, 2.0, 3.0)]
    gaps = [b.waited - a.waited for a, b in zip(waits, waits[1:], strict=False)]
    assert all(1.0 <= g <= 1.03 for g in gaps)  # once a second
    assert all(p.budget == 3.5 for p in waits)
    assert waits[-1].detail == (
        "GUIDED, disarmed | pre-arm checks failing | vehicle says: AHRS: waiting for home; Gyros "
        "inconsistent; Accels inconsistent | EKF: attitude, velocity; no horizontal position "
        "(constant-position mode) | GPS: no fix, 0 satellites")
    assert [p.phase for p in progress if p.phase == "mode GUIDED"] == ["mode GUIDED"]
    assert next(p for p in progress if p.phase == "mode GUIDED").detail.startswith("MANUAL, disarmed | ")


def test_the_confirmation_of_a_retried_command_counts_up_to_255_and_stays_there(lockstep):
    """MAVLink's confirmation is one byte: the 257th request for GUIDED, and the 257th ARM, say 255."""
    ls = lockstep(ready_delay=1000.0)
    ls.rover.refuse_guided = True
    base = ls.base(mode_retry_period=0.01)
    with pytest.raises(BaseError, match="no arming attempt"):
        base.connect(timeout=5.0, arm_timeout=6.5)  # a request every 20 ms
    modes = [m.confirmation for _, m in ls.sent(0.0, "COMMAND_LONG") if m.command == CMD_SET_MODE]
    assert len(modes) > 260 and modes[:256] == list(range(256)) and set(modes[256:]) == {255}
    ls = lockstep()
    ls.rover.refuse_arm = True
    base = ls.base(arm_retry_period=0.01, ack_timeout=0.005)
    with pytest.raises(BaseError, match="arming attempts"):
        base.connect(timeout=5.0, arm_timeout=6.5)
    arms = [m.confirmation for _, m in ls.sent(0.0, "COMMAND_LONG") if m.command == CMD_ARM_DISARM]
    assert len(arms) > 260 and arms[:256] == list(range(256)) and set(arms[256:]) == {255}


def test_the_pre_arm_wait_gives_up_at_a_clock_reading_exactly_on_its_deadline(lockstep):
    """With this budget one of the wait's clock readings falls exactly on its deadline (simulated time in
    whole ns): it gives up there, and does not go round again with no time left to wait."""
    ls = lockstep(ready_delay=1000.0)
    msg = _refused(lambda: ls.base().connect(timeout=5.0, arm_timeout=1.03))
    assert "not armed in GUIDED within 1.03 s of pre-arm wait" in msg
    assert ls.t < 1.5


class _CountingPort(DatagramPort):
    """A lockstep link that counts how often the driver closed it."""

    opened: list[_CountingPort] = []

    def __init__(self, url: str) -> None:
        super().__init__(url.replace("lockcount://", "lockstep://"))
        self.closes = 0
        _CountingPort.opened.append(self)

    def close(self) -> None:
        self.closes += 1


def test_close_and_a_failed_connect_release_the_link_once(lockstep, monkeypatch):
    monkeypatch.setitem(LINK_SCHEMES, "lockcount", _CountingPort)
    monkeypatch.setattr(_CountingPort, "opened", [])
    ls = lockstep()
    base = MavlinkBase(ls.url.replace("lockstep://", "lockcount://"), clock=ls.sched)
    base.connect(timeout=5.0)
    base.close()
    base.close()
    ls.alive = False
    with pytest.raises(BaseError, match="no MAVLink vehicle heartbeat"):
        base.connect(timeout=1.0)
    assert [p.closes for p in _CountingPort.opened] == [1, 1]
    with pytest.raises(BaseError, match="not connected"):
        base.send_velocity(0.0, 0.0)


def test_a_vehicle_heard_only_after_a_while_is_no_lost_link_nor_a_warning(lockstep, caplog):
    ls = lockstep()
    ls.alive = False
    ls.at(0.5, lambda: setattr(ls, "alive", True))  # switched on while the driver already listens
    base = ls.base()
    with caplog.at_level(logging.INFO, logger="robot_driver.mavlink"):
        base.connect(timeout=5.0)
    try:
        assert base.status.ready and base.status.faults == ()
        assert not [r for r in caplog.records if "heartbeat" in r.getMessage()]
    finally:
        base.close()
