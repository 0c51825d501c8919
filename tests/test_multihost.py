"""Runs across machines: the launch file and the bad input around it, as functions of the parser (what the
commands call first) and through the commands. Hosts here are loopback addresses of this machine
(127.0.0.2, 127.0.0.3: their own routers and ports, no namespace needed); tests/test_netns.py has the real
links. Every bad input is one line naming the host, the file or the field, and nothing is started (no
driver log, no run folder)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from omniservo.bus import free_port
from omniservo.certs import make_certs
from omniservo.commands.run import LaunchError, build_specs, frames_rate, host_bus, load_launch

ROOT = Path(__file__).resolve().parent.parent
H2 = "hosts:\n  robot: 127.0.0.2\n  station: 127.0.0.3\n"
NODES = ("nodes:\n  driver: {host: robot}\n  camera: {host: robot}\n  vision: {host: robot}\n"
         "  recorder: {host: robot}\n  controller: {host: station}\n")


def omniservo(*args, cwd=ROOT, timeout=120):
    return subprocess.run([sys.executable, "-m", "omniservo", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)


def in_process(capsys, *args) -> tuple[int, str]:
    """The command's own code (omniservo.cli.main) in this process: (exit status, stderr)."""
    from omniservo.cli import main

    code = main(list(args))
    return code, capsys.readouterr().err


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    make_certs(d, [("robot", ["127.0.0.2"]), ("station", ["127.0.0.3"])])
    return d


@pytest.fixture(scope="module")
def goal(tmp_path_factory):
    """close_start's goal folder, rendered once (as a sim run without `goal:` renders it on every host)."""
    from omniservo.commands.run import render_goal

    return render_goal("close_start", tmp_path_factory.mktemp("goal") / "goal")


def _launch(tmp_path: Path, certs: Path, hosts: str = H2, nodes: str = NODES, extra: str = "",
            bus: str = "", wait: float = 4) -> Path:
    f = tmp_path / "two.yaml"
    f.write_text(f"sim: close_start\ntimeout: 60\nout: runs\n{extra}{hosts}{nodes}bus:\n  certs: {certs}\n"
                 f"  port: {free_port()}\n  wait: {wait}\n{bus}")
    return f


BAD = [
    ("hosts:\n  robot: 127.0.0.2\n  robot: 127.0.0.3\n", NODES, "",
     "line 6, column 3: field 'robot' given twice (first at line 5)"),
    ("hosts:\n  robot: 127.0.0.2\n  station: 127.0.0.2\n", NODES, "", "field 'hosts' names 127.0.0.2:"),
    (H2, NODES.replace("  controller: {host: station}\n", ""), "",
     "field 'nodes': node 'controller' is on no host"),
    (H2, NODES.replace("{host: station}", "{host: lab}"), "",
     "field 'nodes.controller.host': 'lab' is not one of the hosts (robot, station)"),
    (H2, NODES.replace("{host: station}", "{}"), "",
     "field 'nodes.controller.host' is missing: node 'controller' is on no host"),
    (H2, NODES + "  planner: {host: robot}\n", "", "field 'nodes': unknown node 'planner'"),
    ("hosts:\n  robot: 127.0.0.2\n  station: {address: 127.0.0.3, port: 99999}\n", NODES, "",
     "field 'hosts.station.port': 99999 is not a TCP port"),
    (H2, NODES, "  frames: fast\n", "field 'bus.frames': expected frames per second (a number >= 0) or all"),
    (H2, NODES, "  frames: -1\n", "field 'bus.frames': expected frames per second"),
    (H2, NODES.replace("vision: {host: robot}", "vision: {host: station}"), "  frames: 5\n",
     "field 'bus.frames': the vision on host 'station' needs every frame of the camera on host 'robot'"),
    (H2, NODES, "  frames: true\n", "field 'bus.frames': unexpected value True"),
    (H2, NODES, "  speed: 3\n", "field 'bus': unknown field(s) speed; known: "),
    ("hosts:\n  robot: 127.0.0.2\n  station: {address: 127.0.0.3, colour: red}\n", NODES, "",
     "field 'hosts.station': unknown field(s) colour; known: address"),
    ("hosts:\n  robot: 127.0.0.2\n  station: {address: 127.0.0.3, port: true}\n", NODES, "",
     "field 'hosts.station.port': unexpected value True"),
]


