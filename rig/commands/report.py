"""`rig report DATA [--object NAME] --out DIR`: the collection as a static web page with its figures."""
from __future__ import annotations

import argparse
import sys

from rig.errors import UserError


def register(sub) -> None:
    p = sub.add_parser("report", help="an HTML page of a data folder: calibration, labels, sync, flagged trials")
    p.add_argument("data", metavar="DATA", help="data folder (as written by rig collect)")
    p.add_argument("--object", default=None, metavar="NAME", help="only these objects (comma-separated)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for index.html and its PNGs")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from rig.exports.report import ReportError, build_report

    objects = [o.strip() for o in args.object.split(",") if o.strip()] if args.object else None

    def progress(msg: str) -> None:
        if not args.quiet:
            print(f"  {msg}", file=sys.stderr, flush=True)
    try:
        index = build_report(args.data, args.out, objects, progress=progress)
    except ReportError as exc:
        raise UserError(str(exc)) from None
    print(f"report: {index} (open it in a browser: file://{index.resolve()})")
    return 0
