"""`rig evaluate --run RUN --dataset DATASET` scores a run; `rig evaluate --compare RUN ...` tabulates runs."""
from __future__ import annotations

import argparse

from rig.errors import UserError


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="metrics of a trained run on a dataset split, or compare runs")
    p.add_argument("--run", default=None, help="run folder from `rig train`")
    p.add_argument("--dataset", default=None, help="dataset folder (usually the one the run was trained on)")
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--compare", nargs="+", metavar="RUN", default=None,
                   help="print the paper-style table of these evaluated runs")
    p.add_argument("--choose-rule", action="store_true",
                   help="choose the slip decision rule (threshold, confirmation frames) on this split (val only) and "
                        "record it in RUN/config.json for later evaluations and the live monitor")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(handler=_evaluate)


def _evaluate(args: argparse.Namespace) -> int:
    from rig.learning.evaluate import compare_runs, evaluate_run, format_metrics, format_table
    if args.compare:
        if args.run:
            raise UserError("pass either --run (with --dataset) or --compare RUN ..., not both")
        print(format_table(compare_runs(args.compare)))
        return 0
    if not args.run or not args.dataset:
        raise UserError("rig evaluate needs --run RUN --dataset DATASET (or --compare RUN1 RUN2 ...)")
    m = evaluate_run(args.run, args.dataset, split=args.split, device=args.device, progress=not args.no_progress,
                     choose=args.choose_rule)
    print(format_metrics(m))
    if args.choose_rule:
        r = m["decision_rule"]
        print(f"decision rule chosen on {args.split} ({', '.join(r['objects'])}): p(slip) >= {r['threshold']:g} on "
              f"{r['confirm']} frame(s) ({r['rule']}); recorded in {args.run}/config.json")
    name = "metrics.json" if args.split == "test" else f"metrics_{args.split}.json"
    print(f"wrote {args.run}/{name}")
    return 0
