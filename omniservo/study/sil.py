"""``omniservo study sil``: campaigns of lockstep SIL runs — the whole loop through rendered images — from
hundreds of random starts, on local cores or a Dask cluster.

Each run is a :class:`omniservo.lockstep.run.LockstepRun` from a start drawn like ``study convergence``'s
(distance uniform in [min, max], bearing and heading uniform; redrawn while the robot would not stand on
free floor 0.3 m from the walls and objects), with a seed of its own (world slip, camera noise) derived
from the campaign's seed and its index. A run depends on nothing but its task, so the results do not
depend on the executor or the number of jobs, and the exact command that re-runs any of them
(``omniservo sim --lockstep ...``) is in its record.

The campaign folder (``--out``)::

    campaign.json   settings, summary, the command line
    runs.jsonl      one JSON object per run, in start order (written as runs finish, sorted at the end)
    runs/NNNN/      a kept run: run.mcap, summary.json, run.log, report/ (failures)
    index.html      the campaign page (omniservo.report.make_campaign_report) and its figures

Executors: ``local`` (``concurrent.futures.ProcessPoolExecutor``, ``--jobs`` processes, each run under a
wall-clock limit enforced in its worker) or ``dask://HOST:PORT`` (a ``dask.distributed`` scheduler, the
optional extra ``cluster``; the limit is enforced by the campaign: a run over it is counted as broken).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shlex
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: s of wall time a run may take by default before it counts as broken (a hang); the sim timeout is
#: the run's own (simulated) limit
WALL_LIMIT_S = 900.0
FREE_MARGIN = 0.3  #: m of free floor a start needs around the robot (as omniservo sim --start)


class CampaignError(ValueError):
    """A campaign that cannot start: the message says what was wrong."""


@dataclass(frozen=True)
class CampaignSettings:
    """What a campaign runs (see ``omniservo study sil --help``)."""

    starts: int = 200
    seed: int = 0
    scenario: str = "paper_section6"
    base: str = "pioneer"
    controller: str = "robust"
    controller_set: tuple[str, ...] = ()
    min_distance: float = 0.3
    max_distance: float = 5.0
    timeout: float = 120.0  #: simulated s per run
    pos_tol: float = 0.02
    heading_tol_deg: float = 1.0
    timing: tuple[str, ...] = ()  #: Timing overrides KEY=VALUE
    jobs: int = 1
    executor: str = "local"
    keep_logs: str = "failures"  #: "failures", "all" or "none"
    wall_limit: float = WALL_LIMIT_S

    def check(self) -> None:
        if self.starts < 1:
            raise CampaignError(f"--starts {self.starts}: expected at least 1 start")
        if not (0.0 <= self.min_distance <= self.max_distance) or not math.isfinite(self.max_distance):
            raise CampaignError(f"--min-distance {self.min_distance} / --max-distance {self.max_distance}: "
                                "expected 0 <= min <= max, finite (m)")
        if self.jobs < 1:
            raise CampaignError(f"--jobs {self.jobs}: expected at least 1")
        if self.keep_logs not in ("failures", "all", "none"):
            raise CampaignError(f"--keep-logs {self.keep_logs!r}: expected failures, all or none")
        if not (self.executor == "local" or self.executor.startswith("dask://")):
            raise CampaignError(f"--executor {self.executor!r}: expected local or dask://HOST:PORT")
        if not self.wall_limit > 0:
            raise CampaignError(f"--wall-limit {self.wall_limit}: expected > 0 s")

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["controller_set"] = list(self.controller_set)
        d["timing"] = list(self.timing)
        return d


@dataclass(frozen=True)
class Task:
    """One run of a campaign: everything it depends on."""

    index: int
    seed: int
    start: tuple[float, float, float]
    settings: CampaignSettings
    run_dir: str  #: absolute
    campaign_dir: str  #: absolute


def run_seed(campaign_seed: int, index: int) -> int:
    """The seed of run ``index`` (its world slip and camera noise), from the campaign's seed."""
    import numpy as np

    return int(np.random.SeedSequence([int(campaign_seed), int(index)]).generate_state(1)[0] & 0x7FFFFFFF)


