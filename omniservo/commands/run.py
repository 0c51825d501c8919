"""``omniservo run --config FILE``: the servo on a real robot — camera, vision, controller, driver, recorder.

The launch file (``config/launch/robot.yaml``) names the base configuration and its port, the camera, the
goal folder, the controller (and optional vision) configuration; paths are relative to the launch file.
The run shows a live progress line, stops when the controller is done (or on Ctrl-C, or when a process
fails: the driver first, so the base is stopped before anything else), prints a summary and the paths of
the log and the report.

Across machines (``config/launch/two_hosts.yaml``): ``hosts:`` names the hosts and their addresses,
``nodes:`` puts every node on one of them, ``bus: {certs: DIR}`` gives the run's certificates
(``omniservo bus certs``). ``omniservo run`` on each host starts that host's nodes (its folder is
``<out>/<run id>/<host>/``) and waits for the others'; ``omniservo node NAME`` starts one node by hand.
``sim: SCENARIO`` puts software-in-the-loop hardware (the scenario's fake base on a pseudo-terminal, its
rendered camera) in place of the robot's, for trying a placement on the desk and in CI.
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path

KEYS = {
    "base": str,
    "port": (str, type(None)),
    "camera": (str, int),
    "goal": str,
    "controller": str,
    "vision": (str, type(None)),
    "cmd_timeout": (int, float),
    "timeout": (int, float),
    "out": str,
    "hosts": dict,
    "nodes": dict,
    "bus": dict,
    "sim": str,
    "start": list,
}
REQUIRED = ("base", "camera", "goal")
#: The nodes of a run, each placed on exactly one host; more recorders as ``recorder.<label>``.
NODES = ("recorder", "camera", "vision", "controller", "driver")
BUS_KEYS = {"certs": str, "port": int, "link_timeout": (int, float), "wait": (int, float),
            "frames": (int, float, str)}
HOST_KEYS = {"address": str, "port": int, "listen": str}
DEFAULT_PORT = 7447
LINK_TIMEOUT = 5.0  #: s without a heartbeat from another host's node before this host ends the run
WAIT = 120.0  #: s to wait at start for the nodes of the other hosts
#: camera frames per second sent to the other hosts when the vision runs with the camera (``bus.frames``)
FRAMES_HZ = 5.0


class LaunchError(ValueError):
    """A launch file is malformed; the message names the file and the field."""


@dataclass(frozen=True)
class Host:
    """One host of a run across machines: ``address`` is what the others dial, ``listen`` where it binds."""

    name: str
    address: str
    port: int
    listen: str  #: ADDRESS:PORT

    def endpoint(self, proto: str) -> str:
        return f"{proto}/{_bracket(self.address)}:{self.port}"

    def listen_endpoint(self, proto: str) -> str:
        return f"{proto}/{self.listen}"

    @property
    def names(self) -> list[str]:
        """What this host's certificate must name: its name and every address it is reached or bound at."""
        out = [self.name, self.address]
        a = self.listen.rsplit(":", 1)[0].strip("[]")
        if a not in out and a not in ("0.0.0.0", "::"):
            out.append(a)
        return out


@dataclass(frozen=True)
class Placement:
    """Where each node runs (``hosts:``, ``nodes:`` and ``bus:`` of a launch file)."""

    hosts: dict[str, Host]  #: in the file's order: a host dials the hosts before it
    nodes: dict[str, str]  #: node name -> host name
    certs: Path | None
    link_timeout: float = LINK_TIMEOUT
    wait: float = WAIT
    #: camera frames per second a host's router sends to the others (None: every frame)
    frames_hz: float | None = None

    @property
    def proto(self) -> str:
        return "tls" if self.certs is not None else "tcp"

    def tls(self, host: str):
        from omniservo.certs import TlsFiles

        return None if self.certs is None else TlsFiles.in_dir(self.certs, host)

    def on(self, host: str) -> list[str]:
        return [n for n, h in self.nodes.items() if h == host]

    def before(self, host: str) -> list[Host]:
        names = list(self.hosts)
        return [self.hosts[n] for n in names[: names.index(host)]]


