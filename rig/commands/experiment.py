"""`rig experiment li2018`: the paper's generalization experiment (leave-one-object-out) on imported Li data."""
from __future__ import annotations

import argparse

from rig.errors import UserError


def register(sub) -> None:
    p = sub.add_parser("experiment", help="run a paper experiment (li2018: leave-one-object-out on Li's data)")
    esub = p.add_subparsers(dest="experiment", metavar="EXPERIMENT")
    esub.required = True
    li = esub.add_parser("li2018", help="leave-one-object-out cross-validation of cnn-mstcn / cnn-tcn / "
                                        "cnn-lstm on trials from `rig import li2018`")
    li.add_argument("--data", required=True, help="folder of imported trials (rig import li2018 SRC --data DATA)")
    li.add_argument("--out", default="runs/li2018",
                    help="experiment folder (cache, folds, runs, results.md/json); rerun to resume")
    li.add_argument("--epochs", type=int, default=15,
                    help="epochs per run (default 15; the best epoch is chosen on the validation object)")
    li.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate")
    li.add_argument("--batch-size", type=int, default=32,
                    help="training batch (default 32: every row fits the 45-minute CPU budget; the paper used 8)")
    li.add_argument("--seq-len", type=int, default=8, help="frames per window (8, as the paper on this data)")
    li.add_argument("--seed", type=int, default=0)
    li.add_argument("--backbone", default=None, choices=("resnet18", "resnet34", "efficientnet_lite0"),
                    help="frozen image backbone for camera and GelSight frames (default efficientnet_lite0 "
                         "with its package ImageNet weights; resnet34 needs --backbone-weights)")
    li.add_argument("--backbone-weights", default=None,
                    help="torchvision-format state-dict FILE, 'package' (efficientnet_lite0) or 'random'")
    li.add_argument("--rows", default=None,
                    help="comma-separated rows to run, in table order (default: the nested bag, the bags of its "
                         "candidates, the selection by validation, the candidates, tactile-only and visual-only rows; "
                         "MODEL/MODALITY[+k35][+rel][+change][+flow][+cw][+aug][+norm|+onorm], "
                         "late:TACTILE_ROW&VISUAL_ROW, "
                         "bag:MODEL/MODALITY..., 'nested bag' or 'selected by validation'; docs/RESULTS.md)")
    li.add_argument("--jobs", type=int, default=None,
                    help="runs trained side by side in worker processes, one torch thread each (default: the CPU "
                         "count; the results do not depend on it)")
    li.add_argument("--no-progress", action="store_true", help="no progress bars")
    li.set_defaults(handler=_li2018)


def _li2018(args: argparse.Namespace) -> int:
    from rig.learning.experiment import DEFAULT_ROWS, ExperimentConfig, format_report, run_experiment
    if args.epochs < 1 or args.batch_size < 1 or args.seq_len < 1 or not args.lr > 0:
        raise UserError("--epochs, --batch-size and --seq-len must be at least 1 and --lr above 0")
    rows = [c.strip() for c in args.rows.split(",") if c.strip()] if args.rows else list(DEFAULT_ROWS)
    cfg = ExperimentConfig(data=args.data, out=args.out, epochs=args.epochs, lr=args.lr,
                           batch_size=args.batch_size, seq_len=args.seq_len, seed=args.seed,
                           backbone=args.backbone, backbone_weights=args.backbone_weights, rows=rows,
                           jobs=args.jobs, progress=not args.no_progress)
    report = run_experiment(cfg)
    print(format_report(report), end="")
    print(f"wrote {args.out}/results.md and {args.out}/results.json")
    return 0
