"""The authenticated bus: `omniservo bus certs`, the checks a session makes on its certificate files before
it opens, the refusal of every endpoint off loopback without TLS, and zenoh's mutual TLS refusing a peer
without a certificate of the run's CA (on loopback: the same transport the hosts use; the network
namespaces of tests/test_netns.py repeat it across hosts with the real driver)."""

from __future__ import annotations

import datetime as dt
import json
import os
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from omniservo import messages as M
from omniservo.bus import Bus, BusConfig, BusError, free_port
from omniservo.certs import (
    CertError,
    TlsFiles,
    cert_names,
    check_host_files,
    make_ca,
    make_certs,
    make_host_cert,
    write_pair,
)

ROOT = Path(__file__).resolve().parent.parent


def omniservo(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "omniservo", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout)


def in_process(capsys, *args) -> tuple[int, str]:
    """The command's own code (omniservo.cli.main) in this process: (exit status, stderr)."""
    from omniservo.cli import main

    code = main(list(args))
    return code, capsys.readouterr().err


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    make_certs(d, [("robot", ["127.0.0.1"]), ("station", ["127.0.0.1"]), ("ops", [])])
    return d


def test_bus_certs_makes_a_ca_and_host_certificates_with_private_keys(tmp_path, capsys):
    launch = tmp_path / "two.yaml"
    launch.write_text("sim: close_start\nhosts:\n  robot: 192.168.7.2\n  station: {address: ws.lab, listen: "
                      "0.0.0.0}\nnodes: {driver: robot, camera: robot, vision: robot, controller: station, "
                      "recorder: station}\nbus: {certs: c}\n")
    out = tmp_path / "c"
    p = omniservo("bus", "certs", "--out", str(out), "--config", str(launch), "--hosts", "ops=10.9.9.9")
    assert p.returncode == 0, p.stderr
    assert {f.name for f in out.iterdir()} == {"ca.crt", "ca.key", "robot.crt", "robot.key", "station.crt",
                                               "station.key", "ops.crt", "ops.key"}
    assert stat.S_IMODE(out.stat().st_mode) == 0o700
    for f in out.glob("*.key"):
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    for h, names in (("robot", {"robot", "192.168.7.2"}), ("station", {"station", "ws.lab"}),
                     ("ops", {"ops", "10.9.9.9"})):
        files = TlsFiles.in_dir(out, h)
        check_host_files(files, names=names)
        from cryptography import x509

        assert set(cert_names(x509.load_pem_x509_certificate(files.cert.read_bytes()))) == names
    # a new host joins the same CA; an existing one is not silently replaced (the command in this process)
    ca = (out / "ca.crt").read_bytes()
    code, _ = in_process(capsys, "bus", "certs", "--out", str(out), "--hosts", "laptop")
    assert code == 0 and (out / "ca.crt").read_bytes() == ca
    check_host_files(TlsFiles.in_dir(out, "laptop"))
    code, err = in_process(capsys, "bus", "certs", "--out", str(out), "--hosts", "robot")
    assert code == 2 and err.count("\n") == 1 and "robot.crt: exists; give --force" in err
    code, err = in_process(capsys, "bus", "certs", "--out", str(out), "--hosts", "a,a")
    assert code == 2 and "names a twice" in err


