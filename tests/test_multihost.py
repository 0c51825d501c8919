"""Runs across machines, the launch file and the bad input around it, through the commands. Hosts here are
loopback addresses of this machine (127.0.0.2, 127.0.0.3: their own routers and ports, no namespace
needed); tests/test_netns.py has the real links. Every bad input is one line naming the host, the file or
the field, and nothing is started (no driver log, no run folder)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from omniservo.bus import free_port
from omniservo.certs import make_certs

ROOT = Path(__file__).resolve().parent.parent
H2 = "hosts:\n  robot: 127.0.0.2\n  station: 127.0.0.3\n"
NODES = ("nodes:\n  driver: {host: robot}\n  camera: {host: robot}\n  vision: {host: robot}\n"
         "  recorder: {host: robot}\n  controller: {host: station}\n")


def omniservo(*args, cwd=ROOT, timeout=120):
    return subprocess.run([sys.executable, "-m", "omniservo", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    make_certs(d, [("robot", ["127.0.0.2"]), ("station", ["127.0.0.3"])])
    return d


def _launch(tmp_path: Path, certs: Path, hosts: str = H2, nodes: str = NODES, extra: str = "") -> Path:
    f = tmp_path / "two.yaml"
    f.write_text(f"sim: close_start\ntimeout: 60\nout: runs\n{hosts}{nodes}bus:\n  certs: {certs}\n"
                 f"  port: {free_port()}\n  wait: 4\n{extra}")
    return f


@pytest.mark.parametrize(
    "hosts, nodes, message",
    [
        ("hosts:\n  robot: 127.0.0.2\n  robot: 127.0.0.3\n", NODES,
         "line 6, column 3: field 'robot' given twice (first at line 5)"),
        ("hosts:\n  robot: 127.0.0.2\n  station: 127.0.0.2\n", NODES, "field 'hosts' names 127.0.0.2:"),
        (H2, NODES.replace("  controller: {host: station}\n", ""),
         "field 'nodes': node 'controller' is on no host"),
        (H2, NODES.replace("{host: station}", "{host: lab}"),
         "field 'nodes.controller.host': 'lab' is not one of the hosts (robot, station)"),
        (H2, NODES.replace("{host: station}", "{}"),
         "field 'nodes.controller.host' is missing: node 'controller' is on no host"),
        (H2, NODES + "  planner: {host: robot}\n",
         "field 'nodes': unknown node 'planner'"),
        ("hosts:\n  robot: 127.0.0.2\n  station: {address: 127.0.0.3, port: 99999}\n", NODES,
         "field 'hosts.station.port': 99999 is not a TCP port"),
    ],
)
def test_a_bad_placement_is_one_line_naming_the_field_and_nothing_starts(tmp_path, certs, hosts, nodes,
                                                                          message):
    f = _launch(tmp_path, certs, hosts, nodes)
    p = omniservo("run", "--config", str(f), "--host", "robot", "--run-id", "bad", cwd=tmp_path)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and message in p.stderr and str(f) in p.stderr, p.stderr
    assert not (tmp_path / "runs").exists()


def test_certificates_are_required_off_loopback(tmp_path, certs):
    f = tmp_path / "lab.yaml"
    f.write_text("sim: close_start\nhosts:\n  robot: 192.168.1.10\n  station: 192.168.1.20\n" + NODES)
    p = omniservo("run", "--config", str(f), "--host", "robot")
    assert p.returncode == 2 and "field 'bus.certs' is missing" in p.stderr and p.stderr.count("\n") == 1


def test_an_expired_or_foreign_certificate_stops_the_start_naming_the_file(tmp_path, certs):
    import datetime as dt

    from omniservo.certs import make_ca, make_host_cert, write_pair

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "ca.crt").write_bytes((certs / "ca.crt").read_bytes())
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    ca = (serialization.load_pem_private_key((certs / "ca.key").read_bytes(), password=None),
          x509.load_pem_x509_certificate((certs / "ca.crt").read_bytes()))
    now = dt.datetime.now(dt.UTC)
    write_pair(mine, "robot", *make_host_cert(*ca, "robot", ["127.0.0.2"],
                                               not_before=now - dt.timedelta(days=9),
                                               not_after=now - dt.timedelta(days=2)))
    write_pair(mine, "station", *make_host_cert(*make_ca("other"), "station", ["127.0.0.3"]))
    f = _launch(tmp_path, mine)
    p = omniservo("run", "--config", str(f), "--host", "robot", "--run-id", "x", cwd=tmp_path)
    assert p.returncode == 2 and p.stderr.count("\n") == 1
    assert f"{mine / 'robot.crt'}: certificate expired on" in p.stderr
    p = omniservo("run", "--config", str(f), "--host", "station", "--run-id", "x", cwd=tmp_path)
    assert p.returncode == 2 and f"{mine / 'station.crt'}: not signed by the run's CA" in p.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_an_unreachable_host_and_a_second_run_with_the_same_id_are_named_and_nothing_moves(tmp_path, certs):
    """The robot's run waits for the station's recorder before it starts anything that publishes: with
    the station unreachable it gives up after bus.wait naming the host and what a connection there says,
    and no driver was ever started. A by-hand node with no router to reach fails the same way. A second
    `omniservo run` with the run id of a live run, or a node that already answers on the bus, is refused."""
    nodes = NODES.replace("  recorder: {host: robot}\n", "  recorder: {host: station}\n")
    f = _launch(tmp_path, certs, nodes=nodes)
    p = omniservo("run", "--config", str(f), "--host", "robot", "--run-id", "lonely", "--no-report",
                  cwd=tmp_path)
    assert p.returncode == 1
    fail = [ln for ln in p.stderr.splitlines() if "FAILED" in ln]
    assert len(fail) == 1 and "on host 'station' not heard within 4 s" in fail[0]
    assert "tls/127.0.0.3:" in fail[0] and "refused" in fail[0].lower(), fail
    assert not (tmp_path / "runs" / "lonely" / "robot" / "driver.log").exists()
    p = omniservo("node", "controller", "--config", str(f), "--run-id", "lonely", cwd=tmp_path)
    assert p.returncode == 2 and "cannot reach tls/127.0.0.2:" in p.stderr and p.stderr.count("\n") <= 2
    # a live run (the robot's nodes run, waiting for the controller), then the same id again
    f2 = _launch(tmp_path, certs)
    live = subprocess.Popen([sys.executable, "-m", "omniservo", "run", "--config", str(f2), "--host", "robot",
                             "--run-id", "twice", "--no-report"], cwd=tmp_path, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        log = tmp_path / "runs" / "twice" / "robot" / "camera.log"
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and "camera" not in (log.read_text() if log.exists() else ""):
            time.sleep(0.2)
        time.sleep(2.0)
        p = omniservo("run", "--config", str(f2), "--host", "robot", "--run-id", "twice", cwd=tmp_path)
        assert p.returncode == 2 and "run id 'twice' was used on host 'robot' before" in p.stderr
        p = omniservo("node", "camera", "--config", str(f2), "--run-id", "twice", "--via", "robot",
                      "--host", "robot", cwd=tmp_path)
        assert p.returncode == 2 and "camera.log exists" in p.stderr
    finally:
        live.terminate()
        live.communicate(timeout=60)


def test_the_example_two_host_launch_file_places_every_node(tmp_path):
    text = (ROOT / "config" / "launch" / "two_hosts.yaml").read_text()
    (tmp_path / "goal").mkdir()
    f = tmp_path / "two_hosts.yaml"
    f.write_text(text.replace("goal: ../../goals/lab", "goal: goal"))
    from omniservo.commands.run import load_launch

    pl = load_launch(f)["placement"]
    assert list(pl.hosts) == ["robot", "station"] and pl.before("station") == [pl.hosts["robot"]]
    assert pl.on("robot") == ["driver", "camera", "vision", "recorder.robot"]
    assert pl.hosts["station"].endpoint(pl.proto) == "tls/192.168.1.20:7447"
    assert pl.certs == tmp_path / "../../certs/lab"