def campaign_starts(settings: CampaignSettings) -> list[tuple[float, float, float]]:
    """The campaign's starts: distance uniform in [min, max], bearing and heading uniform, each redrawn
    (deterministically) while the robot would not stand on free floor of the scenario's room."""
    import numpy as np

    from sim_hw.scenario import ScenarioError, load_scenario
    from sim_hw.scene import Scene

    try:
        sc = load_scenario(settings.scenario)
    except (ScenarioError, FileNotFoundError) as e:
        raise CampaignError(f"--scenario {settings.scenario}: {e}") from None
    floor = Scene.from_config(sc.scene_config, source=f"{sc.source}: scene", textures=False)
    rng = np.random.default_rng([int(settings.seed), 0x5171])
    out = []
    tries = 0
    while len(out) < settings.starts:
        tries += 1
        if tries > 1000 * settings.starts:
            raise CampaignError(
                f"--scenario {sc.name}: no free floor {FREE_MARGIN} m from the walls and objects at "
                f"{settings.min_distance}-{settings.max_distance} m from the goal")
        d = rng.uniform(settings.min_distance, settings.max_distance)
        b, th = rng.uniform(-math.pi, math.pi, 2)
        x, y = float(d * math.cos(b)), float(d * math.sin(b))
        if floor.contains_free(x, y, FREE_MARGIN):
            out.append((x, y, float(th)))
    return out


def rerun_command(task: Task) -> str:
    """The command that repeats a run exactly (a lockstep run is deterministic)."""
    s = task.settings
    args = ["omniservo", "sim", "--lockstep", "--scenario", s.scenario, "--base", s.base,
            "--start", *(repr(v) for v in task.start), "--seed", str(task.seed), "--controller", s.controller,
            "--timeout", repr(s.timeout), "--pos-tol", repr(s.pos_tol), "--heading-tol-deg",
            repr(s.heading_tol_deg)]
    for kv in s.controller_set:
        args += ["--controller-set", kv]
    for kv in s.timing:
        args += ["--timing", kv]
    return " ".join(shlex.quote(a) for a in args)


def rotate_drive_rotate_time(start: tuple[float, float, float], limits) -> float:
    """The time a robot that knew its pose would need at the base's limits: turn toward the goal, drive
    straight to it, turn to the goal heading (π/2), each a trapezoidal (or triangular) profile with the
    speed and acceleration limits; forward or backward, whichever is quicker. A lower bound to compare
    a servoing time with."""
    x, y, th = start
    d = math.hypot(x, y)

    def move(dist: float, vmax: float, amax: float) -> float:
        dist = abs(dist)
        if dist == 0.0:
            return 0.0
        if not math.isfinite(amax) or amax <= 0:
            return dist / vmax
        ramp = vmax * vmax / amax  # distance to accelerate to vmax and brake from it
        if dist <= ramp:
            return 2.0 * math.sqrt(dist / amax)
        return 2.0 * vmax / amax + (dist - ramp) / vmax

    def wrap(a: float) -> float:
        return math.atan2(math.sin(a), math.cos(a))

    if d < 1e-9:
        return move(wrap(math.pi / 2 - th), limits.max_w, limits.max_acc_w)
    toward = math.atan2(-y, -x)
    best = math.inf
    for heading in (toward, toward + math.pi):  # drive forward, or backward
        t = (move(wrap(heading - th), limits.max_w, limits.max_acc_w)
             + move(d, limits.max_v, limits.max_acc_v)
             + move(wrap(math.pi / 2 - heading), limits.max_w, limits.max_acc_w))
        best = min(best, t)
    return best


def classify(summary: dict[str, Any], trace: dict[str, list], timeout: float) -> str:
    """Why a run ended as it did: ``reached``; ``error`` (a component raised); ``blocked`` (the obstacle
    guard held it); ``not_reached`` (done, outside the tolerances); for a timeout: ``lost_features``
    (most measurements of its last 2 s lost or too few features), ``wrong_sign_epipole`` (step 2 drove
    away from the goal: the direction came out wrong), ``safety_stop`` (the driver held zero most of
    its last 2 s: stale commands, e-stop), ``stalled_phase`` (no phase change in the last half of the
    time) or ``timeout``."""
    if summary.get("reached"):
        return "reached"
    if summary.get("failure"):
        return "error"
    if summary.get("outcome") == "blocked":
        return "blocked"
    if summary.get("phase") == "done":
        return "not_reached"
    t_end = float(summary.get("sim_time_s") or timeout)
    recent = [q for t, q in trace.get("qualities", []) if t >= t_end - 2.0]
    if recent and sum(q in ("lost", "too_few_features") for q in recent) >= 0.5 * len(recent):
        return "lost_features"
    phases = trace.get("phases", [])
    step2 = [(t, dist) for t, ph, dist in phases if ph == "step2"]
    final = summary.get("final_position_error_m")
    if step2 and final is not None and math.isfinite(final) and final > step2[0][1] + 0.05:
        return "wrong_sign_epipole"
    drv = [st for t, st in trace.get("driver", []) if t >= t_end - 2.0]
    if drv and sum(st in ("timeout", "estop") for st in drv) >= 0.5 * len(drv):
        return "safety_stop"
    last_change = phases[-1][0] if phases else 0.0
    if t_end - last_change >= 0.5 * timeout:
        return "stalled_phase"
    return "timeout"


