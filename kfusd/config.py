"""Studio defaults from a config file: ``[tool.kfusd]`` in a ``pyproject.toml``, or a ``kfusd.toml``.

The file is searched upward from the input's folder; the nearest one wins (in one folder, ``kfusd.toml``
before ``pyproject.toml``; a ``pyproject.toml`` without ``[tool.kfusd]`` is passed over). Command-line options
win over the file. The keys are those of :data:`kfusd.options.OPTIONS` (all optional), with the CLI option
each sets, and are checked by the same parsers::

    method = "bounded"          # --method
    max_error = "1mm"           # --max-error (a length with a unit, or "0.05%" of the skeleton's size)
    virtual_distance = "10cm"   # --virtual-distance
    max_rotation = 0.5          # --max-rotation (degrees)
    max_weight_error = 0.001    # --max-weight-error
    keep = 0.4                  # --keep
    threshold = 0.13            # --threshold
    refit = true                # --refit (default: on for glTF outputs, off for USD and BVH)
    no_refit = false            # --no-refit
    quantize = true             # --quantize (glTF outputs; false: as --no-quantize)
    no_quantize = false         # --no-quantize
    meshopt = false             # --meshopt (glTF outputs: EXT_meshopt_compression)
    # allow_outside             # not here: --allow-outside is taken from the command line only
    units = "auto"              # --units (BVH: "cm", "0.01m", or "auto")
    check_max_savings = 0.2     # kfusd check --max-savings

A key that does not apply to the method in use (``max_error`` with ``method = "paper"``) is ignored, so one
studio file can hold defaults for both methods; on the command line such a pair is refused.

Config files are read only when they are regular files (a FIFO or device given as ``--config`` is refused
without being opened for a blocking read) and at most :data:`MAX_CONFIG_BYTES` long.
"""

from __future__ import annotations

import os
import stat
import sys
from pathlib import Path
from typing import Any

from kfusd.errors import KfusdError, UsageError
from kfusd.options import BY_KEY, parse_value

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

KEYS = tuple(BY_KEY)
"""The config keys (one per option of :data:`kfusd.options.OPTIONS`)."""

MAX_CONFIG_BYTES = 1 << 20
"""Longest config file read (1 MiB): a pyproject.toml is a few kB."""


def read_regular_file(path: Path, max_bytes: int, what: str = "file", error: type[KfusdError] = UsageError) -> bytes:
    """The bytes of ``path`` if it is a regular file of at most ``max_bytes``; else ``error`` (default
    UsageError) in one line.

    Opened with ``O_NONBLOCK`` and checked with ``fstat`` before reading, so a FIFO, a device (``/dev/zero``) or
    a socket neither blocks nor streams forever."""
    path = Path(path)
    try:
        before = os.stat(path)
    except FileNotFoundError:
        raise error(path, "no such file") from None
    except OSError as e:
        raise error(path, f"cannot read {what}: {e.strerror or e}") from None
    if not stat.S_ISREG(before.st_mode):
        kind = "a folder" if stat.S_ISDIR(before.st_mode) else "not a regular file (a FIFO, device or socket)"
        raise error(path, f"cannot read {what}: {kind}")
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as e:
        raise error(path, f"cannot read {what}: {e.strerror or e}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(path, f"cannot read {what}: not a regular file")
        if st.st_size > max_bytes:
            raise error(path, f"{what} too large ({st.st_size} bytes; at most {max_bytes})")
        chunks, total = [], 0
        while True:
            chunk = os.read(fd, min(1 << 16, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > max_bytes:
                raise error(path, f"{what} too large (more than {max_bytes} bytes)")
        return b"".join(chunks)
    except OSError as e:
        raise error(path, f"cannot read {what}: {e.strerror or e}") from None
    finally:
        os.close(fd)


def find_config(start: Path) -> tuple[Path, dict[str, Any]] | None:
    """The nearest config above ``start`` (a file or folder) and its kfusd settings (see :func:`load_config`), or
    None."""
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


def _kfusd_table(path: Path, data: dict[str, Any]) -> Any:
    """The kfusd table of a parsed file (None: a pyproject.toml without one)."""
    if path.name != "pyproject.toml":
        return data.get("kfusd", data)
    tool = data.get("tool")
    if tool is None:
        return None
    if not isinstance(tool, dict):
        raise UsageError(path, f"[tool] must be a table, got {type(tool).__name__}")
    return tool.get("kfusd")


def load_config(path: Path) -> dict[str, Any] | None:
    """The kfusd settings in ``path`` as written (user values by option key, each checked by its option's parser,
    so that a bad value is reported against this file), or None for a pyproject.toml without ``[tool.kfusd]``."""
    raw = read_regular_file(path, MAX_CONFIG_BYTES, "config")
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise UsageError(path, "cannot read config: not UTF-8 text") from None
    except (tomllib.TOMLDecodeError, RecursionError) as e:
        raise UsageError(path, f"cannot read config: {' '.join(str(e).split())}") from None
    table = _kfusd_table(path, data)
    if table is None:
        return None
    if not isinstance(table, dict):
        raise UsageError(path, f"the kfusd config must be a table, got {type(table).__name__}")
    out: dict[str, Any] = {}
    for key, value in table.items():
        if key not in BY_KEY:
            raise UsageError(path, f"unknown config key {key!r}; known: {', '.join(KEYS)}")
        parse_value(key, value, str(path))
        out[key] = value
    return out
