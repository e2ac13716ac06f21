"""Atomic file output: write to a temporary file in the destination folder, fsync, then rename.

Several files that belong together (an output, the .bin of a .gltf, USD layer copies, the report) are committed
all or nothing with :func:`all_or_nothing`: while it is active, every rename :func:`atomic_path` makes first
keeps the file it replaces (a hidden hard link ``.<name>.<random>.prev``), so that an exception puts every
replaced file back and removes every new one.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import secrets
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path


class Transaction:
    """The files replaced or created by atomic renames while :func:`all_or_nothing` is active."""

    def __init__(self) -> None:
        self._changed: list[tuple[Path, Path | None]] = []
        self._seen: set[str] = set()

    def before_replace(self, dest: Path) -> None:
        """Remember ``dest`` before its first replacement: its previous file kept as a hidden hard link (a copy
        where the file system has no links), or nothing when it did not exist."""
        key = os.path.abspath(dest)
        if key in self._seen:
            return
        self._seen.add(key)
        previous: Path | None = None
        if os.path.isfile(dest):
            previous = dest.with_name(f".{dest.name}.{secrets.token_hex(8)}.prev")
            try:
                os.link(dest, previous)
            except OSError:
                shutil.copy2(dest, previous)
        self._changed.append((dest, previous))

    def rollback(self) -> None:
        """Put every replaced file back and remove every created one (newest first); never raises."""
        for dest, previous in reversed(self._changed):
            with contextlib.suppress(OSError):
                if previous is not None:
                    os.replace(previous, dest)
                else:
                    dest.unlink()
        self._changed.clear()

    def commit(self) -> None:
        """Drop the kept previous files."""
        for _dest, previous in self._changed:
            if previous is not None:
                with contextlib.suppress(OSError):
                    previous.unlink()
        self._changed.clear()


_ACTIVE: contextvars.ContextVar[Transaction | None] = contextvars.ContextVar("kfusd_transaction", default=None)


@contextlib.contextmanager
def all_or_nothing() -> Iterator[Transaction]:
    """Every atomic write inside the block stands, or (on any exception, KeyboardInterrupt included) none does:
    replaced files are restored and new files removed, then the exception propagates."""
    txn = Transaction()
    token = _ACTIVE.set(txn)
    try:
        yield txn
    except BaseException:
        txn.rollback()
        raise
    else:
        txn.commit()
    finally:
        _ACTIVE.reset(token)


@contextlib.contextmanager
def atomic_path(dest: str | os.PathLike[str], suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``dest``; on success it replaces ``dest`` in one rename.

    On any exception the temporary file is removed and ``dest`` is left as it was (absent or the previous
    file). ``suffix`` defaults to ``dest``'s own suffix so that libraries choosing a format by extension
    (usd-core, pygltflib) write the right one.
    """
    dest = Path(dest)
    try:
        fd, tmp = tempfile.mkstemp(
            prefix=f".{dest.name}.", suffix=suffix if suffix is not None else dest.suffix, dir=dest.parent
        )
    except OSError as e:  # a read-only or full folder: name the file the user asked for, not the temporary
        raise OSError(e.errno, e.strerror, str(dest)) from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        mode = 0o666 & ~_umask()
        os.chmod(tmp_path, mode)
        txn = _ACTIVE.get()
        if txn is not None:
            txn.before_replace(dest)
        os.replace(tmp_path, dest)
    except OSError as e:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        if e.filename is None or str(e.filename) == str(tmp_path):
            raise OSError(e.errno, e.strerror, str(dest)) from None  # name the file the user asked for
        raise
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def write_bytes_atomic(dest: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``dest`` atomically."""
    with atomic_path(dest) as tmp:
        tmp.write_bytes(data)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
