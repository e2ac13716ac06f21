"""A dependency-free progress bar on stderr, for long files and batches, shown on a terminal only.

    for job in progress(jobs, total=len(jobs), label="compress", enabled=not args.quiet,
                        describe=lambda job: job.path.name):
        run(job)

draws ``compress [########................] 3/10  30% 0:42 left  cmu_01_03.bvh 12s`` and keeps the last part
(the item being worked on and for how long) ticking while one long file is processed.

- Drawn only when ``enabled`` and stderr is a terminal: never in logs, pipes, CI or under ``--quiet``.
- Written to a duplicate of the terminal's file descriptor, taken when the bar starts, so code that redirects
  file descriptor 2 meanwhile (the USD adapter captures USD's own diagnostics that way) neither swallows the bar
  nor finds it among its captured lines.
- Erased when the iteration ends, fails or is abandoned, so what is printed next starts on a clean line.
"""

from __future__ import annotations

import os
import shutil
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import IO, Any, TypeVar

T = TypeVar("T")

_BAR_MIN, _BAR_MAX = 10, 30
TICK_SECONDS = 0.5
"""How often the bar is redrawn while an item takes long."""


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


def render(
    done: int, total: int | None, label: str, elapsed: float, width: int, current: str = "", current_s: float = 0.0
) -> str:
    """One line of the bar, at most ``width`` characters:
    ``label [#####.....] 3/10  30% 4s left  item 2s`` (without a total: ``label 3 done 12s  item 2s``)."""
    head = f"{label} " if label else ""
    item = f"  {current} {_fmt_seconds(current_s)}" if current else ""
    if total:
        frac = min(max(done / total, 0.0), 1.0)
        tail = f" {done}/{total} {100 * frac:3.0f}%"
        if 0 < done < total and elapsed > 0:
            tail += f" {_fmt_seconds(elapsed * (total - done) / done)} left"
        n = min(_BAR_MAX, width - len(head) - len(tail) - 2)
        if n >= _BAR_MIN:
            filled = int(frac * n)
            line = f"{head}[{'#' * filled}{'.' * (n - filled)}]{tail}"
        else:
            line = f"{head.rstrip()}{tail}"
    else:
        line = f"{head}{done} done {_fmt_seconds(elapsed)}"
    return (line + item)[: max(width, 1)]


class ProgressBar:
    """A bar advanced by hand (``start_item`` / ``update``); ``close`` it (or use it as a context manager).
    Draws nothing unless ``enabled`` and stderr (or the given ``stream``) is a terminal."""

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
        self.active = should_show(enabled, stream)
        self._own_stream = False
        self.stream: IO[str] | None = None
        if self.active:
            self.stream, self._own_stream = self._open(stream)
        self._start = self._item_start = time.monotonic()
        self._drawn = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if self.active:
            self._draw()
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

    def _draw(self) -> None:
        with self._lock:
            if not self.active or self.stream is None:
                return
            now = time.monotonic()
            width = max(20, shutil.get_terminal_size((80, 24)).columns - 1)
            line = render(
                self.done, self.total, self.label, now - self._start, width, self.current, now - self._item_start
            )
            pad = " " * max(0, self._drawn - len(line))
            try:
                self.stream.write("\r" + line + pad)
                self.stream.flush()
            except (OSError, ValueError):
                self.active = False
                return
            self._drawn = len(line)

    def start_item(self, name: str) -> None:
        """Name the item now being worked on (shown with its elapsed time)."""
        self.current = name
        self._item_start = time.monotonic()
        self._draw()

    def update(self, n: int = 1) -> None:
        """Advance by ``n`` finished items."""
        self.done += n
        self.current = ""
        self._draw()

    def close(self) -> None:
        """Stop ticking and erase the bar."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        with self._lock:
            if self.active and self.stream is not None and self._drawn:
                try:
                    self.stream.write("\r" + " " * self._drawn + "\r")
                    self.stream.flush()
                except (OSError, ValueError):
                    pass
            self.active = False
            self._drawn = 0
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
