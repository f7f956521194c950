"""`rig config init FILE` writes the commented default config; `rig config show` prints the effective one;
`rig config limits` lists what every key may hold (each section's declaration, rig.config)."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from rig.config import limit_rows, load_config, template_text
from rig.errors import UserError


def register(sub) -> None:
    p = sub.add_parser("config", help="write or show the rig config")
    csub = p.add_subparsers(dest="config_command", metavar="ACTION")
    csub.required = True
    init = csub.add_parser("init", help="write a commented template with every default")
    init.add_argument("file", nargs="?", default="rig.toml")
    init.add_argument("--force", action="store_true", help="overwrite an existing file")
    init.set_defaults(handler=_init)
    show = csub.add_parser("show", help="print the effective config (defaults + --config FILE)")
    show.add_argument("--config", default=None)
    show.set_defaults(handler=_show)
    limits = csub.add_parser("limits", help="the allowed range or choices of every config key")
    limits.set_defaults(handler=_limits)


def _init(args: argparse.Namespace) -> int:
    path = Path(args.file)
    if path.exists() and not args.force:
        raise UserError(f"{path} exists; pass --force to overwrite it")
    try:
        path.write_text(template_text())
    except OSError as exc:
        raise UserError(f"cannot write {path}: {exc.strerror}") from None
    print(f"wrote {path}")
    return 0


def _show(args: argparse.Namespace) -> int:
    print(json.dumps(load_config(args.config).as_dict(), indent=2))
    return 0


def _limits(args: argparse.Namespace) -> int:
    for section, key, allowed, default in limit_rows():
        print(f"{f'[{section}] {key}':<36} {allowed or '-':<44} default {json.dumps(default)}")
    return 0