def test_a_certificate_that_is_expired_foreign_or_badly_kept_is_refused_naming_the_file(tmp_path, certs):
    good = TlsFiles.in_dir(certs, "robot")
    ca_key = __import__("cryptography.hazmat.primitives.serialization", fromlist=["x"]).load_pem_private_key(
        (certs / "ca.key").read_bytes(), password=None)
    from cryptography import x509

    ca_cert = x509.load_pem_x509_certificate((certs / "ca.crt").read_bytes())
    now = dt.datetime.now(dt.UTC)
    k, c = make_host_cert(ca_key, ca_cert, "old", not_before=now - dt.timedelta(days=30),
                          not_after=now - dt.timedelta(days=1))
    write_pair(tmp_path, "old", k, c)
    with pytest.raises(CertError, match=r"old\.crt: certificate expired on"):
        check_host_files(TlsFiles(good.ca, tmp_path / "old.crt", tmp_path / "old.key"))
    k, c = make_host_cert(*make_ca("another CA"), "evil")
    write_pair(tmp_path, "evil", k, c)
    with pytest.raises(CertError, match=r"evil\.crt: not signed by the run's CA .*ca\.crt"):
        check_host_files(TlsFiles(good.ca, tmp_path / "evil.crt", tmp_path / "evil.key"))
    with pytest.raises(CertError, match=r"evil\.key: not the key of .*robot\.crt"):
        check_host_files(TlsFiles(good.ca, good.cert, tmp_path / "evil.key"))
    loose = tmp_path / "loose.key"
    loose.write_bytes(good.key.read_bytes())
    os.chmod(loose, 0o644)
    with pytest.raises(CertError, match=r"loose\.key: private key readable by others \(mode 0644\)"):
        check_host_files(TlsFiles(good.ca, good.cert, loose))
    with pytest.raises(CertError, match=r"nothere\.crt: no such file"):
        check_host_files(TlsFiles(good.ca, tmp_path / "nothere.crt", good.key))
    (tmp_path / "junk.crt").write_text("not a certificate")
    with pytest.raises(CertError, match=r"junk\.crt: not a PEM certificate"):
        check_host_files(TlsFiles(good.ca, tmp_path / "junk.crt", good.key))
    with pytest.raises(CertError, match=r"robot\.crt: does not name 10\.1\.1\.1"):
        check_host_files(good, names=["10.1.1.1"])
    # and the session refuses to open with it, before zenoh is asked anything
    with pytest.raises(BusError, match=r"old\.crt: certificate expired"):
        Bus(BusConfig(run_id="r", listen=("tls/127.0.0.1:0",),
                      tls=TlsFiles(good.ca, tmp_path / "old.crt", tmp_path / "old.key")))


@pytest.mark.parametrize(
    "listen, connect, tls, message",
    [
        (("tcp/0.0.0.0:7447",), (), False, "refusing to listen on tcp/0.0.0.0:7447: not a loopback address"),
        (("tcp/192.168.1.10:7447",), (), True, "use tls/192.168.1.10:7447"),
        ((), ("tcp/10.0.0.2:7447",), False, "refusing to connect to tcp/10.0.0.2:7447: not a loopback"),
        ((), ("tcp/robot.lab:7447",), False, "refusing to connect to tcp/robot.lab:7447"),
        ((), ("tls/10.0.0.2:7447",), False, "a tls/ endpoint needs the run's certificates"),
        ((), ("udp/10.0.0.2:7447",), True, "protocol 'udp'"),
        ((), ("tcp/10.0.0.2",), False, "expected PROTOCOL/ADDRESS:PORT"),
    ],
)
def test_an_endpoint_off_loopback_without_tls_is_refused(listen, connect, tls, message, certs):
    files = TlsFiles.in_dir(certs, "robot") if tls else None
    with pytest.raises(BusError, match=message.replace(".", r"\.").replace("(", r"\(")):
        BusConfig(run_id="r", listen=listen, connect=connect, tls=files)


def test_loopback_stays_open_and_tls_endpoints_with_certificates_are_accepted(certs):
    BusConfig(run_id="r", listen=("tcp/127.0.0.1:0", "tcp/[::1]:0", "tcp/localhost:0"))
    cfg = BusConfig(run_id="r", mode="router", listen=("tls/0.0.0.0:7447", "tcp/127.0.0.1:0"),
                    connect=("tls/10.0.0.2:7447",), tls=TlsFiles.in_dir(certs, "robot"))
    args = cfg.to_args()
    assert args[args.index("--bus-key") + 1].endswith("robot.key")
    assert not any("BEGIN" in a for a in args)  # paths, never the bytes
    from omniservo.bus import _zenoh_config

    tls = json.loads(_zenoh_config(cfg).get_json("transport/link/tls"))
    assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is True
    assert json.loads(_zenoh_config(cfg).get_json("scouting/gossip/enabled")) is False


