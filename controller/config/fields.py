"""Checks every configuration table goes through: errors that name the file, the key and what
would be valid."""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from controller.errors import ConfigError


def need(table: Mapping[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if key not in table:
        raise ConfigError(f"{where}: missing key {key!r}")
    value = table[key]
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise ConfigError(f"{where}.{key}: expected {names}, got {type(value).__name__} {value!r}")
    return value


def number(table: Mapping[str, Any], key: str, where: str, default: float | None = None,
         lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False) -> float:
    if key not in table and default is not None:
        return float(default)
    value = float(need(table, key, (int, float), where))
    bad_lo = value <= lo if lo_open else value < lo
    if not math.isfinite(value) or bad_lo or value > hi:
        bracket = "(" if lo_open else "["
        raise ConfigError(f"{where}.{key} = {value} is outside {bracket}{lo}, {hi}]")
    return value


def whole(table: Mapping[str, Any], key: str, where: str, default: int, lo: int, hi: int) -> int:
    value = number(table, key, where, default, lo=lo, hi=hi)
    if value != int(value):
        raise ConfigError(f"{where}.{key} = {value} is not a whole number")
    return int(value)


def check_keys(table: Mapping[str, Any], allowed: set[str], where: str) -> None:
    unknown = set(table) - allowed
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {', '.join(sorted(unknown))}; valid: {', '.join(sorted(allowed))}"
        )


def read_toml(path: Path, what: str) -> dict:
    if not path.is_file():
        raise ConfigError(f"{what} not found: {path}")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