@pytest.mark.parametrize("hosts, nodes, bus, message", BAD)
def test_a_bad_placement_is_one_line_naming_the_file_and_the_field(tmp_path, certs, hosts, nodes, bus,
                                                                   message):
    f = _launch(tmp_path, certs, hosts, nodes, bus=bus)
    with pytest.raises(LaunchError) as e:
        load_launch(f)
    assert message in str(e.value) and str(f) in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_a_bad_placement_through_the_command_is_one_line_and_nothing_starts(tmp_path, certs, capsys):
    f = _launch(tmp_path, certs, BAD[0][0])
    p = omniservo("run", "--config", str(f), "--host", "robot", "--run-id", "bad", cwd=tmp_path)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and BAD[0][3] in p.stderr and str(f) in p.stderr, p.stderr
    f = _launch(tmp_path, certs, nodes=NODES.replace("{host: station}", "{host: lab}"))
    code, err = in_process(capsys, "node", "controller", "--config", str(f), "--run-id", "bad")
    assert code == 2 and err.count("\n") == 1 and "'lab' is not one of the hosts" in err, err
    assert not (tmp_path / "runs").exists()


def test_certificates_are_required_off_loopback(tmp_path):
    f = tmp_path / "lab.yaml"
    f.write_text("sim: close_start\nhosts:\n  robot: 192.168.1.10\n  station: 192.168.1.20\n" + NODES)
    with pytest.raises(LaunchError, match=r"lab\.yaml: field 'bus\.certs' is missing"):
        load_launch(f)


def test_an_expired_or_foreign_certificate_stops_the_start_naming_the_file(tmp_path, certs, capsys):
    import datetime as dt

    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    from omniservo.certs import make_ca, make_host_cert, write_pair

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "ca.crt").write_bytes((certs / "ca.crt").read_bytes())
    ca = (serialization.load_pem_private_key((certs / "ca.key").read_bytes(), password=None),
          x509.load_pem_x509_certificate((certs / "ca.crt").read_bytes()))
    now = dt.datetime.now(dt.UTC)
    write_pair(mine, "robot", *make_host_cert(*ca, "robot", ["127.0.0.2"],
                                               not_before=now - dt.timedelta(days=9),
                                               not_after=now - dt.timedelta(days=2)))
    write_pair(mine, "station", *make_host_cert(*make_ca("other"), "station", ["127.0.0.3"]))
    f = _launch(tmp_path, mine)
    code, err = in_process(capsys, "run", "--config", str(f), "--host", "robot", "--run-id", "x")
    assert code == 2 and err.count("\n") == 1
    assert f"{mine / 'robot.crt'}: certificate expired on" in err
    code, err = in_process(capsys, "run", "--config", str(f), "--host", "station", "--run-id", "x")
    assert code == 2 and f"{mine / 'station.crt'}: not signed by the run's CA" in err
    assert not (tmp_path / "runs").exists()


def test_frames_to_other_hosts_are_limited_when_the_vision_runs_with_the_camera():
    robot = {"camera": "robot", "vision": "robot"}
    split = {"camera": "robot", "vision": "station"}
    p = Path("l.yaml")
    assert frames_rate(p, None, robot) == 5.0  # the default: the others only watch and record
    assert frames_rate(p, None, split) is None  # the vision elsewhere needs every frame
    assert frames_rate(p, "all", robot) is None and frames_rate(p, "all", split) is None
    assert frames_rate(p, 0, robot) == 0.0 and frames_rate(p, 12.5, robot) == 12.5
    for bad in ("fast", -1, float("nan"), float("inf")):
        with pytest.raises(LaunchError, match="field 'bus.frames'"):
            frames_rate(p, bad, robot)


