"""Security of a run on one machine: the bus on loopback, run ids that keep runs apart, replayed
commands refused, no configuration value reaching a shell, and the MAVLink signing key never written
to a log, a report or a process's output.

The driver here is the real driver process (``python -m omniservo.nodes.driver_node``) on a real
pseudo-terminal / UDP socket to sim_hw's fakes; the bus sessions are real zenoh sessions on 127.0.0.1.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest
from waits import until

from omniservo import messages as M
from omniservo.bus import free_port, open_bus
from omniservo.recorder import Recorder, read_log
from sim_hw.fake_pioneer import FakePioneer
from sim_hw.fake_rover import FakeRover
from sim_hw.world import DiffDriveWorld, WorldConfig

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("omniservo", "vision", "controller", "robot_driver", "sim_hw", "benchmarks")


# ------------------------------------------------------------------------------------ no shell


FORBIDDEN_CALLS = {
    "os.system", "os.popen", "os.execl", "os.execlp", "os.spawnl", "pickle.load", "pickle.loads", "yaml.load",
    "yaml.unsafe_load", "yaml.full_load", "marshal.loads", "subprocess.getoutput",
    "subprocess.getstatusoutput", "asyncio.create_subprocess_shell",
}


def _python_files() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def unsafe_constructs(source: str, name: str = "<sample>") -> list[str]:
    """``file:line: what`` for each construct that could hand a string to a shell or an interpreter."""
    found = []
    for node in ast.walk(ast.parse(source, filename=name)):
        where = f"{name}:{getattr(node, 'lineno', '?')}"
        if isinstance(node, ast.keyword) and node.arg == "shell":
            if not (isinstance(node.value, ast.Constant) and node.value.value is False):
                found.append(f"{where}: shell=")
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            dotted = f"{node.value.id}.{node.attr}"
            if dotted in FORBIDDEN_CALLS:
                found.append(f"{where}: {dotted}")
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            if node.func.id in ("eval", "exec", "compile", "__import__"):
                found.append(f"{where}: {node.func.id}()")
        elif isinstance(node, ast.ImportFrom):
            names = {a.name for a in node.names}
            if node.module in ("pickle", "marshal", "shelve") or any(
                f"{node.module}.{n}" in FORBIDDEN_CALLS for n in names
            ):
                found.append(f"{where}: from {node.module} import {', '.join(sorted(names))}")
    return found


def test_no_configuration_value_can_reach_a_shell():
    """No ``shell=True``, ``os.system``, ``os.popen``, ``eval``/``exec``, pickle or unsafe YAML in the
    project's code: processes are started with argument lists, files are parsed by safe loaders."""
    files = _python_files()
    assert len(files) > 30
    found = [f for p in files for f in unsafe_constructs(p.read_text(), str(p.relative_to(ROOT)))]
    assert found == []


def test_the_scan_is_not_blind():
    sample = (
        "import os, subprocess, asyncio\nfrom os import system\nos.system('x')\nos.popen('x')\n"
        "subprocess.run('x', shell=True)\nsubprocess.run(['x'], shell=False)\neval('1')\n"
        "asyncio.create_subprocess_shell('x')\nimport yaml\nyaml.load('a')\nyaml.safe_load('a')\n"
    )
    found = unsafe_constructs(sample)
    assert sorted(f.split(": ", 1)[1] for f in found) == sorted([
        "from os import system", "os.system", "os.popen", "shell=", "eval()",
        "asyncio.create_subprocess_shell", "yaml.load",
    ])


# ------------------------------------------------------------------------------------ loopback


def _listening(pid: int) -> list[tuple[str, int]]:
    return [
        (c.laddr.ip, c.laddr.port)
        for c in psutil.Process(pid).net_connections(kind="inet")
        if c.status == psutil.CONN_LISTEN
    ]