def _bracket(a: str) -> str:
    return f"[{a}]" if ":" in a and not a.startswith("[") else a


def _check_fields(p, f: str, d: dict, known: dict[str, type | tuple[type, ...]]) -> None:
    """Every key of the launch file's mapping ``f`` is one of ``known`` and of its type (bools refused)."""
    unknown = sorted(set(d) - set(known))
    if unknown:
        raise LaunchError(f"{p}: field {f!r}: unknown field(s) {', '.join(map(str, unknown))}; "
                          f"known: {', '.join(known)}")
    for k, x in d.items():
        if not isinstance(x, known[k]) or isinstance(x, bool):
            raise LaunchError(f"{p}: field '{f}.{k}': unexpected value {x!r}")

def _placement(p: Path, data: dict) -> Placement | None:
    from omniservo.certs import CertError, check_host_name

    hosts_d, nodes_d, bus_d = data.get("hosts"), data.get("nodes"), data.get("bus") or {}
    if hosts_d is None and nodes_d is None:
        if data.get("bus"):
            raise LaunchError(f"{p}: field 'bus' needs 'hosts' and 'nodes' (a run across machines)")
        return None
    if not hosts_d:
        raise LaunchError(f"{p}: field 'hosts' is missing: 'nodes' places nodes on hosts it names")
    if not nodes_d:
        raise LaunchError(f"{p}: field 'nodes' is missing: say on which host each of {', '.join(NODES)} runs")
    _check_fields(p, "bus", bus_d, BUS_KEYS)
    port = bus_d.get("port", DEFAULT_PORT)
    if not 1 <= port <= 65535:
        raise LaunchError(f"{p}: field 'bus.port': {port} is not a TCP port (1-65535)")
    for k in ("link_timeout", "wait"):
        if k in bus_d and not bus_d[k] > 0:
            raise LaunchError(f"{p}: field 'bus.{k}' must be > 0 s")
    hosts: dict[str, Host] = {}
    where: dict[tuple[str, int], str] = {}
    for name, v in hosts_d.items():
        f = f"hosts.{name}"
        try:
            check_host_name(str(name))
        except CertError as e:
            raise LaunchError(f"{p}: field {f!r}: {e}") from None
        if isinstance(v, str):
            v = {"address": v}
        if not isinstance(v, dict):
            raise LaunchError(f"{p}: field {f!r}: expected an address or a mapping ({', '.join(HOST_KEYS)})")
        _check_fields(p, f, v, HOST_KEYS)
        addr = str(v.get("address") or "").strip()
        if not addr or any(c in addr for c in " /?#,"):
            raise LaunchError(f"{p}: field '{f}.address': expected the host's IP address or DNS name, "
                              f"got {v.get('address')!r}")
        hport = v.get("port", port)
        if not 1 <= hport <= 65535:
            raise LaunchError(f"{p}: field '{f}.port': {hport} is not a TCP port (1-65535)")
        listen = v.get("listen") or f"{_bracket(addr)}:{hport}"
        if ":" not in listen.replace("[", "").replace("]", "") or listen.rsplit(":", 1)[1] == "":
            listen = f"{_bracket(listen)}:{hport}"
        dup = where.get((addr.lower(), hport))
        if dup is not None:
            raise LaunchError(f"{p}: field 'hosts' names {addr}:{hport} twice (hosts {dup!r} and {name!r})")
        where[(addr.lower(), hport)] = name
        hosts[name] = Host(name=name, address=addr, port=hport, listen=listen)
    nodes: dict[str, str] = {}
    for name, v in nodes_d.items():
        kind, _, label = str(name).partition(".")
        if kind not in NODES or (label and kind != "recorder") or (label and not label.isidentifier()):
            raise LaunchError(f"{p}: field 'nodes': unknown node {name!r}; expected {', '.join(NODES)} "
                              "(more recorders as recorder.LABEL)")
        host = v.get("host") if isinstance(v, dict) else v
        if isinstance(v, dict) and set(v) - {"host"}:
            raise LaunchError(f"{p}: field 'nodes.{name}': unknown field(s) "
                              f"{', '.join(map(str, sorted(set(v) - {'host'})))}; known: host")
        if host in (None, ""):
            raise LaunchError(f"{p}: field 'nodes.{name}.host' is missing: node {name!r} is on no host")
        if not isinstance(host, str) or host not in hosts:
            raise LaunchError(f"{p}: field 'nodes.{name}.host': {host!r} is not one of the hosts "
                              f"({', '.join(hosts)})")
        nodes[name] = host
    for n in NODES:
        if n not in nodes:
            raise LaunchError(f"{p}: field 'nodes': node {n!r} is on no host (give nodes.{n}.host)")
    frames_hz = frames_rate(p, bus_d.get("frames"), nodes)
    certs = bus_d.get("certs")
    from omniservo.bus import is_loopback

    local_only = all(is_loopback(h.address) and is_loopback(h.listen.rsplit(":", 1)[0].strip("[]"))
                     for h in hosts.values())
    if certs is None and not local_only:
        raise LaunchError(f"{p}: field 'bus.certs' is missing: a run across machines needs the run's "
                          f"certificates (omniservo bus certs --out DIR --config {p})")
    cdir = None
    if certs is not None:
        q = Path(certs).expanduser()
        cdir = q if q.is_absolute() else p.parent / q
    return Placement(hosts=hosts, nodes=nodes, certs=cdir,
                     link_timeout=float(bus_d.get("link_timeout", LINK_TIMEOUT)),
                     wait=float(bus_d.get("wait", WAIT)), frames_hz=frames_hz)