def test_each_host_dials_the_ones_before_it_over_a_control_and_a_frames_link(tmp_path, certs):
    """The routers' configuration from the launch file: the station dials the robot twice (control
    priorities 1-3, the rest 4-7), the robot dials nobody; both send at most bus.frames camera frames per
    second over TLS, both admit the second link; only paths of the certificates travel."""
    from omniservo.bus import _zenoh_config

    pl = load_launch(_launch(tmp_path, certs, bus="  frames: 2\n"))["placement"]
    port = pl.hosts["robot"].port
    st = host_bus(pl, "station", "r1", "tcp/127.0.0.1:7000")
    rb = host_bus(pl, "robot", "r1", "tcp/127.0.0.1:7001")
    assert st.connect == (f"tls/127.0.0.2:{port}?prio=1-3", f"tls/127.0.0.2:{port}?prio=4-7")
    assert rb.connect == () and rb.listen == ("tcp/127.0.0.1:7001", f"tls/127.0.0.2:{port}")
    assert st.mode == rb.mode == "router" and st.tls.cert == certs / "station.crt"
    for cfg in (st, rb):
        z = _zenoh_config(cfg)
        (ds,) = json.loads(z.get_json("downsampling"))
        assert ds["link_protocols"] == ["tls"] and ds["flows"] == ["egress"]
        assert ds["rules"] == [{"key_expr": "omniservo/r1/camera/image", "freq": 2.0}]
        assert json.loads(z.get_json("transport/unicast/max_links")) == 2
    pl = load_launch(_launch(tmp_path, certs, bus="  frames: all\n"))["placement"]
    assert json.loads(_zenoh_config(host_bus(pl, "robot", "r1", "tcp/127.0.0.1:7001"))
                      .get_json("downsampling")) == []


def test_the_run_attaches_the_launch_files_vision_settings_and_a_bad_one_is_named(tmp_path, certs, goal):
    """The recorders attach vision.yaml: the pipeline settings of the launch file's vision file as the
    vision process reads them (`omniservo replay --rerun vision` reads them back); without a file, the
    defaults (an empty mapping). A vision file that does not read, or names a setting the pipeline does not
    have, stops the launch file naming it."""
    import yaml

    from omniservo.replay import _vision_settings

    (tmp_path / "vis.yaml").write_text("pipeline:\n  min_inliers: 17\n  features: {}\n")
    f = _launch(tmp_path, certs, extra=f"vision: vis.yaml\ngoal: {goal}\n")
    cfg = load_launch(f)
    assert cfg["vision_settings"] == {"min_inliers": 17, "features": {}}
    specs, _, _ = build_specs(cfg, str(f), tmp_path / "run", ["recorder.robot", "recorder"])
    for spec in specs:
        attach = dict(a.split("=", 1) for a in spec.args[1::2] if "=" in a)
        assert yaml.safe_load(Path(attach["vision.yaml"]).read_text()) == {"min_inliers": 17, "features": {}}

    class Log:  # what the replay reads from a log: its attachments
        path = tmp_path / "run.mcap"
        attachments = {"vision.yaml": Path(attach["vision.yaml"]).read_bytes()}

    settings, source = _vision_settings(Log, [])
    assert settings["min_inliers"] == 17 and "vision.yaml attachment" in source
    (tmp_path / "vis.yaml").write_text("pipeline:\n  min_inlier: 17\n")
    with pytest.raises(LaunchError, match=r"two\.yaml: field 'vision': vision pipeline: unknown key\(s\) "
                                          "min_inlier"):
        load_launch(f)
    (tmp_path / "vis.yaml").unlink()
    with pytest.raises(LaunchError, match=r"two\.yaml: field 'vision': .*vis\.yaml: cannot read"):
        load_launch(f)
    f = _launch(tmp_path, certs, extra=f"goal: {goal}\n")
    specs, _, _ = build_specs(load_launch(f), str(f), tmp_path / "run2", ["recorder"])
    assert (tmp_path / "run2" / "vision.yaml").read_text().strip() == "{}"