def test_a_default_bus_listens_on_loopback_only():
    before = set(_listening(os.getpid()))
    bus = open_bus("loopback-check")
    try:
        time.sleep(0.2)
        new = set(_listening(os.getpid())) - before
        assert new, "the bus session listens somewhere"
        assert all(ip == "127.0.0.1" for ip, _ in new), new
    finally:
        bus.close()


# ------------------------------------------------------------------------------ the driver process


def _world() -> DiffDriveWorld:
    return DiffDriveWorld(WorldConfig(slip_std=0.0, encoder_noise_std=0.0))


class DriverProcess:
    """The real driver node on run ``run_id``, connected to a bus endpoint; its output kept."""

    def __init__(self, run_id: str, endpoint: str, base: str, port: str, env: dict | None = None) -> None:
        e = {k: v for k, v in os.environ.items() if k != "OMNISERVO_LAUNCHED"}
        e.update(env or {})
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "omniservo.nodes.driver_node", "--run-id", run_id, "--connect", endpoint,
             "--base", base, "--port", port, "--cmd-timeout", "0.5"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=e, cwd=str(ROOT),
        )
        self.output = b""

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            out, _ = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        self.output = out
        return self.proc.returncode


@pytest.mark.slow
@pytest.mark.sil
def test_a_second_run_on_the_machine_cannot_command_this_runs_driver():
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    world = _world()
    with FakePioneer(world, "p3dx", pty=True, log=lambda m: None) as fp:
        ours = open_bus("run-a", listen=[ep])
        other = open_bus("run-b", connect=[ep])
        statuses: list[M.BaseStatus] = []
        ours.subscribe_messages("base/status", lambda _t, m: statuses.append(m))
        drv = DriverProcess("run-a", ep, "pioneer3dx", fp.pty_path)
        try:
            assert until(lambda: any(s.ready for s in statuses), 20.0), "driver never became ready"
            assert other.wait_for_peers(1, 5.0)
            driver_pid = drv.proc.pid
            assert all(ip == "127.0.0.1" for ip, _ in _listening(driver_pid))

            def max_target(seconds: float, publish) -> float:
                peak = 0.0
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    publish()
                    peak = max(peak, abs(world.target_velocity[0]), abs(world.target_velocity[1]))
                    time.sleep(0.05)
                return peak

            # another run id, same machine, same bus endpoint, the same topic name
            assert max_target(1.5, lambda: other.send("controller/cmd_vel", M.VelocityCommand, u1=0.3)) == 0
            # this run's key, but a replayed (old) command: refused by its stamp
            old = M.now_ns() - 10_000_000_000
            assert max_target(1.0, lambda: ours.send("controller/cmd_vel", M.VelocityCommand, stamp=old,
                                                     u1=0.3, u2=0.0)) == 0
            # another run's e-stop does not reach this driver either
            other.send("estop", M.EStop, engage=True, source="run-b", reason="not yours")
            # this run, fresh commands: it drives (the checks above are not blind)
            assert max_target(1.0, lambda: ours.send("controller/cmd_vel", M.VelocityCommand, u1=0.2)) > 0.1
            assert not any(s.state == "estop" for s in statuses)
            t0 = time.monotonic()
            assert until(lambda: world.target_velocity == (0.0, 0.0), 2.0)  # commands stop: cmd_timeout
            assert time.monotonic() - t0 < 0.5 + 0.3
        finally:
            code = drv.stop()
            ours.close()
            other.close()
        assert code == 0, drv.output.decode(errors="replace")[-2000:]
        assert not fp.motors_enabled  # SIGTERM: zero, ENABLE 0, CLOSE before exit


