"""Pipeline integrations: a Pyblish plugin (:mod:`kfusd.integrations.pyblish_plugin`, needs the ``pyblish`` extra)
and an example ShotGrid/AYON-style publish hook (:mod:`kfusd.integrations.publish_hook`). The pre-commit hook is
``.pre-commit-hooks.yaml`` at the repository root. docs/pipeline.md describes them all.

This module holds what they share: the studio settings for one file, resolved the way the CLI does it (built-in
defaults, then the config file found upward from the file, then the caller's overrides).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kfusd.errors import UsageError
from kfusd.options import DEFAULT_MAX_SAVINGS, OPTIONS

OPTION_KEYS = tuple(o.key for o in OPTIONS if "compress" in o.commands)
"""Reduction settings, named as in config files and as keyword arguments of :func:`kfusd.compress_asset`."""


@dataclass(frozen=True)
class PipelineSettings:
    """The settings for one file: ``options`` are keyword arguments for :func:`kfusd.compress_asset` /
    :func:`kfusd.api.make_options`; ``max_savings`` is the check policy (share of keys, 0..1); ``config`` is the
    config file they came from (None: built-in defaults and overrides only)."""

    options: dict[str, Any]
    max_savings: float
    config: Path | None


def resolve_settings(
    path: str | Path, overrides: Mapping[str, Any] | None = None, *, use_config: bool = True
) -> PipelineSettings:
    """Settings for ``path``: the nearest ``kfusd.toml`` / ``[tool.kfusd]`` above it (unless ``use_config`` is
    False), then ``overrides`` (option keys as in :data:`OPTION_KEYS`, plus ``max_savings``; None values are
    ignored). Raises UsageError for an unknown key or an unreadable config file."""
    from kfusd.config import find_config

    table: dict[str, Any] = {}
    source = None
    if use_config:
        found = find_config(Path(path))
        if found is not None:
            source, table = found[0], dict(found[1])
    max_savings = float(table.pop("check_max_savings", DEFAULT_MAX_SAVINGS))
    options = {k: v for k, v in table.items() if k in OPTION_KEYS}
    for key, value in (overrides or {}).items():
        if value is None:
            continue
        if key == "max_savings":
            max_savings = float(value)
        elif key in OPTION_KEYS:
            options[key] = value
        else:
            known = ", ".join((*OPTION_KEYS, "max_savings"))
            raise UsageError(None, f"unknown kfusd setting {key!r}; known: {known}")
    if not 0.0 <= max_savings <= 1.0:
        raise UsageError(None, f"max_savings must be a share of keys in [0, 1], got {max_savings}")
    return PipelineSettings(options, max_savings, source)
