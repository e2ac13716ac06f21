"""The keyframe extraction method of Matsuda & Kondo, "Keyframes Extraction Method for Motion Capture Data"
(J. Geometry and Graphics 8(1), 2004), as faithfully as the paper allows. One module per step:

- :mod:`.motion_graph` -- each joint's rotation as three continuous angle curves H/P/B (degrees);
- :mod:`.segmentation` -- straight-line sections (section 2.2, Figs. 3-4);
- :mod:`.isd` -- characteristic frames by natural-spline refinement, threshold 0.13 (section 2.1);
- :mod:`.overlap` -- full keyframes, the union over a joint's graphs ("Lap", Fig. 5);
- :mod:`.reduction` -- fixed and reduction frames ("Del", Figs. 6-7);
- :mod:`.ratio` -- ratio control (``keep``);
- :mod:`.reconstruct` -- natural-spline reconstruction and its error in degrees;
- :mod:`.statistics` -- Tables 1-2 (F, H/P/B, Lap, Del, Ratio, Average) and their plain-text layout.

:func:`reduce_paper` runs it on a :class:`~kfusd.model.Clip`. Documented extensions beyond the paper, which
treats joint rotations only: translation and scale tracks are reduced the same way on their x, y, z curves (scene
units), weights tracks on one curve per target; tracks of one key-sharing group get the union of their members'
kept frames (so they keep identical key times, as the formats need).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from kfusd.model import Clip, Kind, Track
from kfusd.paper.isd import ISD_THRESHOLD
from kfusd.paper.motion_graph import axis_labels, track_motion_graph
from kfusd.paper.pipeline import Extraction, extract
from kfusd.paper.ratio import meet_keep
from kfusd.paper.reconstruct import ReconstructionError, reconstruction_error
from kfusd.paper.statistics import PartRow, average_row
from kfusd.paper.statistics import format_table as _format_rows

__all__ = [
    "ISD_THRESHOLD",
    "PaperResult",
    "PaperTable",
    "PartRow",
    "TrackReduction",
    "format_table",
    "reduce_paper",
    "track_graphs",
]


@dataclass(frozen=True)
class TrackReduction:
    """What the method did to one track."""

    track_id: str
    name: str
    """The joint's name (the track id for tracks of no joint)."""
    kind: Kind
    order: str | None
    """Rotation graph order, e.g. "ZYX" (H about Z, P about Y, B about X); None for other kinds."""
    labels: tuple[str, ...]
    """Graph names: ("H", "P", "B"), ("X", "Y", "Z") or ("w0", "w1", ...)."""
    frames: int
    """F: the track's original key count."""
    threshold: float
    """The ISD threshold of the run used (the given one, or the one ratio control found)."""
    extraction: Extraction
    kept: np.ndarray
    """The method's key frames for this track ("Del"; exactly the ``keep`` count under ratio control)."""
    clip_keys: np.ndarray
    """The key indices the reduced clip keeps: ``kept`` united over the track's key-sharing group."""
    error: ReconstructionError
    """Natural-spline reconstruction error of the graphs from ``clip_keys``; degrees for rotations, else the
    track's own units."""

    @property
    def row(self) -> PartRow:
        """This track's line of a Table 1-2 style table."""
        e = self.extraction
        return PartRow(self.name, self.frames, tuple(len(c) for c in e.characteristic), len(e.full), len(self.kept))


@dataclass(frozen=True)
class PaperTable:
    """Tables 1-2: one row per rotation track (joint), plus the Average row."""

    rows: tuple[PartRow, ...]
    average: PartRow | None
    """Column means over the moving joints (all joints when none moves), as the paper averages body parts."""
    average_all: PartRow | None = None
    """Column means over every joint, still ones included (None when no joint is still)."""

    @classmethod
    def of(cls, rows: Sequence[PartRow]) -> PaperTable:
        """The table of ``rows`` with its Average over moving joints and, if some are still, the all-joints row."""
        rows = tuple(rows)
        if not rows:
            return cls(rows, None)
        moving = [r for r in rows if not r.still] or list(rows)
        everything = average_row(rows, "All joints") if len(moving) < len(rows) else None
        return cls(rows, average_row(moving, "Average"), everything)

    def format(self, title: str | None = None) -> str:
        """Plain text in the paper's layout: the title, a legend, the rows (still joints marked ``(still)``), the
        Average over moving joints and the all-joints row."""
        head = "\n".join(([title] if title else []) + legend(self))
        return _format_rows(self.rows, average=self.average, title=head, extra=self.average_all)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: one dict per row (name, F, H, P, B, Lap, Del, ratio, still) and the average rows."""
        avg = None if self.average is None else _row_dict(self.average)
        out: dict[str, Any] = {"rows": [_row_dict(r) for r in self.rows], "average": avg}
        if self.average_all is not None:
            out["average_all"] = _row_dict(self.average_all)
        return out

    def __str__(self) -> str:
        return self.format()


@dataclass(frozen=True)
class PaperResult:
    clip: Clip
    """The reduced clip: every track a subset of its original keys."""
    tracks: tuple[TrackReduction, ...]
    """Per track of the input, in clip order (rotations, translations, scales and weights)."""
    table: PaperTable
    """The rotation tracks as Tables 1-2."""

    @property
    def reconstruction_error_deg(self) -> dict[str, tuple[float, float]]:
        """Per joint (rotation tracks): (max, mean) natural-spline error of its H/P/B graphs, degrees."""
        return {t.name: (t.error.max, t.error.mean) for t in self.tracks if t.kind == Kind.ROTATION}

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary for the report: the table, and per track its order, threshold, counts and error."""
        return {
            "table": self.table.to_dict(),
            "tracks": [
                {
                    "track": t.track_id,
                    "name": t.name,
                    "kind": t.kind.value,
                    "order": t.order,
                    "threshold": t.threshold,
                    "frames": t.frames,
                    "per_graph": dict(zip(t.labels, (len(c) for c in t.extraction.characteristic), strict=True)),
                    "lap": len(t.extraction.full),
                    "del": len(t.kept),
                    "clip_keys": len(t.clip_keys),
                    "reconstruction_error_max": t.error.max,
                    "reconstruction_error_mean": t.error.mean,
                    "error_units": "deg" if t.kind == Kind.ROTATION else "track units",
                }
                for t in self.tracks
            ],
        }


