"""Where log records go: nowhere by default (a progress line on the terminal stays clean; what a user must know
is raised and printed as one `rig: error:` line), to stderr with `rig -v` (INFO, `-vv` DEBUG), and to a file
with `rig --log-file PATH` (DEBUG, whatever -v says). The device SDKs' own log output arrives here too: the xArm
driver forwards the SDK's records to the `drivers.xarm.sdk` logger."""
from __future__ import annotations

import logging
import sys

FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def configure(verbose: int = 0, log_file: str | None = None) -> None:
    root = logging.getLogger()
    for handler in list(root.handlers):
        if getattr(handler, "_rig", False):
            root.removeHandler(handler)
            handler.close()
    levels = []
    if verbose:
        handler = logging.StreamHandler(sys.stderr)
        handler.setLevel(logging.INFO if verbose == 1 else logging.DEBUG)
        levels.append(handler.level)
        _add(root, handler)
    if log_file:
        handler = logging.FileHandler(log_file, encoding="utf-8")
        handler.setLevel(logging.DEBUG)
        levels.append(logging.DEBUG)
        _add(root, handler)
    if levels:
        root.setLevel(min(levels))


def _add(root: logging.Logger, handler: logging.Handler) -> None:
    handler.setFormatter(logging.Formatter(FORMAT))
    handler._rig = True                 # ours: replaced, not stacked, when main() runs again in one process
    root.addHandler(handler)
