"""The bus: eclipse-zenoh publish/subscribe of message bytes between the processes of one run.

Scheme (loopback by default, the same code across machines):

* every process opens a zenoh session in **peer** mode with **multicast scouting off**;
* the launcher's session listens on one explicit endpoint (``tcp/127.0.0.1:<port>``, a free port chosen
  per run); every other process connects to it and listens on its own ``tcp/127.0.0.1:0`` (a port the OS
  picks), so zenoh's gossip lets peers reach each other directly and data does not hop through the
  launcher; if the launcher goes away the others still talk to each other;
* every key is ``omniservo/<run_id>/<topic>``: two runs on one machine never see each other's data, even
  when their sessions are connected;
* a link that breaks is dialled again (``connect/retry``: first after 0.1 s, then doubling up to 0.5 s,
  for ever): a peer that restarts on the same endpoint, or a cable or radio link that comes back, is
  reconnected within about 0.5 s of its return (zenoh's default back-off reaches 4 s, longer than the
  launcher's heartbeat timeout). Samples published while a link is down are not delivered later.

A node that must reach the bus through one link only (a robot's computer on a radio link, behind a
firewall) runs as a zenoh **client** of the launcher's session (``--bus-mode client``, ``listen`` unused):
the launcher's peer routes for its clients, so everything the node sends and receives crosses that one
link. The fault campaign uses this to cut the driver off the bus with a TCP relay
(:mod:`sim_hw.tcp_relay`) without touching the driver.

Across machines (a launch file with ``hosts:``, see docs/design.md "Across machines") each host's launcher
session is a zenoh **router** (``--bus-mode router``): it listens on the host's address with TLS and on a
loopback port for its own nodes, which are its clients; a host dials the routers of the hosts listed
before it. Gossip is off for routers: every link is one the configuration names.

**Security by default off loopback.** A session refuses (:class:`BusError`, before zenoh opens anything)
to listen on or connect to an endpoint that is not a loopback address unless it is a ``tls/`` endpoint
and the session has the run's certificates (:class:`omniservo.certs.TlsFiles`: ``--bus-ca``,
``--bus-cert``, ``--bus-key``): zenoh's TLS transport with mutual authentication (``enable_mtls``), so a
peer must present a certificate signed by the run's CA or the link is never made, and the name of the
host dialled is checked against its certificate (``verify_name_on_connect``). The files are checked
before the session opens (:func:`omniservo.certs.check_host_files`: expired, from another CA, a key
readable by others, a key of another certificate: one line naming the file). ``0.0.0.0`` is not loopback.

**Control traffic never waits behind camera frames** (:func:`topic_qos`, docs/design.md "Across
machines"): every publication has a zenoh priority by its topic (the e-stop ``REAL_TIME``; measurements,
velocity commands and restart requests ``INTERACTIVE_HIGH``, sent at once without batching, *express*;
heartbeats and the guard's state ``DATA_HIGH``; camera frames ``DATA_LOW``, dropped rather than queued
under congestion; the rest ``DATA``), so in every send queue the control messages go first. Between the
hosts of a run that is not enough, because a TCP stream delivers in order: a measurement written after
a frame waits until every segment of the frame has arrived, retransmissions included. So a router dials
each other host's router over **two links** (:func:`priority_links`: ``?prio=1-3`` for the e-stop and
the measurement → command path, ``?prio=4-7`` for heartbeats, telemetry and frames), and a loss on the
bulk link holds up nothing of the control path. And a router sends at most ``frames_hz`` camera frames
per second over its TLS links (zenoh's downsampling on egress; :attr:`BusConfig.frames_hz`): the
robot's own nodes get every frame, a workstation's recorder and live view as many as the run asks
(``bus.frames`` of the launch file).

Payloads are the CDR bytes of :mod:`omniservo.messages`; seq, stamp and type travel in the zenoh
attachment (:func:`omniservo.messages.envelope`).
"""

from __future__ import annotations

import ipaddress
import json
import os
import re
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import zenoh

from omniservo import messages as M
from omniservo.certs import CertError, TlsFiles, check_host_files

PREFIX = "omniservo"
_RUN_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_TOPIC = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$")

MODES = ("peer", "client", "router")
#: Reconnect back-off of the links this session dials (ms): first retry, cap, growth factor.
RETRY_INIT_MS = 100
RETRY_MAX_MS = 500
RETRY_FACTOR = 2
REOPEN_TIMEOUT = 5.0  #: s :meth:`Bus.restart` keeps trying to listen on its endpoints again

