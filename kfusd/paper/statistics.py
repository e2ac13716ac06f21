"""Step 7: the paper's statistics, per part exactly as Tables 1-2.

Columns: Parts, F (frames of the original), H/P/B (characteristic frames of each graph), Lap (full keyframes,
the overlap), Del (keyframes after reduction) and Ratio. The tables' caption says "Del : Lap x 100", but every
printed Ratio is **(F - Del) / F**, the share of frames removed (hip of Table 1: (51 - 25) / 51 = 51.0%);
that is what is computed here.

The Average row is the column mean of F, H, P, B, Lap and Del over the parts, and its Ratio is computed from
those means, (mean F - mean Del) / mean F; that is how the paper's Average rows come out (Table 1: 47.6%,
whereas the mean of the row ratios is 48.1%; Table 2: 50.9% against 51.1%).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class PartRow:
    """One row of a Table 1-2 style table. Counts are floats so the Average row fits."""

    name: str
    frames: float
    """F."""
    axes: tuple[float, ...]
    """Characteristic frames per graph: (H, P, B) for a rotation."""
    lap: float
    """Full keyframes (the overlap)."""
    kept: float
    """Keyframes after reduction ("Del")."""
    still: bool = False
    """The joint does not move (see :func:`kfusd.paper.is_still`); marked ``(still)`` in the table."""

    @property
    def ratio(self) -> float:
        """(F - Del) / F: the share of frames removed, 0..1."""
        return (self.frames - self.kept) / self.frames if self.frames else 0.0


def average_row(rows: Sequence[PartRow], name: str = "Average") -> PartRow:
    """Column means over ``rows``; the Ratio of the result is from the mean F and mean Del, as in the tables."""
    if not rows:
        raise ValueError("no rows to average")
    width = len(rows[0].axes)
    if any(len(r.axes) != width for r in rows):
        raise ValueError("rows have different numbers of graphs")
    m = len(rows)
    return PartRow(
        name,
        sum(r.frames for r in rows) / m,
        tuple(sum(r.axes[i] for r in rows) / m for i in range(width)),
        sum(r.lap for r in rows) / m,
        sum(r.kept for r in rows) / m,
    )


def _cells(row: PartRow, decimals: int, axis_width: int) -> list[str]:
    def num(v: float, width: int = 0) -> str:
        return f"{v:{width}.{decimals}f}" if decimals else f"{round(v):{width}d}"

    axes = "/".join(num(a, axis_width + (decimals + 1 if decimals else 0)) for a in row.axes)
    name = f"{row.name} (still)" if row.still else row.name
    return [name, num(row.frames), axes, num(row.lap), num(row.kept), f"{100.0 * row.ratio:.1f}%"]


def format_table(
    rows: Sequence[PartRow],
    *,
    average: PartRow | None = None,
    title: str | None = None,
    labels: Sequence[str] = ("H", "P", "B"),
    extra: PartRow | None = None,
) -> str:
    """A plain-text table in the paper's layout: Parts, F, H/P/B (``15/ 9/20``), Lap, Del, Ratio, then the
    Average row with one decimal (``average`` defaults to :func:`average_row` of ``rows``) and ``extra`` (another
    averaged row, e.g. over all joints) below it. Still rows are marked ``(still)``."""
    rows = list(rows)
    avg = average if average is not None else (average_row(rows) if rows else None)
    averaged = [r for r in (avg, extra) if r is not None]
    counts = [a for r in rows for a in r.axes] + [a for r in averaged for a in r.axes]
    axis_width = max([2] + [len(str(round(a))) for a in counts])
    cells = [_cells(r, 0, axis_width) for r in rows]
    cells += [_cells(r, 1, axis_width) for r in averaged]
    head = ["Parts", "F", "/".join(labels), "Lap", "Del", "Ratio"]
    widths = [max(len(c[i]) for c in cells + [head]) for i in range(len(head))]

    def line(c: list[str]) -> str:
        return "  ".join([c[0].ljust(widths[0])] + [v.rjust(w) for v, w in zip(c[1:], widths[1:], strict=True)])

    body = [line(c) for c in cells]
    rule = "-" * max(len(b) for b in [line(head)] + body)
    return "\n".join(([title] if title else []) + [line(head), rule] + body)
