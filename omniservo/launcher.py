"""The launcher: starts the processes of a run, watches them, and stops them in a safe order.

Every process is ``python -m omniservo.nodes.<node>`` started with :class:`subprocess.Popen` in its own
session (a terminal's Ctrl-C reaches only the launcher, which then stops the others in order), with its
stdout and stderr in ``<run_dir>/<name>.log``. The launcher's own bus session listens on
``tcp/127.0.0.1:<free port>``; every node connects to it (see :mod:`omniservo.bus`).

Supervision (:meth:`Launcher.check`): a process that exits, or whose heartbeat (published from its main
loop) is older than ``heartbeat_timeout`` s once running, or that does not report running within
``startup_timeout`` s, is a failure. While the launcher's own session is down (:meth:`Launcher.restart_bus`:
the bus peer the others dial restarts on the same endpoint) no heartbeat can arrive, so heartbeat ages
count from its return, not across the gap. :meth:`Launcher.stop` stops the **driver first** (SIGTERM: it sends
zero velocity and closes the base before it exits; SIGKILL after ``term_timeout``), then the other
processes in reverse start order, the recorder last so the log holds everyone's last words.

Across machines (``omniservo run`` with a launch file's ``hosts:``) one launcher runs on each host: its
session is that host's zenoh router (``bus``), its processes are the router's clients on loopback
(``node_bus``), and the nodes of the other hosts are **watched** (:meth:`Launcher.watch`): the launcher
waits for them to report running, and a remote node whose heartbeat is older than ``link_timeout`` s
(the link to its host is down) or that reports "stopped" ends the run on this host too. A node started
by hand (``omniservo node``) is a launcher of one process, a client of another host's router.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from omniservo import messages as M
from omniservo.bus import Bus, BusConfig, BusError, free_port

DRIVER = "driver"
RECORDER = "recorder"


@dataclass
class ProcSpec:
    """One process of a run: ``name`` (also its heartbeat name), ``module`` (``omniservo.nodes.x``), args.

    ``bus``: this process's bus configuration instead of the default (a peer that dials the launcher's
    endpoint), e.g. a client that reaches the bus through one link; its run id must be the run's."""

    name: str
    module: str
    args: list[str] = field(default_factory=list)
    bus: BusConfig | None = None


@dataclass
class ProcState:
    spec: ProcSpec
    popen: subprocess.Popen
    log_path: Path
    started: float  #: monotonic
    last_heartbeat: float | None = None  #: monotonic
    heartbeat: M.Heartbeat | None = None
    running: bool = False
    running_at: float | None = None  #: monotonic, the first heartbeat that said "running"
    stopped_by_us: bool = False
    signalled: bool = False
    t_signal: float = 0.0


@dataclass
class RemoteState:
    """A node of another host, known only by its heartbeats."""

    host: str
    last_heartbeat: float | None = None  #: monotonic
    heartbeat: M.Heartbeat | None = None
    running: bool = False
    stopped: bool = False  #: it said "stopped": it ended (its host's run is over)


@dataclass(frozen=True)
class Failure:
    """Why a run failed: which process and what happened; ``host``: the other host it ran on, if any."""

    process: str
    reason: str
    log_tail: str = ""
    host: str = ""

    def __str__(self) -> str:
        where = f" on host {self.host!r}" if self.host else ""
        return f"process {self.process!r}{where} {self.reason}"


def kind(name: str) -> str:
    """What a process is: its name up to a dot (``recorder.robot`` is a recorder)."""
    return name.split(".", 1)[0]


def _describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with status {code}"


def tail(path: Path, lines: int = 8) -> str:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return ""
    return "\n".join(text.rstrip().splitlines()[-lines:])