_log_initialised = False

#: The topic of the camera frames (large, useful only when fresh: low priority, dropped under congestion,
#: rate-limited to other hosts).
FRAMES = "camera/image"
#: zenoh's priorities as numbers (1 highest): a link between two hosts' routers carries a range of them.
CONTROL_PRIOS = "1-3"  #: REAL_TIME .. INTERACTIVE_LOW: the stop and the measurement → command path
BULK_PRIOS = "4-7"  #: DATA_HIGH .. BACKGROUND: heartbeats, the guard's state, telemetry, the frames


@dataclass(frozen=True)
class TopicQos:
    """How a topic's samples are sent: zenoh priority, express (no batching), dropped under congestion."""

    priority: zenoh.Priority
    express: bool = False
    drop: bool = False


_QOS: dict[str, TopicQos] = {
    "estop": TopicQos(zenoh.Priority.REAL_TIME, express=True),
    "controller/cmd_vel": TopicQos(zenoh.Priority.INTERACTIVE_HIGH, express=True),
    "vision/measurement": TopicQos(zenoh.Priority.INTERACTIVE_HIGH, express=True),
    "controller/restart": TopicQos(zenoh.Priority.INTERACTIVE_HIGH, express=True),
    "guard/state": TopicQos(zenoh.Priority.DATA_HIGH),  # the controller holds on it (seconds)
    FRAMES: TopicQos(zenoh.Priority.DATA_LOW, drop=True),
}


def topic_qos(topic: str) -> TopicQos:
    """The priority, express flag and congestion control of a topic's publications (module docstring):
    the stop and the measurement → command path first, then heartbeats (supervision), then the rest,
    the camera frames last."""
    q = _QOS.get(topic)
    if q is not None:
        return q
    if topic.startswith("heartbeat/"):
        return TopicQos(zenoh.Priority.DATA_HIGH)
    return TopicQos(zenoh.Priority.DATA)


def priority_links(endpoint: str) -> tuple[str, str]:
    """The two endpoints a router dials for one other host's router: one link for the control traffic,
    one for the frames (module docstring). An endpoint with its own ``?`` metadata is refused."""
    if "?" in endpoint:
        raise BusError(f"endpoint {endpoint!r}: expected no '?' metadata (the priorities are set here)")
    return f"{endpoint}?prio={CONTROL_PRIOS}", f"{endpoint}?prio={BULK_PRIOS}"


