"""The rig config: defaults from rig/default_config.toml, overridden by the user's TOML file.

One rule keeps configs honest: a user file may only set keys that exist in the defaults, with a value of the
same type (ints are accepted where floats are expected). Anything else is a ConfigError naming the key.
"""
from __future__ import annotations

import copy
import tomllib
from pathlib import Path

DEFAULT_CONFIG_PATH = Path(__file__).with_name("default_config.toml")


class ConfigError(ValueError):
    pass


def default_text() -> str:
    return DEFAULT_CONFIG_PATH.read_text()


def defaults() -> dict:
    return tomllib.loads(default_text())


def _check(section: str, key: str, default, value):
    where = f"[{section}] {key}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"config {where}: expected true or false, got {value!r}")
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config {where}: expected a number, got {value!r}")
        value = float(value)
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config {where}: expected an integer, got {value!r}")
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"config {where}: expected a string, got {value!r}")
    elif isinstance(default, list):
        if not isinstance(value, list):
            raise ConfigError(f"config {where}: expected a list, got {value!r}")
        if default and value and all(isinstance(d, (int, float)) and not isinstance(d, bool) for d in default):
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                raise ConfigError(f"config {where}: expected a list of numbers, got {value!r}")
            if len(default) in (3, 4, 6) and len(value) != len(default):
                raise ConfigError(f"config {where}: expected {len(default)} numbers, got {len(value)}")
            if any(isinstance(d, float) for d in default):
                value = [float(v) for v in value]
    return value


def merge(base: dict, override: dict) -> dict:
    cfg = copy.deepcopy(base)
    for section, table in override.items():
        if section not in base:
            raise ConfigError(f"config: unknown section [{section}] (sections: {', '.join(base)})")
        if not isinstance(table, dict):
            raise ConfigError(f"config: [{section}] must be a table")
        for key, value in table.items():
            if key not in base[section]:
                raise ConfigError(f"config [{section}]: unknown key '{key}'")
            cfg[section][key] = _check(section, key, base[section][key], value)
    return cfg


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> dict:
    """The effective config: defaults, then the file at `path` (if any), then `overrides`."""
    cfg = defaults()
    if path is not None:
        path = Path(path)
        try:
            text = path.read_text()
        except FileNotFoundError:
            raise ConfigError(f"config file {path} not found (create one with `rig config init {path}`)") from None
        try:
            user = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {path} is not valid TOML: {exc}") from None
        cfg = merge(cfg, user)
    if overrides:
        cfg = merge(cfg, overrides)
    validate(cfg)
    return cfg


def validate(cfg: dict) -> None:
    g = cfg["gripper"]
    if len(g["table_pos"]) != len(g["table_mm"]) or len(g["table_pos"]) < 2:
        raise ConfigError("config [gripper]: table_pos and table_mm need the same number (>= 2) of points")
    if any(b <= a for a, b in zip(g["table_pos"], g["table_pos"][1:])) or \
            any(b <= a for a, b in zip(g["table_mm"], g["table_mm"][1:])):
        raise ConfigError("config [gripper]: table_pos and table_mm must both increase")
    if not 0 < g["max_opening_mm"] <= g["table_mm"][-1]:
        raise ConfigError("config [gripper]: max_opening_mm must be within the width table")
    c = cfg["camera"]
    x, y, w, h = c["crop"]
    if x < 0 or y < 0 or w <= 0 or h <= 0 or x + w > c["width"] or y + h > c["height"]:
        raise ConfigError(f"config [camera]: crop {c['crop']} does not fit in {c['width']}x{c['height']}")
    t = cfg["tactile"]
    if t["id_scheme"] not in ("uSPa44", "XR1944", "XR1844", "table"):
        raise ConfigError(f"config [tactile] id_scheme: {t['id_scheme']!r} is not uSPa44, XR1944, XR1844 or table")
    if t["byte_order"] not in ("le", "be"):
        raise ConfigError(f"config [tactile] byte_order: {t['byte_order']!r} is not 'le' or 'be'")
    if t["interface"] not in ("socketcan", "slcan", "pcan", "virtual", "replay", "xela_server"):
        raise ConfigError(f"config [tactile] interface: {t['interface']!r} is not socketcan, slcan, pcan, virtual, "
                          f"replay or xela_server")
    p = cfg["protocol"]
    if not 0 <= p["stable_trials"] <= p["trials"]:
        raise ConfigError("config [protocol]: stable_trials must be between 0 and trials")
    lo, hi = cfg["safety"]["workspace_min"], cfg["safety"]["workspace_max"]
    if any(a >= b for a, b in zip(lo, hi)):
        raise ConfigError("config [safety]: workspace_min must be below workspace_max on every axis")
    pose = p["grasp_pose"]
    for axis, v, a, b in zip("xyz", pose[:3], lo, hi):
        if not a <= v <= b:
            raise ConfigError(f"config [protocol] grasp_pose: {axis} = {v} lies outside the safety workspace")
    if pose[2] + p["approach_height_mm"] > hi[2] or pose[2] + p["lift_mm"] > hi[2]:
        raise ConfigError("config [protocol]: approach or lift height leaves the safety workspace")
