"""The rig config: defaults from rig/default_config.toml, overridden by the user's TOML file.

Two rules keep configs honest: a user file may only set keys that exist in the defaults, with a value of the
same type (ints are accepted where floats are expected), and every value lies within its key's limits
(rig.config_limits, listed by `rig config limits`). Anything else is a ConfigError naming the file, the key
and what is allowed, raised when the config is loaded: before any device is opened.
"""
from __future__ import annotations

import copy
import tomllib
from pathlib import Path

from rig.config_limits import LIMITS, describe, limit

DEFAULT_CONFIG_PATH = Path(__file__).with_name("default_config.toml")


class ConfigError(ValueError):
    pass


def default_text() -> str:
    return DEFAULT_CONFIG_PATH.read_text()


def defaults() -> dict:
    return tomllib.loads(default_text())


def _shown(value) -> str:
    """A value as the user wrote it: -30 rather than -30.0."""
    if isinstance(value, float) and value == int(value) and abs(value) < 1e15:
        return str(int(value))
    if isinstance(value, list):
        return "[" + ", ".join(_shown(v) for v in value) + "]"
    return repr(value)


def _check(section: str, key: str, default, value, where: str = "config"):
    at = f"{where}: [{section}] {key} = {_shown(value)}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{at}: expected true or false")
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{at}: expected a number")
        value = float(value)
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{at}: expected an integer")
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{at}: expected a string")
    elif isinstance(default, list):
        if not isinstance(value, list):
            raise ConfigError(f"{at}: expected a list")
        if default and value and all(isinstance(d, (int, float)) and not isinstance(d, bool) for d in default):
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                raise ConfigError(f"{at}: expected a list of numbers")
            if len(default) in (3, 4, 6) and len(value) != len(default):
                raise ConfigError(f"{at}: expected {len(default)} numbers, got {len(value)}")
            if any(isinstance(d, float) for d in default):
                value = [float(v) for v in value]
    return value


def merge(base: dict, override: dict, where: str = "config") -> dict:
    cfg = copy.deepcopy(base)
    for section, table in override.items():
        if section not in base:
            raise ConfigError(f"{where}: unknown section [{section}] (sections: {', '.join(base)})")
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: [{section}] must be a table")
        for key, value in table.items():
            if key not in base[section]:
                raise ConfigError(f"{where}: [{section}]: unknown key '{key}'")
            cfg[section][key] = _check(section, key, base[section][key], value, where)
    return cfg


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> dict:
    """The effective config: defaults, then the file at `path` (if any), then `overrides`; every key within
    its limits (rig.config_limits), else a ConfigError naming the file, the key and the allowed range."""
    cfg = defaults()
    where = "config"
    if path is not None:
        path = Path(path)
        where = str(path)
        try:
            text = path.read_bytes().decode("utf-8")
        except FileNotFoundError:
            raise ConfigError(f"config file {path} not found (create one with `rig config init {path}`)") from None
        except IsADirectoryError:
            raise ConfigError(f"config file {path} is a folder; pass --config FILE") from None
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{path}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start}); "
                              f"save it as UTF-8 or write a fresh one with `rig config init`") from None
        try:
            user = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {path} is not valid TOML: {exc}") from None
        cfg = merge(cfg, user, where)
    if overrides:
        cfg = merge(cfg, overrides, where)
    validate(cfg, where)
    return cfg


def check_limits(cfg: dict, where: str = "config") -> None:
    """Every key with a row in rig.config_limits.LIMITS holds a value within it."""
    for section, keys in LIMITS.items():
        for key in keys:
            if key not in cfg.get(section, {}):
                continue
            value, spec = cfg[section][key], limit(section, key)
            at = f"{where}: [{section}] {key} = {_shown(value)}"
            if isinstance(spec, tuple):
                if value not in spec:
                    raise ConfigError(f"{at} is not {describe(section, key)}")
                continue
            for v in (value if isinstance(value, list) else [value]):
                if not spec.holds(v):
                    name = f"{key}[i]" if isinstance(value, list) else key
                    raise ConfigError(f"{at} is out of range ({describe(section, key, name)})")


def validate(cfg: dict, where: str = "config") -> None:
    check_limits(cfg, where)
    g = cfg["gripper"]
    if len(g["table_pos"]) != len(g["table_mm"]) or len(g["table_pos"]) < 2:
        raise ConfigError(f"{where}: [gripper] table_pos and table_mm need the same number (>= 2) of points")
    if any(b <= a for a, b in zip(g["table_pos"], g["table_pos"][1:])) or \
            any(b <= a for a, b in zip(g["table_mm"], g["table_mm"][1:])):
        raise ConfigError(f"{where}: [gripper] table_pos and table_mm must both increase")
    if not 0 < g["max_opening_mm"] <= g["table_mm"][-1]:
        raise ConfigError(f"{where}: [gripper] max_opening_mm must be within the width table")
    c = cfg["camera"]
    x, y, w, h = c["crop"]
    if x < 0 or y < 0 or w <= 0 or h <= 0 or x + w > c["width"] or y + h > c["height"]:
        raise ConfigError(f"{where}: [camera] crop {c['crop']} does not fit in {c['width']}x{c['height']}")
    if len(cfg["evidence"]["pad_rows"]) not in (0, 2):
        raise ConfigError(f"{where}: [evidence] pad_rows = {_shown(cfg['evidence']['pad_rows'])}: expected [] "
                          f"(detect) or [top, bottom]")
    p = cfg["protocol"]
    if not 0 <= p["stable_trials"] <= p["trials"]:
        raise ConfigError(f"{where}: [protocol] stable_trials must be between 0 and trials")
    lo, hi = cfg["safety"]["workspace_min"], cfg["safety"]["workspace_max"]
    if any(a >= b for a, b in zip(lo, hi)):
        raise ConfigError(f"{where}: [safety] workspace_min must be below workspace_max on every axis")
    pose = p["grasp_pose"]
    for axis, v in zip(("roll", "pitch", "yaw"), pose[3:]):
        if not -360 <= v <= 360:
            raise ConfigError(f"{where}: [protocol] grasp_pose: {axis} = {_shown(v)} is out of range "
                              f"(-360 <= {axis} <= 360 degrees)")
    for axis, v, a, b in zip("xyz", pose[:3], lo, hi):
        if not a <= v <= b:
            raise ConfigError(f"{where}: [protocol] grasp_pose: {axis} = {_shown(v)} lies outside the safety "
                              f"workspace [{_shown(a)}, {_shown(b)}] mm ([safety] workspace_min, workspace_max)")
    if pose[2] + p["approach_height_mm"] > hi[2] or pose[2] + p["lift_mm"] > hi[2]:
        raise ConfigError(f"{where}: [protocol] approach or lift height leaves the safety workspace")