class Launcher:
    """Starts and supervises the processes of one run (see the module docstring)."""

    def __init__(
        self,
        run_id: str,
        run_dir: str | os.PathLike[str],
        *,
        startup_timeout: float = 40.0,
        heartbeat_timeout: float = 2.5,
        term_timeout: float = 5.0,
        host: str = "127.0.0.1",
        bus: BusConfig | None = None,
        node_bus: BusConfig | None = None,
        link_timeout: float = 5.0,
    ):
        """``bus``: the launcher's own session instead of a peer on ``tcp/<host>:<free port>``; its run id
        must be ``run_id``, and its first ``tcp/`` listen endpoint is the one the nodes dial (across
        machines: the host's router). ``node_bus``: the bus of every process started (default: a peer, or
        with a router ``bus`` a client, dialling :attr:`endpoint`)."""
        self.run_id = run_id
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.startup_timeout = startup_timeout
        self.heartbeat_timeout = heartbeat_timeout
        self.term_timeout = term_timeout
        self.link_timeout = link_timeout
        if bus is None:
            self.port = free_port(host)
            self.endpoint: str | None = f"tcp/{host}:{self.port}"
            bus = BusConfig(run_id=run_id, listen=(self.endpoint,))
        else:
            if bus.run_id != run_id:
                raise ValueError(f"launcher bus run id {bus.run_id!r} is not the run's {run_id!r}")
            self.endpoint = next((e for e in bus.listen if e.startswith("tcp/")), None)
            self.port = int(self.endpoint.rsplit(":", 1)[1]) if self.endpoint else 0
        self.bus_cfg = bus
        self.node_bus = node_bus
        self.bus = Bus(bus)
        if self.endpoint:  # for `omniservo stop --run-dir` on this host
            (self.run_dir / "bus.txt").write_text(f"{self.endpoint} {run_id}\n")
        self.procs: dict[str, ProcState] = {}
        self.remote: dict[str, RemoteState] = {}
        self.seen: dict[str, M.Heartbeat] = {}  #: the last heartbeat of every node heard, ours or not
        self._lock = threading.Lock()
        self.failure: Failure | None = None
        self.stop_log: list[str] = []
        self.bus_back: float | None = None  #: monotonic, when the session came back from restart_bus
        self.bus.subscribe_messages("heartbeat/**", self._on_heartbeat)

    # -- starting -------------------------------------------------------------------------------
    def node_args(self, spec: ProcSpec | None = None) -> list[str]:
        """The bus arguments of a process: ``spec.bus`` when given, else a peer dialling our endpoint."""
        if spec is not None and spec.bus is not None:
            if spec.bus.run_id != self.run_id:
                raise ValueError(
                    f"process {spec.name!r}: bus run id {spec.bus.run_id!r} is not the run's {self.run_id!r}"
                )
            return spec.bus.to_args()
        if self.node_bus is not None:
            return self.node_bus.to_args()
        if self.endpoint is None:
            raise ValueError("this launcher listens nowhere: give node_bus")
        mode = "client" if self.bus_cfg.mode == "router" else "peer"
        return BusConfig(run_id=self.run_id, connect=(self.endpoint,), mode=mode).to_args()

    def start(self, spec: ProcSpec) -> ProcState:
        log_path = self.run_dir / f"{spec.name}.log"
        logf = open(log_path, "wb")  # noqa: SIM115 - owned by the child from here on
        env = dict(os.environ, OMNISERVO_LAUNCHED="1", PYTHONUNBUFFERED="1")
        # One process per stage already spreads the load over the cores: a multithreaded BLAS in each
        # of them only fights the others (a tall SVD measured 10-20x slower on 2 loaded cores).
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env.setdefault(var, "1")
        cmd = [sys.executable, "-m", spec.module, *self.node_args(spec), *spec.args]
        popen = subprocess.Popen(
            cmd,
            stdout=logf,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
        )
        logf.close()
        st = ProcState(spec=spec, popen=popen, log_path=log_path, started=time.monotonic())
        with self._lock:
            self.procs[spec.name] = st
        return st

    def start_all(self, specs: list[ProcSpec], first: tuple[str, ...] = ("recorder",),
                  remote_wait: float = 0.0, on_wait=None,
                  last: tuple[str, ...] = ("camera",)) -> Failure | None:
        """Start every process in three stages, each waited for before the next: those of a kind named
        in ``first`` (the recorder: once running it has subscribed to every topic, so the log holds a run
        from its first frame), and watched nodes of those kinds on other hosts (for up to ``remote_wait``
        s; ``on_wait(missing)`` is called meanwhile); then the others; then those of a kind in ``last``
        (the camera: a recorded folder or video streams from its first moment and would run out, or a
        live camera's first frames be lost, while the vision process is still loading its goal). Then
        every watched node must report running. Returns the first failure, or None when all of them run."""
        stages = (
            [s for s in specs if kind(s.name) in first],
            [s for s in specs if kind(s.name) not in first and kind(s.name) not in last],
            [s for s in specs if kind(s.name) in last and kind(s.name) not in first],
        )
        for i, stage in enumerate(stages):
            for spec in stage:
                self.start(spec)
            if stage or i == len(stages) - 1:
                failure = self.wait_running()
                if failure is not None:
                    return failure
            if i == 0:
                remote_first = tuple(n for n in self.remote if kind(n) in first)
                if remote_first:
                    failure = self.wait_remote(remote_first, remote_wait, on_wait)
                    if failure is not None:
                        return failure
        if self.remote:
            return self.wait_remote(None, remote_wait, on_wait)
        return None

    def watch(self, nodes: dict[str, str]) -> None:
        """Follow the nodes of other hosts (name -> host) by their heartbeats (see the module docstring)."""
        with self._lock:
            for name, host in nodes.items():
                self.remote.setdefault(name, RemoteState(host=host))

    def _on_heartbeat(self, _topic: str, msg: M.Message) -> None:
        assert isinstance(msg, M.Heartbeat)
        with self._lock:
            self.seen[msg.node] = msg
            rs = self.remote.get(msg.node)
            if rs is not None:
                rs.last_heartbeat = time.monotonic()
                rs.heartbeat = msg
                if msg.state == "running":
                    rs.running = True
                elif msg.state == "stopped" and rs.running:
                    rs.stopped = True
                return
            st = self.procs.get(msg.node)
            if st is None:
                return
            st.last_heartbeat = time.monotonic()
            st.heartbeat = msg
            if msg.state == "running" and not st.running:
                st.running = True
                st.running_at = st.last_heartbeat

    def counter(self, name: str, key: str, default: float = 0.0) -> float:
        with self._lock:
            st = self.procs.get(name)
            hb = st.heartbeat if st else None
            if st is None and name in self.remote:
                hb = self.remote[name].heartbeat
        return hb.counter(key, default) if hb else default

    def all_running(self, names: tuple[str, ...] | None = None) -> bool:
        """Every process started here, and every watched node (or those of ``names``), reports running."""
        with self._lock:
            local = all(st.running for st in self.procs.values())
            remote = [rs.running for n, rs in self.remote.items() if names is None or n in names]
        return local and all(remote)

    def missing(self, names: tuple[str, ...] | None = None) -> dict[str, list[str]]:
        """Watched nodes (of ``names``) not running yet, by host."""
        out: dict[str, list[str]] = {}
        with self._lock:
            for n, rs in self.remote.items():
                if not rs.running and (names is None or n in names):
                    out.setdefault(rs.host, []).append(n)
        return out

    def wait_remote(self, names: tuple[str, ...] | None, timeout: float, on_wait=None) -> Failure | None:
        """Wait until the watched nodes (of ``names``; None: all) report running, while checking the local
        processes. A failure, or, after ``timeout`` s, a failure naming the hosts still missing."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            f = self.check()
            if f is not None:
                return f
            if not self.missing(names):
                return None
            if on_wait is not None:
                on_wait(self.missing(names))
            time.sleep(0.05)
        miss = self.missing(names)
        if not miss:
            return None
        host, nodes = next(iter(miss.items()))
        self.failure = Failure(nodes[0], f"not heard within {timeout:g} s (host {host!r}: "
                               f"{', '.join(nodes)} missing)", host=host)
        return self.failure

    def _connecting(self, st: ProcState, now: float) -> bool:
        """A process not running yet that heartbeats ``connecting``: it waits for its hardware (a
        vehicle that has just been switched on may take its arming timeout, 90 s). The startup timeout
        does not apply to it; its own connect timeout bounds the wait, and its heartbeat must go on."""
        seen = st.last_heartbeat
        return (not st.running and st.heartbeat is not None and st.heartbeat.state == "connecting"
                and seen is not None and now - seen <= self.heartbeat_timeout)

    def wait_running(self, timeout: float | None = None, on_wait=None) -> Failure | None:
        """Wait until every process reports running; a failure (or the startup timeout) is returned. A
        process still connecting to its hardware (see :meth:`_connecting`) is waited for."""
        deadline = time.monotonic() + (timeout if timeout is not None else self.startup_timeout)
        while True:
            f = self.check()
            if f is not None:
                return f
            now = time.monotonic()
            if now >= deadline:
                with self._lock:
                    late = [st for st in self.procs.values() if not st.running]
                if late and not all(self._connecting(st, now) for st in late):
                    break
            with self._lock:
                ok = all(st.running for st in self.procs.values())
            if ok:
                return None
            if on_wait is not None:
                on_wait()
            time.sleep(0.05)
        with self._lock:
            late = [n for n, st in self.procs.items() if not st.running]
        self.failure = Failure(
            late[0] if late else "?",
            f"did not report running within {timeout if timeout is not None else self.startup_timeout:g} s",
            tail(self.procs[late[0]].log_path) if late else "",
        )
        return self.failure

    # -- the launcher's own session --------------------------------------------------------------
    def restart_bus(self, pause: float = 0.0, rejoin_timeout: float = 2.0) -> float:
        """Close the launcher's bus session, wait ``pause`` s, open it again on the same endpoint (the
        nodes dial it again by themselves; every subscription is declared again). Supervision does not
        count the gap: heartbeat ages start again from the return (:attr:`bus_back`). Returns the seconds
        it was down, once as many peers as before have dialled it again (at most ``rejoin_timeout`` s
        later), and says so on the bus's log."""
        peers = len(self.bus.peers())
        try:
            down = self.bus.restart(pause)
        except BusError as e:  # the run cannot be supervised any more: a failure, named
            self.failure = Failure("launcher", f"could not reopen its bus session: {e}")
            raise
        with self._lock:
            self.bus_back = time.monotonic()
        self.bus.wait_for_peers(peers, timeout=rejoin_timeout)
        try:
            self.bus.send("log", M.Log, level=30, node="launcher",
                          text=f"bus session restarted on {self.endpoint} (down {down:.2f} s)")
        except Exception:  # the log line is a courtesy; the restart happened
            pass
        return down

    # -- supervision ----------------------------------------------------------------------------
    def check(self) -> Failure | None:
        """The first failure seen (a process exited, or its heartbeat stopped), else None."""
        if self.failure is not None:
            return self.failure
        now = time.monotonic()
        bus_down = self.bus.down
        with self._lock:
            items = list(self.procs.items())
            back = self.bus_back
        for name, st in items:
            code = st.popen.poll()
            if code is not None and not st.stopped_by_us:
                self.failure = Failure(name, _describe_exit(code), tail(st.log_path))
                return self.failure
            seen = st.last_heartbeat
            if seen is not None and back is not None:
                seen = max(seen, back)
            if st.running and seen is not None and not bus_down and now - seen > self.heartbeat_timeout:
                self.failure = Failure(
                    name,
                    f"stopped publishing: no heartbeat for {now - seen:.1f} s "
                    "(the process is alive: hung, or cut off from the bus)",
                    tail(st.log_path),
                )
                return self.failure
            if not st.running and not self._connecting(st, now) and now - st.started > self.startup_timeout:
                try:  # a process that gave up on its own is on its way out: say why it did
                    code = st.popen.wait(timeout=1.0)
                except subprocess.TimeoutExpired:
                    code = None
                if code is not None:
                    self.failure = Failure(name, _describe_exit(code), tail(st.log_path))
                    return self.failure
                self.failure = Failure(
                    name, f"did not report running within {self.startup_timeout:g} s", tail(st.log_path)
                )
                return self.failure
        with self._lock:
            remote = list(self.remote.items())
        for name, rs in remote:
            if rs.stopped:
                self.failure = Failure(name, "stopped (its host ended the run)", host=rs.host)
                return self.failure
            seen = rs.last_heartbeat
            if seen is not None and back is not None:
                seen = max(seen, back)
            if rs.running and seen is not None and not bus_down and now - seen > self.link_timeout:
                self.failure = Failure(
                    name, f"not heard for {now - seen:.1f} s (the link to host {rs.host!r} is down?)",
                    host=rs.host,
                )
                return self.failure
        return None

    # -- stopping -------------------------------------------------------------------------------
    def _terminate(self, st: ProcState) -> str:
        st.stopped_by_us = True
        p = st.popen
        if p.poll() is not None:
            return f"{st.spec.name}: already exited ({_describe_exit(p.returncode)})"
        t0 = time.monotonic()
        try:
            if not st.signalled:
                st.signalled = True
                st.t_signal = t0
                p.send_signal(signal.SIGTERM)
            t0 = st.t_signal
            p.wait(timeout=self.term_timeout)
            return (
                f"{st.spec.name}: stopped in {time.monotonic() - t0:.2f} s ({_describe_exit(p.returncode)})"
            )
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5.0)
            return f"{st.spec.name}: did not stop within {self.term_timeout:g} s after SIGTERM; killed"

    def stop(self, reason: str = "", after_driver: Callable[[], str] | None = None) -> list[str]:
        """Driver first (the base is stopped before anything else), then the others in reverse start
        order, the recorder last. ``after_driver()``, called once the driver has stopped and before the
        others, may wait (the base still decelerates; the log should show it) and returns a line for
        the list, or "". Returns one line per process."""
        with self._lock:
            order = list(self.procs.values())
        first = [st for st in order if kind(st.spec.name) == DRIVER]
        last = [st for st in order if kind(st.spec.name) == RECORDER]
        middle = [st for st in reversed(order) if st not in first and st not in last]
        if reason:
            try:
                self.bus.send("log", M.Log, level=30, node="launcher", text=f"stopping: {reason}")
            except Exception:
                pass
        lines = []
        for st in first:
            lines.append(self._terminate(st))
        if after_driver is not None:
            extra = after_driver()
            if extra:
                lines.append(extra)
        for st in middle:
            st.stopped_by_us = True
            if st.popen.poll() is None:
                st.signalled = True
                st.t_signal = time.monotonic()
                st.popen.send_signal(signal.SIGTERM)
        for st in middle:
            lines.append(self._terminate(st))
        if last:
            time.sleep(0.3)  # the recorder gets the others' last messages
        for st in last:
            lines.append(self._terminate(st))
        self.stop_log = lines
        return lines

    def close(self) -> None:
        for st in self.procs.values():
            if st.popen.poll() is None:
                st.stopped_by_us = True
                st.popen.kill()
                st.popen.wait(timeout=5.0)
        self.bus.close()

    def __enter__(self) -> Launcher:
        return self

    def __exit__(self, *exc: object) -> None:
        if any(st.popen.poll() is None for st in self.procs.values()):
            self.stop("launcher exiting")
        self.close()