def frames_rate(p: Path, given, nodes: dict[str, str]) -> float | None:
    """Camera frames per second the routers send to other hosts (None: all) from ``bus.frames``: a number
    (0: none), ``all``, or absent: :data:`FRAMES_HZ` when the vision runs on the camera's host (the
    other hosts only watch and record them), every frame when it does not (it needs them all)."""
    cam, vis = nodes["camera"], nodes["vision"]
    if given is None:
        return FRAMES_HZ if cam == vis else None
    if given == "all":
        return None
    if isinstance(given, str) or not (math.isfinite(given) and given >= 0):
        raise LaunchError(f"{p}: field 'bus.frames': expected frames per second (a number >= 0) or all, "
                          f"got {given!r}")
    if cam != vis:
        raise LaunchError(f"{p}: field 'bus.frames': the vision on host {vis!r} needs every frame of the "
                          f"camera on host {cam!r}; give all, or leave it out")
    return float(given)


def load_launch(path: str | Path) -> dict:
    import yaml

    from robot_driver.safe_yaml import load_yaml

    p = Path(path)
    try:
        data = load_yaml(p)
    except OSError as e:
        raise LaunchError(f"{p}: cannot read: {e.strerror}") from e
    except yaml.YAMLError as e:
        raise LaunchError(f"{p}: not valid YAML: {e}") from e
    if not isinstance(data, dict):
        raise LaunchError(f"{p}: expected a mapping of launch fields ({', '.join(KEYS)})")
    unknown = sorted(set(data) - set(KEYS))
    if unknown:
        raise LaunchError(f"{p}: unknown field(s) {', '.join(unknown)}; known: {', '.join(KEYS)}")
    sim = data.get("sim")
    for k in REQUIRED:
        if data.get(k) in (None, "") and not (sim and k in ("base", "camera", "goal")):
            raise LaunchError(f"{p}: field {k!r} is missing")
    for k, v in data.items():
        if not isinstance(v, KEYS[k]) or isinstance(v, bool):
            raise LaunchError(f"{p}: field {k!r}: unexpected value {v!r}")
    placement = _placement(p, data)  # (a host or node named twice: the YAML loader refuses every key twice)
    if "start" in data:
        st = data["start"]
        if not sim:
            raise LaunchError(f"{p}: field 'start' is for a 'sim' run (the fake base's start pose)")
        nums = all(isinstance(v, int | float) and not isinstance(v, bool) for v in st)
        if len(st) != 3 or not nums or not all(math.isfinite(v) for v in st):
            raise LaunchError(f"{p}: field 'start': expected [x, y, theta] (m, m, rad), got {st!r}")
    out = {
        "port": None,
        "controller": "robust",
        "vision": None,
        "cmd_timeout": 0.5,
        "timeout": 300.0,
        "out": "runs",
        "base": None,
        "camera": None,
        "goal": None,
        "sim": None,
        "start": None,
        **{k: v for k, v in data.items() if k not in ("hosts", "nodes", "bus")},
        "placement": placement,
    }

    def rel(v):
        q = Path(str(v)).expanduser()
        return str(q if q.is_absolute() else (p.parent / q))

    if out["goal"]:
        out["goal"] = rel(out["goal"])
    out["out"] = rel(out["out"])
    if out["vision"]:
        out["vision"] = rel(out["vision"])
    if (
        isinstance(out["camera"], str)
        and not out["camera"].startswith("/dev/")
        and not out["camera"].isdigit()
    ):
        out["camera"] = rel(out["camera"])
    for k in ("base", "controller", "sim"):
        cand = p.parent / str(out[k])
        if out[k] and cand.is_file():
            out[k] = str(cand)
    if out["goal"] and not Path(out["goal"]).is_dir():
        raise LaunchError(f"{p}: field 'goal': {out['goal']} is not a goal folder")
    if not out["cmd_timeout"] > 0 or not out["timeout"] > 0:
        raise LaunchError(f"{p}: fields 'cmd_timeout' and 'timeout' must be > 0 s")
    out["vision_settings"] = vision_settings(p, out["vision"])
    return out


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run",
        help="the servo on a real robot (processes from a launch file; across machines with hosts:)",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--config", required=True, help="launch file (see config/launch/robot.yaml)")
    p.add_argument("--no-report", action="store_true", help="skip the report at the end")
    add_placement_args(p)
    add_viz_args(p)
    p.set_defaults(func=_run)


