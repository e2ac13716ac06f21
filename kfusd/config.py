"""Studio defaults from a config file: ``[tool.kfusd]`` in a ``pyproject.toml``, or a ``kfusd.toml``.

The file is searched upward from the input's folder; the nearest one wins (in one folder, ``kfusd.toml``
before ``pyproject.toml``; a ``pyproject.toml`` without ``[tool.kfusd]`` is passed over). Command-line options
win over the file. Keys (all optional), with the CLI option they set::

    method = "bounded"          # --method
    max_error = "1mm"           # --max-error
    virtual_distance = "10cm"   # --virtual-distance
    max_rotation = 0.5          # --max-rotation (degrees)
    max_weight_error = 0.001    # --max-weight-error
    keep = 0.4                  # --keep
    threshold = 0.13            # --threshold
    refit = false               # --refit
    units = "auto"              # --units (BVH)
    check_max_savings = 0.2     # kfusd check: fail when more than this share of keys could still be shed
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from kfusd.errors import UsageError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

KEYS = {
    "method": str,
    "max_error": (str, float, int),
    "virtual_distance": (str, float, int),
    "max_rotation": (float, int),
    "max_weight_error": (float, int),
    "keep": (float, int),
    "threshold": (float, int),
    "refit": bool,
    "units": (str, float, int),
    "check_max_savings": (float, int),
}


def find_config(start: Path) -> tuple[Path, dict[str, Any]] | None:
    """The nearest config above ``start`` (a file or folder) and its kfusd table, or None."""
    folder = start if start.is_dir() else start.parent
    for d in [folder.resolve(), *folder.resolve().parents]:
        for name in ("kfusd.toml", "pyproject.toml"):
            f = d / name
            if not f.is_file():
                continue
            table = load_config(f)
            if table is not None:
                return f, table
    return None


def load_config(path: Path) -> dict[str, Any] | None:
    """The kfusd settings in ``path`` (validated), or None for a pyproject.toml without ``[tool.kfusd]``."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise UsageError(path, f"cannot read config: {e}") from None
    table = data.get("tool", {}).get("kfusd") if path.name == "pyproject.toml" else data.get("kfusd", data)
    if table is None:
        return None
    if not isinstance(table, dict):
        raise UsageError(path, "the kfusd config must be a table")
    for key, value in table.items():
        if key not in KEYS:
            raise UsageError(path, f"unknown config key {key!r}; known: {', '.join(KEYS)}")
        if not isinstance(value, KEYS[key]) or (isinstance(value, bool) and KEYS[key] is not bool):
            raise UsageError(path, f"config key {key!r} has the wrong type ({type(value).__name__})")
    return dict(table)
