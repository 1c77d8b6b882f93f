"""Validation of stage parameters from config mappings, with one-line errors."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from stages.errors import ConfigError


def get_int(cfg: Mapping[str, Any], key: str, prefix: str, minimum: int | None = None) -> int:
    """``cfg[key]`` as an int, at least ``minimum``; ``prefix`` names the config group."""
    value = cfg.get(key)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{prefix}.{key} = {value!r}: expected an integer")
    if minimum is not None and value < minimum:
        raise ConfigError(f"{prefix}.{key} = {value!r}: expected an integer >= {minimum}")
    return value


def get_float(
    cfg: Mapping[str, Any],
    key: str,
    prefix: str,
    minimum: float | None = None,
    maximum: float | None = None,
    strict: bool = False,
) -> float:
    """``cfg[key]`` as a finite float in [minimum, maximum] (open at minimum if ``strict``)."""
    value = cfg.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float) or value != value or abs(value) == float("inf"):
        raise ConfigError(f"{prefix}.{key} = {value!r}: expected a finite number")
    if minimum is not None and (value <= minimum if strict else value < minimum):
        raise ConfigError(f"{prefix}.{key} = {value!r}: expected a number {'>' if strict else '>='} {minimum}")
    if maximum is not None and value > maximum:
        raise ConfigError(f"{prefix}.{key} = {value!r}: expected a number <= {maximum}")
    return float(value)


def reject_unknown(cfg: Mapping[str, Any], known: set[str], prefix: str) -> None:
    """Raise on keys of ``cfg`` outside ``known`` (typos would otherwise be ignored)."""
    unknown = sorted(set(cfg) - known)
    if unknown:
        raise ConfigError(f"{prefix}: unknown key {unknown[0]!r}: expected one of {sorted(known)}")