def add_placement_args(p) -> None:
    p.add_argument("--host", help="across machines: which of the launch file's hosts this is (default: the "
                   "one whose address this machine has)")
    p.add_argument("--run-id", help="across machines: the run's id, the same on every host (default: new)")


def add_viz_args(p) -> None:
    p.add_argument("--viz", action="store_true",
                   help="live view: a Foxglove WebSocket server on this machine while the run goes")
    p.add_argument("--viz-port", type=int, default=8765, help="the live view's port (8765; 0: any free)")


def local_addresses() -> set[str]:
    """The IP addresses of this machine's (this network namespace's) interfaces."""
    import psutil

    out: set[str] = set()
    for addrs in psutil.net_if_addrs().values():
        for a in addrs:
            if a.family in (socket.AF_INET, socket.AF_INET6):
                out.add(a.address.split("%", 1)[0])
    return out


def this_host(pl: Placement, given: str | None, config: str) -> str:
    """The host this command runs on: ``given`` (checked), else the one host whose address is local."""
    if given is not None:
        if given not in pl.hosts:
            raise LaunchError(f"--host {given!r}: not one of the hosts of {config} ({', '.join(pl.hosts)})")
        return given
    mine = local_addresses()
    cands = [h.name for h in pl.hosts.values()
             if h.address in mine or h.listen.rsplit(":", 1)[0].strip("[]") in mine]
    if len(cands) != 1:
        why = "none of their addresses is this machine's" if not cands else f"{', '.join(cands)} all match"
        raise LaunchError(f"{config}: cannot tell which host this is ({why}); give --host "
                          f"({' or '.join(pl.hosts)})")
    return cands[0]


def probe(host: Host, timeout: float = 1.0) -> str:
    """Whether a TCP connection to a host's bus port opens: "open", or why not."""
    try:
        with socket.create_connection((host.address, host.port), timeout=timeout):
            return "open"
    except OSError as e:
        return e.strerror or type(e).__name__


# ----------------------------------------------------------------------------------------------------
# the processes of a run
# ----------------------------------------------------------------------------------------------------


