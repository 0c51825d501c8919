"""Hosts on one machine: Linux network namespaces joined by veth pairs, for runs across "machines" in tests
and benchmarks (root and iproute2's ``ip``; CI runs as root, and ``.ci/run`` installs iproute2 when
``ip`` is missing).

:class:`Hosts` makes namespaces with names of its own (a prefix unique to the process and the moment),
links them (:meth:`Hosts.link`: a veth pair, an address on each end, the loopback up), starts processes in
them (:meth:`Hosts.popen`: ``ip netns exec NS ...``) and removes everything in :meth:`Hosts.close` (also on
a failed test: use it as a context manager or a fixture finalizer): the processes it started (by their
own pids), then the namespaces, which takes their veth ends with them. Nothing is changed outside the
namespaces it made: addresses are on their own links, so they cannot clash with the machine's.

**Each host has its own shared memory** (``/dev/shm``): every process started in a host sees that host's
folder (``/dev/shm/<prefix>-<host>``, bind-mounted in the mount namespace ``ip netns exec`` makes for it)
as ``/dev/shm``, as a process on another machine would. Without it, zenoh's shared-memory transport
(payloads above 3 kB, e.g. camera frames, go through ``/dev/shm`` when both ends are on one machine)
finds the other "machine" on the same memory and sends the frames through it: they never cross the
link between the namespaces (measured: 2 MB through the relay in a run that published 35 MB of frames).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import uuid
from pathlib import Path

SHM = Path("/dev/shm")


class NetnsUnavailable(RuntimeError):
    """This machine cannot make network namespaces (not root, or no ``ip``); the message says which."""


def require() -> str:
    """The path of ``ip``, or :class:`NetnsUnavailable` saying what is missing."""
    ip = shutil.which("ip") or next((p for p in ("/usr/sbin/ip", "/sbin/ip") if os.path.exists(p)), None)
    if ip is None:
        raise NetnsUnavailable("network namespaces need iproute2's `ip` (apt-get install iproute2)")
    if os.geteuid() != 0:
        raise NetnsUnavailable("network namespaces need root (ip netns add)")
    return ip


class Hosts:
    """Network namespaces named ``<prefix>-<host>`` (see the module docstring)."""

    def __init__(self, names: list[str]):
        self.ip = require()
        self.prefix = f"os{uuid.uuid4().hex[:6]}"
        self.ns: dict[str, str] = {}
        self.shm: dict[str, Path] = {}
        self.procs: list[subprocess.Popen] = []
        self._links = 0
        try:
            for n in names:
                full = f"{self.prefix}-{n}"
                self._ip("netns", "add", full)
                self.ns[n] = full
                self._ip("-n", full, "link", "set", "lo", "up")
                shm = SHM / full
                shm.mkdir(mode=0o700)
                os.chmod(shm, 0o1777)  # as /dev/shm itself
                self.shm[n] = shm
        except Exception:
            self.close()
            raise

    def _ip(self, *args: str) -> None:
        p = subprocess.run([self.ip, *args], capture_output=True, text=True, timeout=30)
        if p.returncode != 0:
            raise NetnsUnavailable(f"ip {' '.join(args)}: {p.stderr.strip() or p.returncode}")

    def link(self, a: str, addr_a: str, b: str, addr_b: str, prefix: int = 24) -> None:
        """A veth pair between hosts ``a`` and ``b`` with ``addr_a``/``addr_b`` on its ends."""
        self._links += 1
        va, vb = f"{self.prefix}a{self._links}", f"{self.prefix}b{self._links}"  # <= 15 characters
        self._ip("link", "add", va, "netns", self.ns[a], "type", "veth", "peer", "name", vb,
                 "netns", self.ns[b])
        for ns, dev, addr in ((self.ns[a], va, addr_a), (self.ns[b], vb, addr_b)):
            self._ip("-n", ns, "addr", "add", f"{addr}/{prefix}", "dev", dev)
            self._ip("-n", ns, "link", "set", dev, "up")

    def route(self, host: str, net: str, via: str) -> None:
        self._ip("-n", self.ns[host], "route", "add", net, "via", via)

    def cmd(self, host: str, argv: list[str]) -> list[str]:
        """``argv`` in ``host``: its network namespace and its own ``/dev/shm`` (the module docstring); the
        shell execs ``argv``, so the pid of the process started is the program's."""
        mount = f'mount --bind {self.shm[host]} {SHM} && exec "$@"'
        return [self.ip, "netns", "exec", self.ns[host], "sh", "-c", mount, "sh", *argv]

    def popen(self, host: str, argv: list[str], **kw) -> subprocess.Popen:
        p = subprocess.Popen(self.cmd(host, argv), **kw)
        self.procs.append(p)
        return p

    def run(self, host: str, argv: list[str], **kw) -> subprocess.CompletedProcess:
        return subprocess.run(self.cmd(host, argv), **kw)

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    pass
        for full in self.ns.values():
            subprocess.run([self.ip, "netns", "del", full], capture_output=True, timeout=30)
        self.ns = {}
        for shm in self.shm.values():
            shutil.rmtree(shm, ignore_errors=True)
        self.shm = {}

    def __enter__(self) -> Hosts:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