@pytest.mark.slow
def test_an_unreachable_host_and_a_second_run_with_the_same_id_are_named_and_nothing_moves(tmp_path, certs,
                                                                                          goal, capsys):
    """The robot's run waits for the station's recorder before it starts anything that publishes: with
    the station unreachable it gives up after bus.wait naming the host and what a connection there says,
    and no driver was ever started. A by-hand node with no router to reach fails the same way. A second
    `omniservo run` with the run id of a live run, or a node of it started again, is refused; the live
    run's log carries the launch file's vision settings (vision.yaml)."""
    import yaml

    from omniservo.recorder import read_log

    nodes = NODES.replace("  recorder: {host: robot}\n", "  recorder: {host: station}\n")
    f = _launch(tmp_path, certs, nodes=nodes, wait=2, extra=f"goal: {goal}\n")
    code, err = in_process(capsys, "run", "--config", str(f), "--host", "robot", "--run-id", "lonely",
                           "--no-report")
    assert code == 1
    fail = [ln for ln in err.splitlines() if "FAILED" in ln]
    assert len(fail) == 1 and "on host 'station' not heard within 2 s" in fail[0]
    assert "tls/127.0.0.3:" in fail[0] and "refused" in fail[0].lower(), fail
    assert not (tmp_path / "runs" / "lonely" / "robot" / "driver.log").exists()
    code, err = in_process(capsys, "node", "controller", "--config", str(f), "--run-id", "lonely")
    assert code == 2 and "cannot reach tls/127.0.0.2:" in err and err.count("\n") <= 2, err
    # a live run (the robot's nodes run, waiting for the controller), then the same id again
    (tmp_path / "vis.yaml").write_text("pipeline:\n  min_inliers: 19\n")
    f2 = _launch(tmp_path, certs, extra=f"vision: vis.yaml\ngoal: {goal}\n", wait=30)
    live = subprocess.Popen([sys.executable, "-m", "omniservo", "run", "--config", str(f2), "--host", "robot",
                             "--run-id", "twice", "--no-report"], cwd=tmp_path, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        log = tmp_path / "runs" / "twice" / "robot" / "camera.log"  # made when the camera is started
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and not log.exists():
            time.sleep(0.05)
        code, err = in_process(capsys, "run", "--config", str(f2), "--host", "robot", "--run-id", "twice")
        assert code == 2 and "run id 'twice' was used on host 'robot' before" in err, err
        code, err = in_process(capsys, "node", "camera", "--config", str(f2), "--run-id", "twice", "--via",
                               "robot", "--host", "robot")
        assert code == 2 and "camera.log exists" in err, err
        assert live.poll() is None, "the live run ended before the second one was tried"
    finally:
        live.send_signal(signal.SIGINT)  # Ctrl-C: the run stops its nodes in order, the log is closed
        live.communicate(timeout=60)
    rlog = read_log(tmp_path / "runs" / "twice" / "robot" / "run.mcap")
    assert not rlog.truncated
    assert yaml.safe_load(rlog.attachments["vision.yaml"]) == {"min_inliers": 19}


def test_the_example_two_host_launch_file_places_every_node(tmp_path):
    text = (ROOT / "config" / "launch" / "two_hosts.yaml").read_text()
    (tmp_path / "goal").mkdir()
    f = tmp_path / "two_hosts.yaml"
    f.write_text(text.replace("goal: ../../goals/lab", "goal: goal"))
    pl = load_launch(f)["placement"]
    assert list(pl.hosts) == ["robot", "station"] and pl.before("station") == [pl.hosts["robot"]]
    assert pl.on("robot") == ["driver", "camera", "vision", "recorder.robot"]
    assert pl.hosts["station"].endpoint(pl.proto) == "tls/192.168.1.20:7447"
    assert pl.certs == tmp_path / "../../certs/lab"
    assert pl.frames_hz == 5.0