class _WallLimit(BaseException):
    """Not an Exception: a simulated process's crash handler must not take the wall limit for a crash."""


def _on_alarm(signum, frame):  # noqa: ANN001
    raise _WallLimit()


def run_task(task: Task) -> dict[str, Any]:
    """One run of a campaign (in a worker process or a Dask worker); its ``runs.jsonl`` record. Never
    raises: a run that raises or passes its wall-clock limit is a record with ``cause`` "error"."""
    from omniservo.lockstep.run import LockstepOptions, LockstepRun, Timing

    s = task.settings
    t_wall = time.monotonic()
    run_dir = Path(task.run_dir)
    d0 = math.hypot(task.start[0], task.start[1])
    rec: dict[str, Any] = {
        "index": task.index, "seed": task.seed, "start": list(task.start), "distance_m": d0,
        "reached": False, "cause": "error", "final_position_error_m": None, "final_heading_error_deg": None,
        "time_s": None, "path_length_m": None, "path_ratio": None, "time_ratio": None,
        "frames_processed": None, "frames_dropped": None, "run_dir": None, "log": None, "report": None,
        "rerun": rerun_command(task), "error": None, "wall_s": None, "sim_time_s": None,
        "outcome": None,
    }
    alarm = threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer")
    old = None
    if alarm:
        old = signal.signal(signal.SIGALRM, _on_alarm)
        signal.setitimer(signal.ITIMER_REAL, s.wall_limit)
    run = None
    try:
        opts = LockstepOptions(
            scenario=s.scenario, base=s.base, start=task.start, out_dir=str(run_dir), controller=s.controller,
            controller_set=list(s.controller_set), timeout=s.timeout, pos_tol=s.pos_tol,
            heading_tol_deg=s.heading_tol_deg, report=False, seed=task.seed,
            timing=Timing.from_overrides(list(s.timing)),
        )
        run = LockstepRun(opts)
        run.prepare()
        summ = run.run()
        cause = classify(summ, run.trace, s.timeout)
        pe, he = summ["final_position_error_m"], summ["final_heading_error_deg"]
        rec.update(
            reached=bool(summ["reached"]), cause=cause, final_position_error_m=pe, final_heading_error_deg=he,
            time_s=summ["time_s"], path_length_m=summ["path_length_m"],
            path_ratio=summ["path_length_m"] / d0 if d0 > 0 else None,
            frames_processed=summ["frames_processed"], frames_dropped=summ["frames_dropped"],
            sim_time_s=summ.get("sim_time_s"), outcome=summ.get("outcome"),
        )
        if summ.get("failure"):
            f = summ["failure"]
            rec["error"] = f"process {f['process']!r} {f['reason']}".splitlines()[0][:300]
        limits = run.base_cfg.limits if hasattr(run, "base_cfg") else None
        if limits is not None and summ["reached"] and summ["time_s"] is not None:
            lower = rotate_drive_rotate_time(task.start, limits)
            rec["time_ratio"] = summ["time_s"] / lower if lower > 0 else None
    except _WallLimit:
        rec["error"] = f"run exceeded its wall-clock limit of {s.wall_limit:g} s"
    except Exception as e:  # noqa: BLE001 - one broken run must not end the campaign; say why
        rec["error"] = f"{type(e).__name__}: {e}".splitlines()[0][:300]
    finally:
        if alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
    if rec["error"] and rec["cause"] != "error":
        rec["cause"] = "error"
    rec["wall_s"] = time.monotonic() - t_wall
    keep = s.keep_logs == "all" or (s.keep_logs == "failures" and not rec["reached"])
    if keep and run_dir.exists():
        rel = os.path.relpath(run_dir, task.campaign_dir)
        rec["run_dir"] = rel
        if (run_dir / "run.mcap").exists():
            rec["log"] = os.path.join(rel, "run.mcap")
            if not rec["reached"]:
                try:
                    from omniservo.report import make_report

                    page = make_report(run_dir / "run.mcap", run_dir / "report")
                    rec["report"] = os.path.relpath(page, task.campaign_dir)
                except Exception as e:  # noqa: BLE001 - the record stands without its pictures
                    rec["report_error"] = f"{type(e).__name__}: {e}"[:300]
    else:
        shutil.rmtree(run_dir, ignore_errors=True)
    return _clean(rec)