class BusError(RuntimeError):
    """The bus could not be opened, or a key or payload was not what was expected."""


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` right now (the OS's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def new_run_id() -> str:
    """A run id: UTC time plus the pid, e.g. ``20261214T133500-4242``."""
    return time.strftime("%Y%m%dT%H%M%S", time.gmtime()) + f"-{os.getpid()}"


def check_run_id(run_id: str) -> str:
    if not _RUN_ID.match(run_id):
        raise BusError(f"run id {run_id!r}: expected 1-64 characters of letters, digits, '_', '.', '-'")
    return run_id


def key(run_id: str, topic: str) -> str:
    """``omniservo/<run_id>/<topic>``."""
    check_run_id(run_id)
    if not _TOPIC.match(topic):
        raise BusError(f"topic {topic!r}: expected '/'-separated words of letters, digits, '_', '.', '-'")
    return f"{PREFIX}/{run_id}/{topic}"


_ENDPOINT = re.compile(r"^(?P<proto>[a-z0-9]+)/(?P<addr>[^?#]+?)(?P<rest>[?#].*)?$")


def split_endpoint(endpoint: str) -> tuple[str, str, int]:
    """``tls/10.0.0.2:7447`` → ``("tls", "10.0.0.2", 7447)`` (IPv6 addresses in brackets: ``[::1]:7447``)."""
    m = _ENDPOINT.match(endpoint)
    if not m or ":" not in m["addr"]:
        raise BusError(f"endpoint {endpoint!r}: expected PROTOCOL/ADDRESS:PORT, e.g. tls/192.168.1.10:7447")
    host, _, port = m["addr"].rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    try:
        p = int(port)
    except ValueError:
        p = -1
    if not host or not 0 <= p <= 65535:
        raise BusError(f"endpoint {endpoint!r}: expected PROTOCOL/ADDRESS:PORT with a port 0-65535")
    return m["proto"], host, p


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``; False for everything else (``0.0.0.0`` included)."""
    if host.lower() in ("localhost", "localhost."):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a DNS name: another host as far as we can tell


def check_endpoint(endpoint: str, tls: TlsFiles | None, verb: str) -> None:
    """Refuse (:class:`BusError`) a non-loopback endpoint unless it is ``tls/`` with the run's certificates,
    and a ``tls/`` endpoint without them (see the module docstring). ``verb``: "listen on" / "connect to"."""
    proto, host, _ = split_endpoint(endpoint)
    if proto not in ("tcp", "tls"):
        raise BusError(f"refusing to {verb} {endpoint}: protocol {proto!r}; expected tcp (loopback) or tls")
    if proto == "tls" and tls is None:
        raise BusError(f"refusing to {verb} {endpoint}: a tls/ endpoint needs the run's certificates "
                       "(--bus-ca, --bus-cert, --bus-key; made by `omniservo bus certs`)")
    if not is_loopback(host) and proto != "tls":
        raise BusError(
            f"refusing to {verb} {endpoint}: not a loopback address and not authenticated; use "
            f"tls/{endpoint.split('/', 1)[1]} with the run's certificates (`omniservo bus certs`)"
        )


@dataclass(frozen=True)
class BusConfig:
    """Where a session listens and what it connects to (zenoh endpoints, e.g. ``tcp/127.0.0.1:7447``).

    ``mode`` "peer" (the default), "client" (listens nowhere, reaches the bus only through the sessions in
    ``connect``) or "router" (a host's launcher across machines; see the module docstring). ``tls``: the
    run's CA and this host's certificate and key, required for every endpoint off loopback."""

    run_id: str
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    connect: tuple[str, ...] = ()
    mode: str = "peer"
    tls: TlsFiles | None = None
    #: s to reach the ``connect`` endpoints at open before :class:`BusError` (None: keep trying, in the
    #: background for a peer or router; a client's open waits until it is connected)
    connect_timeout: float | None = None
    #: camera frames per second this session sends over its TLS links (None: every frame; 0: none);
    #: for a host's router (in the ``omniservo run`` process, never a child's command line), so another
    #: host gets fewer frames than the robot's own nodes
    frames_hz: float | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise BusError(f"bus mode {self.mode!r}: expected one of {', '.join(MODES)}")
        if self.frames_hz is not None and not (self.frames_hz >= 0 and self.frames_hz < float("inf")):
            raise BusError(f"frames per second {self.frames_hz!r}: expected a finite number >= 0")
        if self.mode == "client":
            if not self.connect:
                raise BusError("bus mode 'client' needs at least one endpoint to connect to")
            object.__setattr__(self, "listen", ())  # a client listens nowhere
        for e in self.listen:
            check_endpoint(e, self.tls, "listen on")
        for e in self.connect:
            check_endpoint(e, self.tls, "connect to")

    def to_args(self) -> list[str]:
        """Command-line arguments that rebuild this config in a child process (see :func:`add_bus_args`)."""
        args = ["--run-id", self.run_id]
        if self.mode != "peer":
            args += ["--bus-mode", self.mode]
        for e in self.listen:
            args += ["--listen", e]
        for e in self.connect:
            args += ["--connect", e]
        if self.tls is not None:  # paths only: the bytes never leave their files
            t = self.tls
            args += ["--bus-ca", str(t.ca), "--bus-cert", str(t.cert), "--bus-key", str(t.key)]
        if self.connect_timeout is not None:
            args += ["--bus-connect-timeout", repr(float(self.connect_timeout))]
        return args


def add_bus_args(parser) -> None:
    """Add ``--run-id``, ``--listen``, ``--connect``, ``--bus-mode`` and the TLS files to a parser."""
    parser.add_argument("--run-id", required=True, help="the run's id (keys are omniservo/<run_id>/...)")
    parser.add_argument("--listen", action="append", default=None, help="zenoh endpoint to listen on")
    parser.add_argument("--connect", action="append", default=None, help="zenoh endpoint to connect to")
    parser.add_argument(
        "--bus-mode",
        choices=MODES,
        default="peer",
        help="peer (default: meshed with the other processes), client (only through --connect) or router",
    )
    parser.add_argument("--bus-connect-timeout", type=float, metavar="S",
                        help="s to reach --connect at start before failing (default: keep trying)")
    add_tls_args(parser)


def add_tls_args(parser) -> None:
    """``--bus-ca``, ``--bus-cert``, ``--bus-key``: the run's CA and this host's certificate and key."""
    parser.add_argument("--bus-ca", metavar="FILE", help="the run's CA certificate (for tls/ endpoints)")
    parser.add_argument("--bus-cert", metavar="FILE", help="this host's certificate (signed by the CA)")
    parser.add_argument("--bus-key", metavar="FILE", help="this host's private key (mode 0600)")


def tls_from_args(args) -> TlsFiles | None:
    given = [getattr(args, k, None) for k in ("bus_ca", "bus_cert", "bus_key")]
    if not any(given):
        return None
    if not all(given):
        raise BusError("--bus-ca, --bus-cert and --bus-key go together (the run's CA, this host's "
                       "certificate and its key)")
    return TlsFiles(*(Path(g) for g in given))


def config_from_args(args) -> BusConfig:
    mode = getattr(args, "bus_mode", "peer") or "peer"
    return BusConfig(
        run_id=args.run_id,
        listen=() if mode == "client" else tuple(args.listen or ("tcp/127.0.0.1:0",)),
        connect=tuple(args.connect or ()),
        mode=mode,
        tls=tls_from_args(args),
        connect_timeout=getattr(args, "bus_connect_timeout", None),
    )


def _zenoh_config(cfg: BusConfig) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if cfg.mode == "router":  # only the links the launch file names (see the module docstring)
        conf.insert_json5("scouting/gossip/enabled", "false")
        # two links per other host's router: control and frames (priority_links)
        conf.insert_json5("transport/unicast/max_links", "2")
    if cfg.frames_hz is not None:
        conf.insert_json5("downsampling", json.dumps([{
            "id": "frames_to_other_hosts",
            "link_protocols": ["tls"],
            "flows": ["egress"],
            "messages": ["put"],
            "rules": [{"key_expr": key(cfg.run_id, FRAMES), "freq": float(cfg.frames_hz)}],
        }]))
    if cfg.tls is not None:
        t = cfg.tls
        conf.insert_json5(
            "transport/link/tls",
            json.dumps(
                {
                    "root_ca_certificate": str(t.ca),
                    "listen_certificate": str(t.cert),
                    "listen_private_key": str(t.key),
                    "connect_certificate": str(t.cert),
                    "connect_private_key": str(t.key),
                    "enable_mtls": True,
                    "verify_name_on_connect": True,
                    "close_link_on_expiration": True,
                }
            ),
        )
    conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if cfg.connect_timeout is None:
        # Keep trying to reach the launcher's endpoint while it starts, instead of failing at open.
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
    else:
        conf.insert_json5("connect/timeout_ms", str(max(1, int(cfg.connect_timeout * 1000))))
        conf.insert_json5("connect/exit_on_failure", "true")
    # ... and after a link breaks, dial again soon (see the module docstring).
    conf.insert_json5(
        "connect/retry",
        json.dumps(
            {
                "period_init_ms": RETRY_INIT_MS,
                "period_max_ms": RETRY_MAX_MS,
                "period_increase_factor": RETRY_FACTOR,
            }
        ),
    )
    return conf


Callback = Callable[["Received"], None]


@dataclass(frozen=True)
class Received:
    """One sample as it came off the bus: the payload bytes unchanged, plus the envelope."""

    topic: str  #: relative to omniservo/<run_id>/
    payload: bytes  #: CDR bytes, exactly as published
    seq: int
    stamp: int  #: ns since the Unix epoch (the message's stamp)
    type_name: str  #: short type name (messages.TYPES)
    receive_ns: int  #: ns since the Unix epoch, when this process got it

    def decode(self) -> M.Message:
        return M.decode(self.type_name, self.payload, seq=self.seq)


class MessageBus:
    """What a bus does with messages on top of its ``publish_raw``, ``subscribe`` and ``next_seq``: the
    live :class:`Bus` and the lockstep :class:`omniservo.lockstep.simbus.SimBus` share it (they differ in
    the transport and in the clock that stamps :meth:`send`, :meth:`now_ns`)."""

    def now_ns(self) -> int:
        return M.now_ns()

    def publish(self, topic: str, msg: M.Message) -> bytes:
        """Encode and publish ``msg`` on ``topic``; returns the bytes sent. Its seq must be set by the
        caller (use :meth:`next_seq`, or :meth:`send`)."""
        payload = M.encode(msg)
        self.publish_raw(topic, payload, msg.seq, msg.stamp, type(msg).__name__)
        return payload

    def send(self, topic: str, cls: type[M.Message], **fields) -> M.Message:
        """Build a message with the next seq for ``topic`` (and ``stamp`` now unless given), publish it."""
        fields.setdefault("stamp", self.now_ns())
        msg = cls(seq=self.next_seq(topic), **fields)
        self.publish(topic, msg)
        return msg

    def subscribe_messages(self, topic: str, callback: Callable[[str, M.Message], None]) -> None:
        """Like ``subscribe``, decoding each sample; undecodable samples are dropped."""

        def cb(r: Received) -> None:
            try:
                msg = r.decode()
            except M.MessageError:
                return
            callback(r.topic, msg)

        self.subscribe(topic, cb)


class Bus(MessageBus):
    """One process's connection to the run's bus. Thread-safe for publishing.

    ``publish(topic, msg)`` encodes and sends; ``publish_raw`` sends bytes as they are (replay);
    ``subscribe(topic, callback)`` calls ``callback(Received)`` on zenoh's thread for each sample
    (``topic`` may end in ``/**`` or be ``**``). Callbacks must be short: hand work to your own loop.
    """

    def __init__(self, cfg: BusConfig):
        global _log_initialised
        if not _log_initialised:
            zenoh.init_log_from_env_or("error")
            _log_initialised = True
        self.cfg = cfg
        self.run_id = check_run_id(cfg.run_id)
        self._prefix = f"{PREFIX}/{self.run_id}/"
        self._session = self._open()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._never_block = False
        self._subscribers: list[zenoh.Subscriber] = []
        self._handlers: list[tuple[str, Callable[[zenoh.Sample], None]]] = []  #: to declare again
        self._seq = M.SeqCounter()
        self._lock = threading.Lock()
        self._closed = False
        self._down = False  #: between the two halves of :meth:`restart`

    def _open(self) -> zenoh.Session:
        cfg = self.cfg
        if cfg.tls is not None:
            try:
                check_host_files(cfg.tls)
            except CertError as e:
                raise BusError(f"bus certificates: {e}") from None
        try:
            return zenoh.open(_zenoh_config(cfg))
        except Exception as e:  # zenoh raises ZError with the reason
            if cfg.connect_timeout is not None and "Unable to connect" in str(e):
                raise BusError(
                    f"cannot reach {', '.join(cfg.connect)} within {cfg.connect_timeout:g} s (nobody "
                    "answers there, or the TLS handshake was refused: a certificate of another run?)"
                ) from None
            raise BusError(
                f"cannot open the bus (listen {list(cfg.listen)}, connect {list(cfg.connect)}): {e}"
            ) from e

    # -- publishing -----------------------------------------------------------------------------
    def _publisher(self, topic: str) -> zenoh.Publisher:
        pub = self._publishers.get(topic)
        if pub is None:
            # Control topics block rather than drop under a burst; frames drop (a late frame is useless),
            # and so does everything a never-blocking process (the driver) publishes
            q = topic_qos(topic)
            drop = self._never_block or q.drop
            cc = zenoh.CongestionControl.DROP if drop else zenoh.CongestionControl.BLOCK
            pub = self._session.declare_publisher(key(self.run_id, topic), congestion_control=cc,
                                                  priority=q.priority, express=q.express)
            self._publishers[topic] = pub
        return pub

    def never_block(self) -> None:
        """Make every publication of this session drop under congestion instead of waiting.

        For a process whose loop must keep its period whatever the bus does: the driver, whose loop is
        the one that stops the base. A stalled link then loses the driver's telemetry (odometry, status),
        never its loop; zenoh drops only when its send queue is full.
        """
        with self._lock:
            self._never_block = True
            pubs, self._publishers = list(self._publishers.values()), {}
        for pub in pubs:  # declared again on their next publication, dropping
            try:
                pub.undeclare()
            except Exception:  # noqa: BLE001 - a publisher of a closing session
                pass

    def next_seq(self, topic: str) -> int:
        with self._lock:
            return self._seq.next(topic)

    def publish_raw(self, topic: str, payload: bytes, seq: int, stamp: int, type_name: str) -> None:
        """Publish bytes as they are (replay: the logged bytes go out unchanged)."""
        with self._lock:
            if self._closed:
                raise BusError(f"bus of run {self.run_id} is closed; cannot publish on {topic!r}")
            if self._down:
                raise BusError(f"bus of run {self.run_id} is restarting; cannot publish on {topic!r}")
            self._publisher(topic).put(payload, attachment=M.envelope(seq, stamp, type_name))

    # -- subscribing ----------------------------------------------------------------------------
    def subscribe(self, topic: str, callback: Callback) -> None:
        expr = f"{self._prefix}{topic}" if topic != "**" else f"{self._prefix}**"
        prefix = self._prefix

        def handler(sample: zenoh.Sample) -> None:
            t = M.now_ns()
            att = sample.attachment
            try:
                seq, stamp, tname = M.parse_envelope(att.to_bytes() if att is not None else b"")
            except M.MessageError:
                return  # not one of ours: ignore rather than crash zenoh's thread
            k = str(sample.key_expr)
            callback(
                Received(
                    topic=k[len(prefix) :] if k.startswith(prefix) else k,
                    payload=sample.payload.to_bytes(),
                    seq=seq,
                    stamp=stamp,
                    type_name=tname,
                    receive_ns=t,
                )
            )

        with self._lock:
            self._handlers.append((expr, handler))
            if not self._down:
                self._subscribers.append(self._session.declare_subscriber(expr, handler))

    # -- peers ----------------------------------------------------------------------------------
    def peers(self) -> list[str]:
        """The zenoh ids of the peers and routers this session is connected to."""
        if self._down or self._closed:
            return []
        info = self._session.info
        return [str(z) for z in info.peers_zid()] + [str(z) for z in info.routers_zid()]

    def wait_for_peers(self, n: int = 1, timeout: float = 10.0) -> bool:
        """Wait until at least ``n`` peers are connected (True) or ``timeout`` s passed (False)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if len(self.peers()) >= n:
                return True
            time.sleep(0.02)
        return len(self.peers()) >= n

    def _detach(self) -> tuple[list[zenoh.Subscriber], list[zenoh.Publisher], zenoh.Session]:
        """Take the session and what was declared on it (the caller holds the lock)."""
        subs, pubs = self._subscribers, list(self._publishers.values())
        self._subscribers, self._publishers = [], {}
        return subs, pubs, self._session

    @staticmethod
    def _close_session(subs, pubs, session) -> None:
        """Undeclare and close, without the lock: a callback still running may be publishing."""
        for x in (*subs, *pubs):
            try:
                x.undeclare()
            except Exception:  # closing anyway
                pass
        try:
            session.close()
        except Exception:
            pass

    def restart(self, pause: float = 0.0, timeout: float = REOPEN_TIMEOUT) -> float:
        """Close this session, wait ``pause`` s, and open it again with the same configuration: the same
        listen endpoints (so the peers that dial this session find it again on the same port) and every
        subscription declared again, so callers keep their callbacks. Publishing raises :class:`BusError`
        while it is down; nothing received meanwhile is delivered. Returns the seconds it was down.

        This is what a restarted bus peer looks like to the others (the fault campaign's "bus peer
        restarted"); the sequence numbers go on where they were."""
        with self._lock:
            if self._closed:
                raise BusError(f"bus of run {self.run_id} is closed; cannot restart it")
            if self._down:
                raise BusError(f"bus of run {self.run_id} is already restarting")
            self._down = True
            t0 = time.monotonic()
            old = self._detach()
        self._close_session(*old)
        time.sleep(max(0.0, pause))
        deadline = time.monotonic() + timeout
        while True:  # the port may be held for a moment after the close
            try:
                session = self._open()
                break
            except BusError:
                if time.monotonic() >= deadline or self._closed:
                    raise
                time.sleep(0.05)
        with self._lock:
            if self._closed:  # closed from another thread meanwhile
                self._close_session([], [], session)
                return time.monotonic() - t0
            self._session = session
            for expr, handler in self._handlers:
                self._subscribers.append(session.declare_subscriber(expr, handler))
            self._down = False
        return time.monotonic() - t0

    @property
    def down(self) -> bool:
        """True between the close and the reopen of :meth:`restart`."""
        return self._down

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._down:  # restart() is between its close and its reopen: nothing open
                return
            old = self._detach()
        self._close_session(*old)

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_bus(run_id: str, listen: Sequence[str] = ("tcp/127.0.0.1:0",), connect: Sequence[str] = (),
             mode: str = "peer", tls: TlsFiles | None = None) -> Bus:
    return Bus(BusConfig(run_id=run_id, listen=tuple(listen), connect=tuple(connect), mode=mode, tls=tls))