def _raw_client(endpoint: str, ca: Path | None, cert: Path | None, key: Path | None):
    """A zenoh client as an attacker would configure it: whatever certificate (or none) it has."""
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("connect/timeout_ms", "2000")
    c.insert_json5("connect/exit_on_failure", "true")
    t = {}
    if ca:
        t["root_ca_certificate"] = str(ca)
    if cert:
        t.update(connect_certificate=str(cert), connect_private_key=str(key))
    if t:
        c.insert_json5("transport/link/tls", json.dumps(t))
    try:
        return zenoh.open(c)
    except Exception:  # noqa: BLE001 - refused: what we want
        return None


def test_mutual_tls_refuses_a_peer_without_a_certificate_of_the_run(tmp_path, certs):
    """A router on tls/127.0.0.1 with the run's certificates; a driver-side subscriber on its loopback
    port. A legitimate client's commands reach it; clients with no certificate, a certificate of another
    CA, an expired certificate of the right CA, or plain TCP on the TLS port never connect, their commands
    and restart requests never arrive, and their camera subscription gets nothing."""
    run = "tls-test"
    tport, lport = free_port(), free_port()
    router = Bus(BusConfig(run_id=run, mode="router",
                           listen=(f"tls/127.0.0.1:{tport}", f"tcp/127.0.0.1:{lport}"),
                           tls=TlsFiles.in_dir(certs, "robot")))
    driver = Bus(BusConfig(run_id=run, mode="client", connect=(f"tcp/127.0.0.1:{lport}",)))
    got: list[bytes] = []
    lock = threading.Lock()

    def keep(r):
        with lock:
            got.append(r.payload)

    for topic in ("controller/cmd_vel", "estop", "controller/restart"):
        driver.subscribe(topic, keep)
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    ca_key = serialization.load_pem_private_key((certs / "ca.key").read_bytes(), password=None)
    ca_cert = x509.load_pem_x509_certificate((certs / "ca.crt").read_bytes())
    now = dt.datetime.now(dt.UTC)
    write_pair(tmp_path, "old", *make_host_cert(ca_key, ca_cert, "old", ["127.0.0.1"],
                                                 not_before=now - dt.timedelta(days=9),
                                                 not_after=now - dt.timedelta(days=1)))
    other_ca = make_ca("another CA")
    write_pair(tmp_path, "oca", *other_ca)
    write_pair(tmp_path, "evil", *make_host_cert(*other_ca, "evil", ["127.0.0.1"]))
    ep = f"tls/127.0.0.1:{tport}"
    attackers = {
        "plain tcp on the TLS port": (f"tcp/127.0.0.1:{tport}", None, None, None),
        "TLS, no certificate": (ep, certs / "ca.crt", None, None),
        "a certificate of another CA": (ep, tmp_path / "oca.crt", tmp_path / "evil.crt",
                                        tmp_path / "evil.key"),
        "... trusting the run's CA": (ep, certs / "ca.crt", tmp_path / "evil.crt", tmp_path / "evil.key"),
        "an expired certificate of the run's CA": (ep, certs / "ca.crt", tmp_path / "old.crt",
                                                   tmp_path / "old.key"),
    }
    try:
        camera = Bus(BusConfig(run_id=run, mode="client", connect=(f"tcp/127.0.0.1:{lport}",)))
        stop = threading.Event()

        def frames():
            while not stop.is_set():
                camera.send("camera/image", M.Frame, format="jpeg", data=b"\xff" * 64)
                time.sleep(0.02)

        threading.Thread(target=frames, daemon=True).start()
        seen_by_attackers: dict[str, int] = {}

        def attack(name, endpoint, ca, cert, key):
            s = _raw_client(endpoint, ca, cert, key)
            if s is None:
                seen_by_attackers[name] = 0
                return
            n = [0]
            s.declare_subscriber(f"omniservo/{run}/camera/**", lambda _s, n=n: n.__setitem__(0, n[0] + 1))
            for _ in range(10):
                s.put(f"omniservo/{run}/controller/cmd_vel", b"evil",
                      attachment=M.envelope(1, 1, "VelocityCommand"))
                time.sleep(0.05)
            seen_by_attackers[name] = n[0] + len(list(s.info.routers_zid()))
            s.close()

        threads = [threading.Thread(target=attack, args=(name, *a)) for name, a in attackers.items()]
        for t in threads:  # all at once: each refusal takes the client's connect timeout
            t.start()
        for t in threads:
            t.join(timeout=60)
        # the legitimate host (the operator's certificate): connected, its command arrives
        ops = Bus(BusConfig(run_id=run, mode="client", connect=(ep,), tls=TlsFiles.in_dir(certs, "ops"),
                            connect_timeout=10))
        camera_seen = [0]
        ops.subscribe("camera/image", lambda _r: camera_seen.__setitem__(0, camera_seen[0] + 1))
        time.sleep(0.3)
        sent = ops.send("estop", M.EStop, engage=True, source="ops", reason="test")
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and (not got or camera_seen[0] == 0):
            time.sleep(0.05)
        stop.set()
        ops.close()
        camera.close()
    finally:
        driver.close()
        router.close()
    assert seen_by_attackers == dict.fromkeys(attackers, 0), seen_by_attackers
    assert got == [M.encode(sent)], "only the legitimate e-stop may reach the driver"
    assert camera_seen[0] > 0


