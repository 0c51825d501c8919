"""Run the fuzz harnesses one after the other and print a table (runs, executions/s, result).

    python tests/fuzz/run.py                    # every harness, 150 s each
    python tests/fuzz/run.py --time 60 arcos    # one harness
    python tests/fuzz/run.py --out fuzz-out     # keep the corpora and any crash inputs there

Needs the ``fuzz`` extra (``pip install -e '.[fuzz]'``). Each harness starts from seeds it writes
itself (``--seeds``), then grows its corpus in ``OUT/<name>/corpus``; a failing input is written to
``OUT/<name>/`` and named in the table. The exit status is 1 if any harness failed. The harnesses are
scripts, not tests: pytest does not collect them.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
HARNESSES = {"arcos": 4096, "mavlink": 4096, "config": 8192, "calibration": 8192}  # name: -max_len


def run_one(name: str, seconds: int, out: Path) -> dict[str, str]:
    script = HERE / f"fuzz_{name}.py"
    corpus = out / name / "corpus"
    subprocess.run([sys.executable, str(script), "--seeds", str(corpus)], check=True, capture_output=True)
    cmd = [sys.executable, str(script), str(corpus), f"-max_total_time={seconds}", "-print_final_stats=1",
           f"-max_len={HARNESSES[name]}", f"-artifact_prefix={out / name}/", "-close_fd_mask=1"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 300)
    log = r.stdout + r.stderr
    (out / name / "log.txt").write_text(log)
    stats = dict(re.findall(r"^stat::(\w+):\s+(\d+)", log, re.M))
    crash = re.findall(r"Test unit written to (\S+)", log)
    return {
        "harness": name,
        "runs": stats.get("number_of_executed_units", "?"),
        "exec/s": stats.get("average_exec_per_sec", "?"),
        "new units": stats.get("new_units_added", "?"),
        "peak RSS MB": stats.get("peak_rss_mb", "?"),
        "result": "ok" if r.returncode == 0 and not crash else f"FAILED {' '.join(crash) or r.returncode}",
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("names", nargs="*", help=f"harnesses: {', '.join(HARNESSES)} (default: all)")
    ap.add_argument("--time", type=int, default=150, help="seconds per harness (150)")
    ap.add_argument("--out", type=Path, help="folder for corpora, logs and failing inputs (a temporary one)")
    args = ap.parse_args(argv)
    unknown = [n for n in args.names if n not in HARNESSES]
    if unknown:
        ap.error(f"unknown harness(es) {', '.join(unknown)}; known: {', '.join(HARNESSES)}")
    out = args.out or Path(tempfile.mkdtemp(prefix="omniservo-fuzz-"))
    rows = [run_one(n, args.time, out) for n in (args.names or list(HARNESSES))]
    cols = list(rows[0])
    widths = [max(len(c), *(len(r[c]) for r in rows)) for c in cols]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True)))
    for r in rows:
        print("  ".join(r[c].ljust(w) for c, w in zip(cols, widths, strict=True)))
    print(f"corpora, logs and failing inputs: {out}")
    return 0 if all(r["result"] == "ok" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