@pytest.mark.slow
@pytest.mark.sil
def test_the_signing_key_never_reaches_the_log_the_report_or_the_output(tmp_path):
    key = bytes(range(0xA0, 0xC0))
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    world = _world()
    with FakeRover(world, udp_port=0, ready_delay=0.0, signing_key=key, log=lambda m: None) as rover:
        bus = open_bus("signed-run", listen=[ep])
        rec = Recorder(bus, tmp_path / "run.mcap", metadata={"base": "mavlink"}, flush_period=0.2,
                       attachments={"base.yaml": ROOT / "config/bases/ardurover.yaml"})
        statuses: list[M.BaseStatus] = []
        bus.subscribe_messages("base/status", lambda _t, m: statuses.append(m))
        drv = DriverProcess("signed-run", ep, "ardurover", f"udpout:127.0.0.1:{rover.udp_port}",
                            env={"OMNISERVO_MAVLINK_KEY": key.hex()})
        try:
            assert until(lambda: any(s.ready for s in statuses), 25.0), "driver never became ready"
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                bus.send("controller/cmd_vel", M.VelocityCommand, u1=0.2, u2=0.1)
                time.sleep(0.05)
            assert rover.status()["frames"] > 10 and rover.status()["rx_errors"] == 0  # every frame signed
            moved = world.true_pose
        finally:
            code = drv.stop()
            time.sleep(0.3)
            rec.stop()
            bus.close()
    assert code == 0
    assert abs(moved[0] - world.config.start_pose[0]) + abs(moved[1] - world.config.start_pose[1]) > 0.01
    log = read_log(tmp_path / "run.mcap")
    assert log.topic("base/status") and log.topic("log")
    from omniservo.report import make_report

    report_dir = tmp_path / "report"
    try:
        make_report(tmp_path / "run.mcap", report_dir)
    except Exception:  # a log without controller or ground truth may not give figures; files are grepped
        pass
    blobs = [(tmp_path / "run.mcap").read_bytes(), drv.output]
    blobs += [p.read_bytes() for p in report_dir.rglob("*") if p.is_file()]
    blobs += [p.read_bytes() for p in tmp_path.rglob("*.log")]
    for forbidden in (key, key.hex().encode(), key.hex().upper().encode()):
        assert not any(forbidden in b for b in blobs)
    # and the MCAP's messages decoded to text (log lines, status faults) do not carry it either
    text = " ".join(str(m.decode()) for m in log.messages if m.topic in ("log", "base/status"))
    assert key.hex() not in text.lower()


def test_a_malformed_bus_envelope_is_refused_with_the_bus_error():
    """Bytes from anyone on the bus: an attachment that is not ours is a MessageError, nothing else."""
    for att in (b"", b"\x00" * 7, b"\x00" * 16 + b"\xff\xfe"):
        with pytest.raises(M.MessageError, match="bus envelope"):
            M.parse_envelope(att)
    assert M.parse_envelope(b"\x01" + b"\x00" * 7 + b"\x02" + b"\x00" * 7 + b"Odometry") == (1, 2, "Odometry")


def test_bus_callbacks_survive_foreign_publishers():
    """A publisher outside the project (no envelope, wrong envelope, garbage payload) on this run's keys:
    the subscriber's callback sees only our samples and the session keeps working."""
    import zenoh

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    ours = open_bus("run-c", listen=[ep])
    got: list[M.Message] = []
    lock = threading.Lock()

    def cb(_t, m):
        with lock:
            got.append(m)

    ours.subscribe_messages("controller/cmd_vel", cb)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", f'["{ep}"]')
    raw = zenoh.open(conf)
    try:
        assert ours.wait_for_peers(1, 5.0)
        time.sleep(0.3)
        k = "omniservo/run-c/controller/cmd_vel"
        raw.put(k, b"\x00" * 40)  # no attachment
        raw.put(k, b"\x00" * 40, attachment=b"\x00" * 16 + b"\xff\xfe\xfd")  # type name not UTF-8
        raw.put(k, b"\x01\x02", attachment=b"\x00" * 16 + b"VelocityCommand")  # payload too short
        raw.put(k, b"\x00" * 40, attachment=b"\x00" * 16 + b"NoSuchType")
        time.sleep(0.3)
        good = ours.send("controller/cmd_vel", M.VelocityCommand, u1=0.1, u2=0.0)
        assert until(lambda: len(got) >= 1, 3.0)
        with lock:
            assert got == [good]
    finally:
        raw.close()
        ours.close()