def test_a_client_that_cannot_reach_its_router_says_so_in_one_line(certs):
    port = free_port()
    t0 = time.monotonic()
    with pytest.raises(BusError, match=rf"cannot reach tls/127\.0\.0\.1:{port} within 1 s"):
        Bus(BusConfig(run_id="r", mode="client", connect=(f"tls/127.0.0.1:{port}",),
                      tls=TlsFiles.in_dir(certs, "ops"), connect_timeout=1.0))
    assert time.monotonic() - t0 < 30


def test_replay_to_another_host_goes_over_tls_and_never_in_the_clear(tmp_path, certs, capsys):
    """`omniservo replay LOG --connect tls/HOST:PORT --bus-certs DIR --as NAME`: the logged bytes reach a
    subscriber behind the other host's router; without the certificates, or over plain TCP off loopback,
    the replay refuses in one line and publishes nothing."""
    from omniservo.recorder import McapLogWriter

    log = tmp_path / "c.mcap"
    w = McapLogWriter(log)
    sent = []
    for i in range(20):
        m = M.VelocityCommand(stamp=1_800_000_000_000_000_000 + i, seq=i, u1=0.01 * i, u2=0.0)
        sent.append(M.encode(m))
        w.write("controller/cmd_vel", sent[-1], "VelocityCommand", i, m.stamp, m.stamp)
    w.close()
    tport, lport = free_port(), free_port()
    router = Bus(BusConfig(run_id="rp", mode="router",
                           listen=(f"tls/127.0.0.1:{tport}", f"tcp/127.0.0.1:{lport}"),
                           tls=TlsFiles.in_dir(certs, "station")))
    sub = Bus(BusConfig(run_id="rp", mode="client", connect=(f"tcp/127.0.0.1:{lport}",)))
    got = []
    sub.subscribe("controller/cmd_vel", lambda r: got.append(r.payload))
    try:
        for bad, word in ((["--connect", f"tls/127.0.0.1:{tport}"], "needs the run's certificates"),
                          (["--connect", "tcp/10.0.0.2:7447"], "not a loopback address"),
                          (["--connect", f"tls/127.0.0.1:{tport}", "--bus-certs", str(certs)], "needs --as")):
            code, err = in_process(capsys, "replay", str(log), "--run-id", "rp", "--listen",
                                   f"tcp/127.0.0.1:{free_port()}", *bad)
            assert code == 2 and word in err and "published" not in err, err
        p = omniservo("replay", str(log), "--run-id", "rp", "--speed", "0", "--listen",
                      f"tcp/127.0.0.1:{free_port()}", "--connect", f"tls/127.0.0.1:{tport}", "--bus-certs",
                      str(certs), "--as", "ops", "--wait", "2")
        assert p.returncode == 0, p.stderr
        deadline = time.monotonic() + 10
        while len(got) < len(sent) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        sub.close()
        router.close()
    assert got == sent


