"""Reading a TOML file that a person edits: every way it can fail becomes one line that names the file.

Why one reader: the rig config, the simulator's object catalog and a data folder's object registry are all
TOML files that can be missing, a folder, saved in another encoding or not TOML at all. The four failures are
the same for each file; only the file's name for itself and the fix differ, so the caller passes those and its
own error class, and the messages read alike everywhere. It lives on the lowest floor because all three floors
read such files (drivers/ may not import upwards, everyone may import it).
"""
from __future__ import annotations

import tomllib
from pathlib import Path


def read_toml(path: str | Path, label: str, error: type[Exception], *, missing_hint: str, fix_hint: str) -> dict:
    """The tables of the TOML file at `path`, or `error(one line)`.

    label: what the file is to the user ("config file", "object catalog"); missing_hint: what to do when there
    is no file (or a folder) at `path`; fix_hint: what to do with a file that cannot be read as TOML."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise error(f"{label} {path} not found ({missing_hint})") from None
    except IsADirectoryError:
        raise error(f"{label} {path} is a folder, not a file ({missing_hint})") from None
    except UnicodeDecodeError as exc:
        raise error(f"{label} {path}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start}); "
                    f"{fix_hint}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{label} {path} is not valid TOML ({exc}); {fix_hint}") from None