def render_goal(scenario: str, folder: Path) -> Path:
    """SIL: the goal folder of a scenario, rendered at the goal pose (what ``omniservo sim`` does)."""
    from sim_hw.omnicam import OmniRenderer
    from sim_hw.scenario import GOAL_POSE, load_scenario
    from vision.camera import load_calibration
    from vision.goal import save_goal

    sc = load_scenario(scenario)
    ren = OmniRenderer(sc.camera_path(), sc.scene())
    return save_goal(folder, ren.render(tuple(GOAL_POSE)), load_calibration(sc.camera_path()),
                     pose=tuple(GOAL_POSE), source=f"sim: {sc.name} rendered at the goal pose",
                     overwrite=True)


def vision_settings(launch: Path | str, vision: str | None) -> dict:
    """The vision pipeline's settings as the vision process reads them: the launch file's ``vision`` file
    (the defaults without one), checked: a file that does not read, or a key the pipeline does not know,
    is a :class:`LaunchError` naming the launch file, the field and the file."""
    from omniservo.nodes.vision_node import pipeline_settings

    if not vision:
        return {}
    try:
        settings = pipeline_settings(vision, [])
        from vision.pipeline import PipelineConfig

        PipelineConfig.from_dict(settings)
    except (ValueError, TypeError) as e:
        raise LaunchError(f"{launch}: field 'vision': {e}") from None
    return settings


def write_vision_settings(cfg: dict, run_dir: Path) -> Path:
    """``<run_dir>/vision.yaml``: the run's vision settings (:func:`vision_settings`), for the recorders to
    attach, so that ``omniservo replay LOG --rerun vision`` runs the pipeline as it ran live (as
    ``omniservo sim`` does)."""
    import yaml

    settings = cfg.get("vision_settings")
    if settings is None:
        settings = vision_settings("launch file", cfg["vision"])
    run_dir.mkdir(parents=True, exist_ok=True)
    f = run_dir / "vision.yaml"
    f.write_text(yaml.safe_dump(settings, sort_keys=False))
    return f


def build_specs(cfg: dict, config: str, run_dir: Path, names: list[str] | None = None):
    """The processes of a run (or of ``names`` only, with ``simbase`` where the driver is), and the base
    and controller configuration files. A ``sim`` run renders its goal folder into ``run_dir``."""
    from omniservo.launcher import ProcSpec, kind
    from omniservo.paths import resolve_config

    sim = cfg["sim"]
    scen = None
    if sim:
        from omniservo.sil import _PIONEER_CONFIGS
        from sim_hw.scenario import load_scenario

        scen = load_scenario(sim)
        base_name = cfg["base"] or _PIONEER_CONFIGS.get(scen.base, "pioneer3dx")
    else:
        base_name = cfg["base"]
    base_cfg = resolve_config(base_name, "bases")
    ctrl_cfg = resolve_config(cfg["controller"], "controller")
    wanted = list(names) if names is not None else list(cfg["placement"].nodes if cfg["placement"] else NODES)
    needs_goal = any(kind(n) in ("vision", "recorder") for n in wanted)
    if cfg["goal"]:
        goal = Path(cfg["goal"])
    elif needs_goal:
        goal = render_goal(sim, run_dir / "goal")
    else:
        goal = run_dir / "goal"
    specs = []
    tty = run_dir / "pioneer.tty"
    vision_yaml = None
    if any(kind(n) == "recorder" for n in wanted):
        vision_yaml = write_vision_settings(cfg, run_dir)
    for name in wanted:
        k = kind(name)
        if k == "recorder":
            label = name.partition(".")[2]
            rec = ["--out", str(run_dir / (f"run.{label}.mcap" if label else "run.mcap")),
                   "--meta", f"base={base_cfg.name}", "--meta", "mode=sim" if sim else "mode=robot",
                   "--attach", f"launch.yaml={config}", "--attach", f"base.yaml={base_cfg}",
                   "--attach", f"controller.yaml={ctrl_cfg}",
                   "--attach", f"camera.yaml={goal / 'camera.yaml'}",
                   "--attach", f"goal.png={goal / 'image.png'}",
                   "--attach", f"vision.yaml={vision_yaml}"]
            if scen is not None:
                rec += ["--attach", f"scenario.yaml={scen.source}", "--meta", f"scenario={scen.name}"]
            if label:
                rec += ["--node-name", name]
            specs.append(ProcSpec(name, "omniservo.nodes.recorder_node", rec))
        elif k == "camera":
            src = ["--scenario", str(scen.source)] if scen is not None else ["--source", str(cfg["camera"])]
            specs.append(ProcSpec("camera", "omniservo.nodes.camera_node", src))
        elif k == "vision":
            vision = ["--goal", str(goal)] + (["--config", cfg["vision"]] if cfg["vision"] else [])
            specs.append(ProcSpec("vision", "omniservo.nodes.vision_node", vision))
        elif k == "controller":
            specs.append(ProcSpec("controller", "omniservo.nodes.controller_node",
                                  ["--config", str(ctrl_cfg), "--base-config", str(base_cfg)]))
        elif k == "driver":
            if scen is not None:
                start = [repr(float(v)) for v in (cfg["start"] or scen.start)]
                specs.append(ProcSpec("simbase", "omniservo.nodes.simbase_node",
                                      ["--scenario", str(scen.source), "--base", "pioneer", "--start", *start,
                                       "--pioneer-link", str(tty)]))
            driver = ["--base", str(base_cfg), "--cmd-timeout", str(cfg["cmd_timeout"])]
            port = str(tty) if scen is not None else cfg["port"]
            if port:
                driver += ["--port", port]
            specs.append(ProcSpec("driver", "omniservo.nodes.driver_node", driver))
    return specs, base_cfg, ctrl_cfg