def _clean(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v


def _worker_init() -> None:
    """A local worker: OpenCV on one thread; Ctrl-C is the campaign's to handle (the terminal sends it to
    the workers too), and a worker ends with the campaign process, however that ended (Linux: the parent's
    death signal), instead of running on alone."""
    import cv2

    cv2.setNumThreads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if threading.current_thread() is not threading.main_thread():
        return  # a Dask worker's thread: its process is not ours to configure
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
        if os.getppid() == 1:  # the campaign ended before the signal was set
            os._exit(1)


# ----------------------------------------------------------------------------------------------------
# executors
# ----------------------------------------------------------------------------------------------------


def _local(tasks: list[Task], jobs: int) -> Iterator[dict[str, Any]]:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"), initializer=_worker_init)
    try:
        futs = {pool.submit(run_task, t): t for t in tasks}
        for fut in as_completed(futs):
            t = futs[fut]
            try:
                yield fut.result()
            except Exception as e:  # noqa: BLE001 - a worker that died (killed, out of memory)
                yield _broken(t, f"worker died: {type(e).__name__}: {e}")
    except BaseException:  # Ctrl-C, SIGTERM, the consumer gone: the runs under way are not waited for
        for proc in list(getattr(pool, "_processes", {}).values()):
            proc.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


def _broken(t: Task, why: str) -> dict[str, Any]:
    return _clean({"index": t.index, "seed": t.seed, "start": list(t.start),
                   "distance_m": math.hypot(t.start[0], t.start[1]), "reached": False, "cause": "error",
                   "error": why[:300], "rerun": rerun_command(t), "run_dir": None, "log": None,
                   "report": None})


def _dask(tasks: list[Task], address: str, wall_limit: float) -> Iterator[dict[str, Any]]:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise CampaignError("--executor dask://...: dask.distributed is not installed (pip install "
                            "'omniservo[cluster]')") from None
    import socket

    host, _, port = address.rpartition(":")
    try:  # a refused or unroutable address fails here at once, not after the client's timeout
        socket.create_connection((host.strip("[]") or "127.0.0.1", int(port)), timeout=5.0).close()
        client = Client(address, timeout="10s")
    except ValueError:
        raise CampaignError(f"--executor dask://{address}: expected dask://HOST:PORT") from None
    except (OSError, TimeoutError) as e:
        raise CampaignError(f"--executor dask://{address}: cannot reach the Dask scheduler: {e}") from None
    try:
        client.run(_worker_init)
        futs = {client.submit(run_task, t, pure=False, key=f"omniservo-run-{t.index}-{os.getpid()}"): t
                for t in tasks}
        # a hung run cannot be killed from here: the campaign gives up on what is left once every run
        # could have had its limit, the cluster's workers taking them in turn
        waves = math.ceil(len(tasks) / _n_workers(client)) + 1
        deadline = time.monotonic() + wall_limit * waves
        pending = set(futs)
        ac = as_completed(futs)
        while pending:
            for fut in ac.next_batch(block=False) if ac.count() else []:
                pending.discard(fut)
                t = futs[fut]
                try:
                    yield fut.result()
                except Exception as e:  # noqa: BLE001 - the task raised on the worker
                    yield _broken(t, f"{type(e).__name__}: {e}")
            if pending and time.monotonic() > deadline:
                for f in sorted(pending, key=lambda f: futs[f].index):
                    f.cancel()
                    yield _broken(futs[f], f"not done within {wall_limit:g} s x {waves} on the cluster")
                pending.clear()
            time.sleep(0.05)
    finally:
        client.close()


def _n_workers(client) -> int:
    try:
        return max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values()))
    except Exception:  # noqa: BLE001 - only for the limit
        return 1


