"""How the test suite kept its workers busy: wall and CPU time per test file, and each worker's idle
time and last test.

    OMNISERVO_TEST_TIMELINE=/tmp/timeline.tsv python -m pytest -q
    python benchmarks/suite_timeline.py /tmp/timeline.tsv [--top 25]

CPU counts the worker process and the child processes it waited for (a SIL run's nodes)."""

from __future__ import annotations

import argparse
import collections
import sys


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("timeline", help="the file written with OMNISERVO_TEST_TIMELINE")
    ap.add_argument("--top", type=int, default=25, help="files shown (25)")
    a = ap.parse_args(argv)
    rows = []
    with open(a.timeline) as f:
        for n, line in enumerate(f, 1):
            parts = line.rstrip("\n").split("\t")
            if len(parts) != 5:
                print(f"{a.timeline}, line {n}: expected 5 tab-separated fields, got {len(parts)}",
                      file=sys.stderr)
                return 2
            w, t0, t1, cpu, nodeid = parts
            rows.append((w, float(t0), float(t1), float(cpu), nodeid))
    if not rows:
        print(f"{a.timeline}: no tests", file=sys.stderr)
        return 2
    start, end = min(r[1] for r in rows), max(r[2] for r in rows)
    files: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0.0, 0])
    for _w, t0, t1, cpu, nodeid in rows:
        x = files[nodeid.split("::")[0]]
        x[0] += t1 - t0
        x[1] += cpu
        x[2] += 1
    print(f"{len(rows)} tests, {end - start:.1f} s from the first start to the last end, "
          f"CPU {sum(r[3] for r in rows):.0f} s")
    print()
    print(f"{'file':<40} {'tests':>5} {'wall s':>8} {'CPU s':>8} {'CPU/wall':>8}")
    for name, (wall, cpu, n) in sorted(files.items(), key=lambda kv: -kv[1][0])[: a.top]:
        print(f"{name:<40} {n:>5} {wall:>8.1f} {cpu:>8.1f} {cpu / max(wall, 1e-9):>8.2f}")
    print()
    print(f"{'worker':<8} {'busy s':>8} {'idle s':>8} {'ends at s':>9}  last test")
    by_w: dict[str, list] = collections.defaultdict(list)
    for r in rows:
        by_w[r[0]].append(r)
    for w, rs in sorted(by_w.items()):
        busy = sum(r[2] - r[1] for r in rs)
        last = max(rs, key=lambda r: r[2])
        print(f"{w:<8} {busy:>8.1f} {end - start - busy:>8.1f} {last[2] - start:>9.1f}  {last[4]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