# ----------------------------------------------------------------------------------------------------
# the command
# ----------------------------------------------------------------------------------------------------


def _run(args: argparse.Namespace) -> int:
    try:
        cfg = load_launch(args.config)
        if cfg["placement"] is None:
            if args.host or args.run_id:
                raise LaunchError(f"{args.config}: --host and --run-id are for a launch file with 'hosts:'")
            from omniservo.bus import new_run_id

            run_id = new_run_id()
            run_dir = Path(cfg["out"]) / run_id
            specs, _, _ = build_specs(cfg, args.config, run_dir)
            return _follow(args, cfg, run_id, run_dir, specs, launcher_kw={}, me=None)
        return run_placed(args, cfg, only=None)
    except (LaunchError, FileNotFoundError, ValueError) as e:
        print(f"omniservo run: {e}", file=sys.stderr)
        return 2


def host_bus(pl: Placement, me: str, run_id: str, loop: str):
    """The bus of host ``me``'s launcher: a router listening on ``loop`` (its own nodes) and, when there are
    other hosts, on the host's address; it dials every host listed before it over two links (control and
    frames: :func:`omniservo.bus.priority_links`) and sends the others at most ``bus.frames`` camera frames
    per second."""
    from omniservo.bus import BusConfig, priority_links

    host = pl.hosts[me]
    listen = (loop,) + ((host.listen_endpoint(pl.proto),) if len(pl.hosts) > 1 else ())
    dial = tuple(e for h in pl.before(me) for e in priority_links(h.endpoint(pl.proto)))
    return BusConfig(run_id=run_id, mode="router", listen=listen, connect=dial, tls=pl.tls(me),
                     frames_hz=pl.frames_hz)


