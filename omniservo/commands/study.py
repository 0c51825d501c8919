"""``omniservo study paper|convergence|sil``: closed-loop studies — of the servo law without processes
(paper, convergence), and of the whole loop through rendered images in lockstep SIL (sil)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("study", help="closed-loop studies of the control law (in-process simulation)")
    sub = p.add_subparsers(dest="study", metavar="STUDY", required=True)
    pp = sub.add_parser("paper", help="reproduce Sec. VI of the paper; figures like Figs. 6-8, both modes")
    pp.add_argument("--out", default="out/study", help="folder for the PNG figures")
    pp.add_argument("--measurement", choices=("exact", "vision"), default="exact")
    pp.add_argument("--base", default=None, help="base configuration for the robust run's limits "
                    "(default: Pioneer 3-DX)")
    pp.add_argument("--json", action="store_true", help="print the key numbers as one JSON object")
    pp.set_defaults(func=_paper)
    pc = sub.add_parser("convergence", help="random starts all around the goal; success, errors, paths")
    pc.add_argument("--starts", type=int, default=100)
    pc.add_argument("--seed", type=int, default=0)
    pc.add_argument("--min-distance", type=float, default=0.3, help="m")
    pc.add_argument("--max-distance", type=float, default=5.0, help="m")
    pc.add_argument("--mode", choices=("paper", "robust"), default="robust")
    pc.add_argument("--config", default=None, help="controller configuration (default: the mode's file)")
    pc.add_argument("--noise-px", type=float, default=0.5, help="pixel noise sigma (px)")
    pc.add_argument("--measurement", choices=("exact", "vision"), default="vision")
    pc.add_argument("--landmarks", type=int, default=30, help="number of landmark points in the room")
    pc.add_argument("--t-max", type=float, default=120.0, help="s, a run not done by then fails")
    pc.add_argument("--base", default=None, help="base configuration for the limits (default pioneer 3-DX)")
    pc.add_argument("--jobs", type=int, default=1, help="worker processes")
    pc.add_argument("--out", default="out/study", help="output folder for the outcome map")
    pc.add_argument("--json", action="store_true", help="one JSON object per start, then the summary")
    pc.set_defaults(func=_convergence)
    from omniservo.study.sil import register as register_sil

    register_sil(sub)


def _paper(args: argparse.Namespace) -> int:
    from omniservo.study.studies import study_paper

    nums = study_paper(Path(args.out), measurement=args.measurement, base=args.base)
    if args.json:
        print(json.dumps(nums))
    else:
        keys = list(next(iter(nums.values())))
        print(f"| quantity | {' | '.join(nums)} |")
        print("|---|" + "---|" * len(nums))
        for k in keys:
            print(f"| {k} | {' | '.join(f'{nums[m][k]:.4g}' for m in nums)} |")
        print(f"figures in {args.out}/: paper_outputs.png paper_trajectory.png paper_inputs.png paper_s.png")
    return 0


def _convergence(args: argparse.Namespace) -> int:
    from omniservo.study.studies import outcome_map, study_convergence, summary_table

    if args.starts < 1:
        print("omniservo study convergence: --starts must be >= 1", file=sys.stderr)
        return 2
    recs, summ = study_convergence(
        args.starts, args.seed, mode=args.mode, d_min=args.min_distance, d_max=args.max_distance,
        noise_px=args.noise_px, measurement=args.measurement, jobs=args.jobs, config=args.config,
        landmarks=args.landmarks, t_max=args.t_max, base=args.base,
    )
    png = Path(args.out) / f"convergence_{args.mode}.png"
    outcome_map(recs, png, f"{args.mode} mode: {100 * summ['success_rate']:.1f} % of {args.starts} starts")
    summ["outcome_map"] = str(png)
    table = summary_table(summ)
    if args.json:
        for r in recs:
            print(json.dumps(r))
        print(json.dumps(summ))
        print(table, file=sys.stderr)
    else:
        print(table)
        print(f"outcome map: {png}")
    return 0 if summ["success_rate"] == 1.0 else 1