# ----------------------------------------------------------------------------------------------------
# the campaign
# ----------------------------------------------------------------------------------------------------


@dataclass
class Campaign:
    settings: CampaignSettings
    out: Path
    command: str = ""
    records: list[dict[str, Any]] = field(default_factory=list)

    def tasks(self) -> list[Task]:
        starts = campaign_starts(self.settings)
        runs = (self.out / "runs").resolve()
        return [Task(i, run_seed(self.settings.seed, i), st, self.settings, str(runs / f"{i:04d}"),
                     str(self.out.resolve())) for i, st in enumerate(starts)]

    def run(self, on_record: Callable[[dict[str, Any], int, int], None] | None = None) -> dict[str, Any]:
        """Run every start; returns the summary (omniservo.report.campaign_summary)."""
        from omniservo.report import campaign_summary

        s = self.settings
        s.check()
        self._check_settings()
        self.out.mkdir(parents=True, exist_ok=True)
        tasks = self.tasks()
        self._write_campaign(None)
        jsonl = self.out / "runs.jsonl"
        jsonl.write_text("")
        if s.executor == "local":
            stream = _local(tasks, s.jobs)
        else:
            stream = _dask(tasks, s.executor[len("dask://"):], s.wall_limit)
        with jsonl.open("a") as f:
            for rec in stream:
                self.records.append(rec)
                f.write(json.dumps(rec) + "\n")
                f.flush()
                if on_record is not None:
                    on_record(rec, len(self.records), len(tasks))
        self.records.sort(key=lambda r: r["index"])
        jsonl.write_text("".join(json.dumps(r) + "\n" for r in self.records))
        summary = campaign_summary(self.records)
        self._write_campaign(summary)
        return summary

    def _check_settings(self) -> None:
        """Refuse what would make every run fail the same way, before starting any."""
        from omniservo.lockstep.run import Timing
        from omniservo.sil import BASES

        s = self.settings
        if s.base not in BASES:
            raise CampaignError(f"--base {s.base!r}: expected one of {', '.join(BASES)}")
        try:
            Timing.from_overrides(list(s.timing))
        except ValueError as e:
            raise CampaignError(str(e)) from None
        try:
            from omniservo.nodes.controller_node import load_config

            load_config(s.controller, None, list(s.controller_set))
        except (ValueError, FileNotFoundError) as e:
            raise CampaignError(f"--controller {s.controller}: {e}") from None

    def _write_campaign(self, summary: dict[str, Any] | None) -> None:
        settings = self.settings.to_dict()
        settings["clock"] = "simulated"
        settings["min_distance_m"] = settings.pop("min_distance")
        settings["max_distance_m"] = settings.pop("max_distance")
        settings["pos_tol_m"] = settings.pop("pos_tol")
        doc = {"settings": settings, "summary": summary, "command": self.command}
        (self.out / "campaign.json").write_text(json.dumps(_clean(doc), indent=2))


def progress_bar(rec: dict[str, Any], i: int, n: int, t0: float, ok: list[int]) -> str:
    ok[0] += 1 if rec.get("reached") else 0
    w = 30
    f = int(w * i / max(n, 1))
    el = time.monotonic() - t0
    eta = el / i * (n - i) if i else 0.0
    return (f"[{'#' * f}{'.' * (w - f)}] {i}/{n}  reached {ok[0]}  failed {i - ok[0]}  "
            f"{el:6.1f} s  eta {eta:6.1f} s")