def run_placed(args, cfg: dict, only: str | None) -> int:
    """``omniservo run`` on one host of a run across machines (``only`` None), or ``omniservo node ONLY``."""
    from omniservo.bus import BusConfig, BusError, check_run_id, free_port, new_run_id
    from omniservo.certs import CertError, check_host_files

    cmd = "omniservo node" if only else "omniservo run"
    pl: Placement = cfg["placement"]
    if only is not None:
        if only not in pl.nodes:
            raise LaunchError(f"{args.config}: no node {only!r} (nodes: {', '.join(pl.nodes)})")
        me = pl.nodes[only]
        if args.host and args.host != me:
            raise LaunchError(f"{args.config}: node {only!r} runs on host {me!r}, not {args.host!r}")
        if not args.run_id:
            raise LaunchError("omniservo node: give --run-id (the id of the run it joins, printed by "
                              "omniservo run)")
    else:
        me = this_host(pl, args.host, args.config)
    run_id = check_run_id(args.run_id) if args.run_id else new_run_id()
    run_dir = Path(cfg["out"]) / run_id / me
    names = [only] if only else pl.on(me)
    tls = pl.tls(me)
    host = pl.hosts[me]
    if tls is not None:
        try:
            check_host_files(tls, names=host.names if only is None else ())
        except CertError as e:
            raise LaunchError(str(e)) from None
    if only is None:
        if run_dir.exists():
            raise LaunchError(f"run folder {run_dir} exists: run id {run_id!r} was used on host {me!r} "
                              "before; give a new --run-id")
        bus = host_bus(pl, me, run_id, f"tcp/127.0.0.1:{free_port()}")
        node_bus = None
    else:
        if (run_dir / f"{only}.log").exists():
            raise LaunchError(f"{run_dir / (only + '.log')} exists: node {only!r} already ran in run "
                              f"{run_id!r} on this host")
        via_name = args.via or next((h for h in pl.hosts if h != me), me)
        if via_name not in pl.hosts:
            raise LaunchError(f"--via {via_name!r}: not one of the hosts ({', '.join(pl.hosts)})")
        via = pl.hosts[via_name]
        bus = BusConfig(run_id=run_id, mode="client", connect=(via.endpoint(pl.proto),), tls=tls,
                        connect_timeout=pl.wait)
        node_bus = bus
    specs, _, _ = build_specs(cfg, args.config, run_dir, names)
    try:
        return _follow(args, cfg, run_id, run_dir, specs, me=me, cmd=cmd,
                       launcher_kw={"bus": bus, "node_bus": node_bus, "link_timeout": pl.link_timeout})
    except BusError as e:
        print(f"{cmd}: {e}", file=sys.stderr)
        return 2