def _row_dict(row: PartRow) -> dict[str, Any]:
    h, p, b = (list(row.axes) + [None, None, None])[:3]
    return {"name": row.name, "F": row.frames, "H": h, "P": p, "B": b, "Lap": row.lap, "Del": row.kept} | {
        "ratio": row.ratio,
        "still": row.still,
    }


def legend(table: PaperTable) -> list[str]:
    """What the table's columns mean (its Ratio is the share *removed*, unlike the summary's "% kept")."""
    lines = [
        "F: frames of the original; H/P/B: characteristic frames per graph; Lap: full keyframes; Del: keyframes kept",
        'Ratio = (F - Del) / F, the share of frames REMOVED (the summary\'s "% kept" is the share kept)',
    ]
    if table.average_all is not None:
        lines.append(
            f"(still): joint whose graphs each move less than {STILL_RANGE_DEG:g} deg; Average is over moving "
            "joints, All joints includes the still ones"
        )
    return lines


def format_table(table: PaperTable | Sequence[PartRow], title: str | None = None) -> str:
    """Tables 1-2 layout of a :class:`PaperTable` (or of bare rows, averaged here)."""
    if isinstance(table, PaperTable):
        return table.format(title)
    return PaperTable.of(list(table)).format(title)


def track_graphs(track: Track, up_axis: str = "Y") -> tuple[np.ndarray, str | None, tuple[str, ...]]:
    """A track's graphs (N, C) with their order and labels: H/P/B degrees for rotations (see
    :mod:`kfusd.paper.motion_graph`), else the component curves as stored."""
    if track.kind == Kind.ROTATION:
        graphs, order = track_motion_graph(track, up_axis)
        return graphs, order, ("H", "P", "B")
    if track.kind in (Kind.TRANSLATION, Kind.SCALE):
        return track.values.copy(), None, ("X", "Y", "Z")
    return track.values.copy(), None, tuple(f"w{i}" for i in range(track.components))


def reduce_paper(clip: Clip, *, threshold: float = ISD_THRESHOLD, keep: float | None = None) -> PaperResult:
    """Reduce every track of ``clip`` with the paper method.

    ``threshold``: the ISD threshold (share of each graph's amplitude W / 2, see :mod:`kfusd.paper.isd`).
    ``keep``: if given, a share in (0, 1]; each track then keeps exactly ``max(2, round(keep * F))`` keys by
    ratio control (:mod:`kfusd.paper.ratio`) and ``threshold`` is only the search's starting point.
    The first and last key of every track are always kept. Tracks of one key-sharing group then get the union
    of their kept key times, so a track can end with more keys than its own result.
    """
    if threshold < 0:
        raise ValueError(f"threshold must be >= 0, got {threshold!r}")
    up = clip.skeleton.up_axis
    names = clip.skeleton.names
    partial = []
    for track in clip.tracks:
        graphs, order, labels = track_graphs(track, up)
        if keep is None:
            ext = extract(graphs, track.times, threshold=threshold)
            kept, used = ext.reduced, threshold
        else:
            res = meet_keep(graphs, track.times, keep)
            ext, kept, used = res.extraction, res.keys, res.threshold
        name = names[track.joint] if track.joint >= 0 else track.id
        partial.append((track, graphs, order, labels, ext, kept, used, name))

    # key-sharing groups keep identical key times: unite the kept times of the members
    group_times: dict[str, np.ndarray] = {}
    for track, *_, kept, _used, _name in partial:
        t = track.times[kept]
        group_times[track.group] = np.union1d(group_times.get(track.group, t), t)

    results = []
    tracks = []
    for track, graphs, order, labels, ext, kept, used, name in partial:
        clip_keys = np.flatnonzero(np.isin(track.times, group_times[track.group]))
        err = reconstruction_error(graphs, clip_keys, track.times)
        results.append(
            TrackReduction(track.id, name, track.kind, order, labels, track.keys, used, ext, kept, clip_keys, err)
        )
        tracks.append(track.subset(clip_keys))
    still = {track.id: is_still(graphs) for track, graphs, *_ in partial if track.kind == Kind.ROTATION}
    rows = tuple(dataclasses.replace(r.row, still=still[r.track_id]) for r in results if r.kind == Kind.ROTATION)
    return PaperResult(clip.with_tracks(tracks), tuple(results), PaperTable.of(rows))


STILL_RANGE_DEG = 0.5
"""A joint is *still* when each of its H/P/B graphs spans less than this many degrees over the clip: its rows
(4/4/4 keys, 92-99% removed) say nothing about the method, so the Average row leaves them out, as the paper's
tables list moving body parts."""


def is_still(graphs: np.ndarray) -> bool:
    """Whether rotation graphs (N, 3) in degrees each span less than :data:`STILL_RANGE_DEG`."""
    graphs = np.asarray(graphs, dtype=np.float64)
    if graphs.size == 0:
        return True
    return bool(np.all(np.ptp(graphs, axis=0) < STILL_RANGE_DEG))


def describe_order(order: str) -> str:
    """``"H=Z P=Y B=X"`` for a graph order."""
    return " ".join(f"{k}={v}" for k, v in axis_labels(order).items())