def main_command(args) -> int:
    """``omniservo study sil`` (see :func:`register`)."""
    from omniservo.report import format_campaign_summary, make_campaign_report

    settings = CampaignSettings(
        starts=args.starts, seed=args.seed, scenario=args.scenario, base=args.base,
        controller=args.controller, controller_set=tuple(args.controller_set or ()),
        min_distance=args.min_distance,
        max_distance=args.max_distance, timeout=args.timeout, pos_tol=args.pos_tol,
        heading_tol_deg=args.heading_tol_deg, timing=tuple(args.timing or ()), jobs=args.jobs,
        executor=args.executor, keep_logs=args.keep_logs, wall_limit=args.wall_limit,
    )
    out = Path(args.out)
    camp = Campaign(settings, out, command=" ".join(shlex.quote(a) for a in ["omniservo", *sys.argv[1:]]))
    t0 = time.monotonic()
    ok = [0]
    tty = sys.stderr.isatty()
    last = [0.0]

    def on_record(rec: dict[str, Any], i: int, n: int) -> None:
        if args.json:
            print(json.dumps(rec), flush=True)
        line = progress_bar(rec, i, n, t0, ok)
        if rec.get("error"):
            print(f"\nrun {rec['index']}: {rec['error']}" if tty else f"run {rec['index']}: {rec['error']}",
                  file=sys.stderr, flush=True)
        if tty:
            sys.stderr.write("\r" + line + ("\n" if i == n else ""))
            sys.stderr.flush()
        elif time.monotonic() - last[0] >= 5.0 or i == n:
            last[0] = time.monotonic()
            print(line, file=sys.stderr, flush=True)

    where = f"{settings.jobs} local job(s)" if settings.executor == "local" else settings.executor
    print(f"omniservo study sil: {settings.starts} starts of {settings.scenario} on the {settings.base} "
          f"fake, {where}, folder {out}", file=sys.stderr)
    def on_term(_sig, _frame):
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, on_term)
    try:
        summary = camp.run(on_record)
    except CampaignError as e:
        print(f"omniservo study sil: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\nomniservo study sil: interrupted after {len(camp.records)} of {settings.starts} runs; "
              f"their records are in {out / 'runs.jsonl'} (the runs under way were stopped)", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, old_term)
    page = make_campaign_report(out)
    if args.json:
        print(json.dumps(_clean({"summary": True, **summary, "page": str(page)})))
        print(format_campaign_summary(summary), file=sys.stderr)
    else:
        print(format_campaign_summary(summary))
        print(f"campaign page: {page}")
        failures = [r for r in camp.records if not r.get("reached")]
        for r in failures[:10]:
            print(f"  run {r['index']:4d} {r.get('cause')}: {r.get('rerun')}")
        if len(failures) > 10:
            print(f"  ... {len(failures) - 10} more in {out / 'runs.jsonl'}")
    return 0 if summary["reached"] == summary["runs"] else 1


def register(sub) -> None:
    """The ``sil`` study's options (``omniservo study sil``)."""
    p = sub.add_parser("sil", help="campaign of lockstep SIL runs through rendered images: random starts, "
                                   "summary, outcome map, failures with the command that re-runs each")
    p.add_argument("--starts", type=int, default=200, help="random starts (200)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed: the starts and each run's seed (0)")
    p.add_argument("--scenario", default="paper_section6", help="scenario (room, camera, base model)")
    p.add_argument("--min-distance", type=float, default=0.3, help="m from the goal, nearest start (0.3)")
    p.add_argument("--max-distance", type=float, default=5.0, help="m from the goal, farthest start (5)")
    p.add_argument("--base", choices=("pioneer", "mavlink"), default="pioneer",
                   help="fake base: pioneer (ARCOS) or mavlink (ArduPilot Rover)")
    p.add_argument("--controller", default="robust", help="controller configuration (robust)")
    p.add_argument("--controller-set", action="append", default=None, metavar="K=V",
                   help="override a controller setting (repeatable)")
    p.add_argument("--timing", action="append", default=None, metavar="K=V",
                   help="change the lockstep timing model (see omniservo sim --timing)")
    p.add_argument("--timeout", type=float, default=120.0, help="simulated s per run before it fails (120)")
    p.add_argument("--pos-tol", type=float, default=0.02, help="m counted as reached (0.02)")
    p.add_argument("--heading-tol-deg", type=float, default=1.0, help="deg counted as reached (1)")
    p.add_argument("--jobs", type=int, default=1, help="local worker processes (1)")
    p.add_argument("--executor", default="local",
                   help="local (default) or dask://HOST:PORT (a dask.distributed scheduler; extra 'cluster')")
    p.add_argument("--wall-limit", type=float, default=WALL_LIMIT_S,
                   help=f"s of wall time a run may take before it counts as broken ({WALL_LIMIT_S:g})")
    p.add_argument("--keep-logs", choices=("failures", "all", "none"), default="failures",
                   help="which runs keep their folder and log (failures)")
    p.add_argument("--out", default="out/study_sil", help="campaign folder (out/study_sil)")
    p.add_argument("--json", action="store_true", help="one JSON line per run as it ends, then the summary")
    p.set_defaults(func=main_command)