def _follow(args, cfg: dict, run_id: str, run_dir: Path, specs, launcher_kw: dict, me: str | None,
            cmd: str = "omniservo run") -> int:
    from omniservo.launcher import Failure, Launcher

    pl: Placement | None = cfg["placement"]
    state = {"phase": "-", "y1": math.nan, "y2": math.nan, "s": math.nan, "d_hat": math.nan, "done": None}

    def on_state(_t, m):
        state.update(phase=m.phase, y1=m.y1, y2=m.y2, s=m.s, d_hat=m.d_hat)
        if m.phase == "done" and state["done"] is None:
            state["done"] = time.monotonic()

    where = f" on host {me!r}" if me else ""
    print(f"{cmd}: run {run_id}{where}, folder {run_dir}", file=sys.stderr)
    outcome, failure = "", None
    t0 = time.monotonic()
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    lines: list[str] = []
    local = {s.name for s in specs}
    with Launcher(run_id, run_dir, **launcher_kw) as la:
        if pl is not None:
            others = {n: h for n, h in pl.nodes.items() if n not in local}
            if "driver" in others:
                others["simbase"] = others["driver"]  # a sim run's fake base lives with the driver
            if not cfg["sim"]:
                others.pop("simbase", None)
            la.watch(others)
            if me is not None and cmd == "omniservo run":
                rest = [h for h in pl.hosts if h != me and pl.on(h)]
                if rest:
                    print(f"{cmd}: on {', '.join(rest)}: omniservo run --config {args.config} --run-id "
                          f"{run_id} (or omniservo node NAME ... for one node)", file=sys.stderr)
            dup = _already_running(la, local)
            if dup:
                name, pid = dup
                print(f"{cmd}: run id {run_id!r} is already running: node {name!r} (pid {pid}) answers on "
                      "the bus; two runs cannot share a run id", file=sys.stderr)
                return 2
        la.bus.subscribe_messages("controller/state", on_state)
        viz = None
        if getattr(args, "viz", False):
            from omniservo.viz import LiveView

            base_file = next((sp.args[sp.args.index("--base") + 1] for sp in specs
                              if sp.name == "driver" and "--base" in sp.args), None)  # the guard's scene
            viz = LiveView(run_id, la.endpoint, port=args.viz_port, base=base_file)
            print(f"{cmd}: live view: connect Foxglove to {viz.url}", file=sys.stderr)
        last_wait = [0.0]

        def on_wait(missing):
            if time.monotonic() - last_wait[0] >= 5.0:
                last_wait[0] = time.monotonic()
                text = "; ".join(f"{', '.join(n)} on {h}" for h, n in missing.items())
                print(f"{cmd}: waiting for {text}", file=sys.stderr)

        try:
            failure = la.start_all(specs, remote_wait=pl.wait if pl else 0.0, on_wait=on_wait)
            while failure is None:
                failure = la.check()
                if state["done"] is not None and time.monotonic() - state["done"] > 1.0:
                    outcome = "done"
                    break
                if time.monotonic() - t0 > cfg["timeout"]:
                    outcome = f"timeout after {cfg['timeout']:g} s"
                    break
                sys.stderr.write(
                    f"\r[{time.monotonic() - t0:6.1f} s] {state['phase']:<7} y1 {state['y1']:+.3f} "
                    f"y2 {state['y2']:+.3f} s {state['s']:+.4f} d̂ {state['d_hat']:.2f}\x1b[K"
                )
                sys.stderr.flush()
                time.sleep(0.2)
        except KeyboardInterrupt:
            outcome = "interrupted (Ctrl-C)"
        finally:
            if failure is not None and failure.host and state["done"] is not None:
                outcome, failure = "done", None  # the other host ended a run that was done
            lines = la.stop(str(failure) if failure else outcome)
            if viz is not None:
                viz.close()
        frames = int(la.counter("vision", "frames_processed"))
        dropped = int(la.counter("vision", "frames_dropped"))
        sent = int(la.counter("driver", "commands_sent"))
    sys.stderr.write("\n")
    for ln in lines:
        print(f"  {ln}", file=sys.stderr)
    if failure is not None:
        text = str(failure)
        if failure.host and pl is not None and failure.host in pl.hosts and "not heard within" in text:
            h = pl.hosts[failure.host]
            text += f"; {h.endpoint(pl.proto)}: {probe(h)}"
        print(f"{cmd}: FAILED: {text}" + ("\n  " + failure.log_tail.replace("\n", "\n  ")
                                          if failure.log_tail else ""), file=sys.stderr)
    logs = sorted(run_dir.glob("run*.mcap"))
    report = "-"
    if not args.no_report and (run_dir / "run.mcap").exists():
        try:
            from omniservo.report import make_report

            report = str(make_report(run_dir / "run.mcap", run_dir / "report"))
        except Exception as e:  # the run's summary stands without the pictures
            report = f"not made: {type(e).__name__}: {e}"
    rows = [
        ("result", outcome or str(failure)),
        ("phase", state["phase"]),
        ("time", f"{time.monotonic() - t0:.1f} s"),
        ("frames", f"{frames} processed, {dropped} dropped"),
        ("commands sent", str(sent)),
        ("log", ", ".join(str(q) for q in logs if not q.stem.split(".")[0].startswith("run_"))
         if logs else str(run_dir / "run.mcap")),
        ("report", report),
    ]
    for k, v in rows:
        print(f"{k:<14} {v}")
    del Failure
    return 0 if outcome == "done" else 1


def _already_running(la, names: set[str], listen_s: float = 1.0) -> tuple[str, int] | None:
    """A node of ``names`` already heartbeating under this run id (another run with the same id): the
    launcher listens for ``listen_s`` s (five heartbeat periods) once its links are up."""
    deadline = time.monotonic() + 3.0
    while la.bus_cfg.connect and not la.bus.peers() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(listen_s)
    with la._lock:
        seen = dict(la.seen)
    for n in sorted(names):
        hb = seen.get(n)
        if hb is not None and hb.pid != os.getpid():
            return n, hb.pid
    return None
