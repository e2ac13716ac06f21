"""Progress on stderr, for long files and batches, shown on a terminal only; drawn by ``tqdm``.

    for job in progress(jobs, total=len(jobs), label="compress", enabled=not args.quiet,
                        describe=lambda job: job.path.name):
        run(job)

A batch draws ``compress  30%|###       | 3/10 [00:42<01:38], cmu_01_03.bvh: reduce 12s``; a single file draws no
count (no ``0/1 0%``) but the stage it is in: ``compress cmu_01_03.bvh: reduce 12s``. The pipeline names its
stages with :func:`stage` (``read``, ``reduce``, ``verify``, ``write``); the line keeps ticking while one long
stage runs.

- Drawn only when ``enabled`` and stderr is a terminal: never in logs, pipes, CI or under ``--quiet``.
- Written to a duplicate of the terminal's file descriptor, taken when the bar starts, so code that redirects
  file descriptor 2 meanwhile (the USD adapter captures USD's own diagnostics that way) neither swallows the bar
  nor finds it among its captured lines.
- Erased when the iteration ends, fails or is abandoned, so what is printed next starts on a clean line.
- ``tqdm`` is imported when the first bar is drawn, so a run off a terminal or under ``--quiet`` never loads it.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import IO, TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:  # tqdm is imported when a bar is drawn (on a terminal): not at start-up, nor off a terminal
    from tqdm import tqdm

T = TypeVar("T")

TICK_SECONDS = 0.5
"""How often the line is redrawn while an item takes long."""

STAGES = ("read", "reduce", "verify", "write")
"""The stages of one file, in order, as :func:`stage` names them."""

_active: list[ProgressBar] = []
"""The bars drawing now (innermost last); :func:`stage` reports to the last one."""


def should_show(enabled: bool = True, stream: IO[str] | None = None) -> bool:
    """Whether a bar would be drawn: ``enabled`` and ``stream`` (default stderr) is a terminal."""
    stream = sys.stderr if stream is None else stream
    if not enabled:
        return False
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed or unusual streams
        return False


def _fmt_seconds(s: float) -> str:
    s = int(round(s))
    return f"{s // 60}:{s % 60:02d}" if s >= 60 else f"{s}s"


def stage(name: str) -> None:
    """Say which stage of the current item is running (``read``, ``reduce``, ``verify``, ``write``); shown on the
    active bar, if any (none off a terminal: then this costs nothing)."""
    if _active:
        _active[-1].set_stage(name)


class ProgressBar:
    """A bar advanced by hand (``start_item`` / ``update``); ``close`` it (or use it as a context manager).
    Draws nothing unless ``enabled`` and stderr (or the given ``stream``) is a terminal. With ``total`` 1 it shows
    the item and its stage instead of a count."""

    def __init__(
        self,
        total: int | None,
        label: str = "",
        enabled: bool = True,
        stream: IO[str] | None = None,
        tick: float = TICK_SECONDS,
    ) -> None:
        self.total = total
        self.label = label
        self.done = 0
        self.current = ""
        self.stage = ""
        self.active = should_show(enabled, stream)
        self._own_stream = False
        self.stream: IO[str] | None = None
        self._bar: tqdm | None = None
        self._single = False
        self._item_start = self._stage_start = time.monotonic()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if not self.active:
            return
        from tqdm import tqdm  # ~0.05 s of start-up, paid only where a bar is drawn

        self.stream, self._own_stream = self._open(stream)
        single = self._single = total is not None and total <= 1
        self._bar = tqdm(
            total=None if single else total,
            desc=label,
            file=self.stream,
            leave=False,
            ncols=max(40, shutil.get_terminal_size((80, 24)).columns - 1),
            mininterval=0,
            bar_format="{desc}{postfix}"
            if single
            else "{desc} {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}]{postfix}",
        )
        _active.append(self)
        if tick > 0:
            self._thread = threading.Thread(target=self._ticker, args=(tick,), name="kfusd-progress", daemon=True)
            self._thread.start()

    @staticmethod
    def _open(stream: IO[str] | None) -> tuple[IO[str], bool]:
        """The stream to draw on: for the process's stderr, a duplicate of its descriptor (see module doc)."""
        if stream is not None and stream is not sys.stderr:
            return stream, False
        try:
            fd = os.dup(sys.stderr.fileno())
            return os.fdopen(fd, "w", encoding=sys.stderr.encoding or "utf-8", errors="replace"), True
        except (AttributeError, OSError, ValueError):
            return sys.stderr, False

    def _ticker(self, tick: float) -> None:
        while not self._stop.wait(tick):
            self._draw()

    def _postfix(self) -> str:
        if not self.current:
            return ""
        now = time.monotonic()
        where = f"{self.current}: {self.stage}" if self.stage else self.current
        return f" {where} {_fmt_seconds(now - (self._stage_start if self.stage else self._item_start))}"

    def _draw(self) -> None:
        with self._lock:
            if self._bar is None:
                return
            try:
                if self._single:  # the whole line is the label, the item and its stage
                    self._bar.set_description_str(f"{self.label}{self._postfix()}", refresh=False)
                else:
                    self._bar.set_postfix_str(self._postfix().strip(), refresh=False)
                self._bar.refresh()
            except (OSError, ValueError):
                self.active = False
                self._bar = None

    def start_item(self, name: str) -> None:
        """Name the item now being worked on (shown with its elapsed time)."""
        self.current = name
        self.stage = ""
        self._item_start = time.monotonic()
        self._draw()

    def set_stage(self, name: str) -> None:
        """Name the stage of the current item (see :func:`stage`)."""
        self.stage = name
        self._stage_start = time.monotonic()
        self._draw()

    def update(self, n: int = 1) -> None:
        """Advance by ``n`` finished items."""
        self.done += n
        self.current = self.stage = ""
        with self._lock:
            if self._bar is not None and self._bar.total is not None:
                self._bar.update(n)
        self._draw()

    def close(self) -> None:
        """Stop ticking and erase the bar."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        with self._lock:
            if self._bar is not None:
                with contextlib.suppress(OSError, ValueError):
                    self._bar.close()  # leave=False: erases its line
                self._bar = None
            if self in _active:
                _active.remove(self)
            self.active = False
            if self._own_stream and self.stream is not None:
                self.stream.close()
            self.stream = None

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def progress(
    iterable: Iterable[T],
    total: int | None = None,
    label: str = "",
    enabled: bool = True,
    *,
    describe: Callable[[T], Any] | None = None,
    stream: IO[str] | None = None,
    tick: float = TICK_SECONDS,
) -> Iterator[T]:
    """Yield the items of ``iterable`` while drawing a bar on stderr when ``enabled`` and stderr is a terminal.

    An item counts as done when the consumer asks for the next one. ``total`` defaults to ``len(iterable)``
    where it has one. ``describe(item)`` names the item being worked on. ``stream`` replaces stderr (tests)."""
    if total is None:
        try:
            total = len(iterable)  # type: ignore[arg-type]
        except TypeError:
            total = None
    bar = ProgressBar(total, label, enabled, stream, tick)
    try:
        for item in iterable:
            if describe is not None and bar.active:
                bar.start_item(str(describe(item)))
            yield item
            bar.update()
    finally:
        bar.close()