def test_between_hosts_the_control_traffic_has_its_own_link_and_the_frames_are_rate_limited(tmp_path,
                                                                                           certs):
    """Two hosts' routers as `omniservo run` configures them from a launch file (bus.frames: 5), over TLS:
    the station dials the robot twice (a TCP connection for the control priorities, one for the rest),
    the robot's own nodes get every camera frame, the station at most 5 a second, and every measurement."""
    import math

    import psutil

    from omniservo.commands.run import host_bus, load_launch

    p_robot, p_station = free_port(), free_port()
    launch = tmp_path / "l.yaml"
    launch.write_text(
        f"sim: close_start\nhosts:\n  robot: {{address: 127.0.0.1, port: {p_robot}}}\n"
        f"  station: {{address: 127.0.0.1, port: {p_station}}}\n"
        "nodes: {driver: robot, camera: robot, vision: robot, controller: station, recorder: station}\n"
        f"bus: {{certs: {certs}, frames: 5}}\n")
    pl = load_launch(launch)["placement"]
    run = "links"
    la, lb = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    robot = Bus(host_bus(pl, "robot", run, la))
    station = Bus(host_bus(pl, "station", run, lb))
    buses = [robot, station]
    try:
        camera = Bus(BusConfig(run_id=run, mode="client", connect=(la,)))
        local = Bus(BusConfig(run_id=run, mode="client", connect=(la,)))
        remote = Bus(BusConfig(run_id=run, mode="client", connect=(lb,)))
        buses += [camera, local, remote]
        got: dict[str, list[str]] = {"local": [], "remote": []}
        local.subscribe("camera/image", lambda r: got["local"].append(r.topic))
        remote.subscribe("camera/image", lambda r: got["remote"].append(r.topic))
        remote.subscribe("vision/measurement", lambda r: got["remote"].append(r.decode().text))
        assert station.wait_for_peers(1, timeout=30)  # the robot's router
        deadline = time.monotonic() + 30  # until the remote subscriptions have crossed
        while time.monotonic() < deadline and not got["remote"]:
            camera.send("vision/measurement", M.Log, text="probe")
            time.sleep(0.1)
        links = [c for c in psutil.Process().net_connections(kind="tcp")
                 if c.raddr and c.raddr.port == p_robot and c.status == psutil.CONN_ESTABLISHED]
        assert len(links) == 2, links
        got = {"local": [], "remote": []}
        frame = os.urandom(20000)
        t0 = time.monotonic()
        for i in range(30):  # 2 s at 15 Hz
            camera.send("camera/image", M.Frame, format="jpeg", data=frame)
            camera.send("vision/measurement", M.Log, text=str(i))
            time.sleep(1 / 15)
        span = time.monotonic() - t0
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and got["local"].count("camera/image") < 30:
            time.sleep(0.05)
        time.sleep(0.5)  # what is still on its way to the station
    finally:
        for b in reversed(buses):
            b.close()
    frames = got["remote"].count("camera/image")
    assert got["local"].count("camera/image") == 30
    assert [t for t in got["remote"] if t.isdigit()] == [str(i) for i in range(30)]  # all, in order
    assert 1 <= frames <= math.ceil(span * 5) + 1, (frames, span)
