"""Pictures of a compress run: motion graphs before and after, with the kept keys marked, and the error over time.

:func:`plot_result` writes PNG files (matplotlib, the optional extra ``kfusd[plot]``, imported only here and only
when called; drawn with the Agg canvas directly, so no GUI backend and no global pyplot state is touched):

- per animation, ``<input stem>.a<NN>.error.png``: the world-space position error over time (mm) -- the worst
  joint at each time, and the chosen joints -- with the ``--max-error`` bound for the bounded method;
- per chosen joint, ``<input stem>.a<NN>.j<JJJ>.<joint>.png``: its motion graphs like the paper's Figs. 10-12
  -- the rotation as H/P/B angle curves in degrees (:func:`kfusd.paper.motion_graph.motion_graph`, in the
  track's graph order), the original (every key) under the curve as the output plays back, the kept keys marked
  on it -- and,
  below, that joint's position error over time (mm). A joint's translation (mm) and scale curves are drawn too,
  when animated (a root's translation often explains its error);
- per animation with morph / blend-shape weights, ``<input stem>.a<NN>.weights.png``: the weights track with the
  largest error, its curves (up to 8 targets) before and after with the kept keys, and the weight error over time.

Joints default to the 3 with the largest position error among the joints that have animated channels (an end
joint without channels inherits its error from its parents, whose curves explain it). ``NN`` is the animation's
index in the file, ``JJJ`` the joint's index in its skeleton; joint names are reduced to letters, digits, ``-``,
``_`` and ``.``. Same inputs give the same file names and the same pixels.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from kfusd.compress import ClipResult, CompressResult
from kfusd.errors import UsageError
from kfusd.model import Clip, Kind, Track

DEFAULT_JOINTS = 3
"""Joints drawn per animation when none are chosen."""

_ORIGINAL = "#9a9a9a"
_AFTER = ("#1f77b4", "#d62728", "#2ca02c")
_ERROR = "#7b3294"
_DPI = 100
_MAX_WEIGHT_CURVES = 8
_WEIGHT_COLORS = ("C0", "C1", "C2", "C3", "C4", "C5", "C6", "C8", "C9")
"""matplotlib's cycle without its grey (C7), which the original curve uses."""


def _matplotlib() -> tuple[Any, Any]:
    """(Figure, FigureCanvasAgg), or a UsageError saying how to install the extra."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise UsageError(None, "plots need matplotlib: pip install 'kfusd[plot]' (or pip install matplotlib)") from None
    return Figure, FigureCanvasAgg


def require_matplotlib() -> None:
    """Raise the UsageError of a missing ``kfusd[plot]`` extra now (the CLI calls it before any work)."""
    _matplotlib()


def _slug(name: str) -> str:
    """A file-name-safe form of a joint name (USD joint paths keep their last element)."""
    leaf = name.rsplit("/", 1)[-1] or name
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", leaf).strip("._") or "joint"


def point_errors_mm(res: ClipResult, virtual_distance_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample times (M,) and world-space position error (M, J) in mm of the reduced clip against the original
    (the worst of each joint and its virtual points; see :mod:`kfusd.metric`)."""
    from kfusd.metric import ErrorMeter

    meter = ErrorMeter(res.original, virtual_distance_m=virtual_distance_m)
    worst, _origin = meter.point_errors(res.reduced)
    return meter.times, worst * 1e3


def _joint_tracks(clip: Clip, joint: int) -> list[Track]:
    """The tracks drawn for a joint, in the order rotation, translation, scale."""
    order = {Kind.ROTATION: 0, Kind.TRANSLATION: 1, Kind.SCALE: 2}
    return sorted((t for t in clip.tracks if t.joint == joint and t.kind in order), key=lambda t: order[t.kind])


def _graphs(track: Track, values: np.ndarray, clip: Clip) -> tuple[np.ndarray, list[str], str]:
    """Curves (N, C) of ``values`` of ``track``'s kind, their labels and the y unit."""
    if track.kind == Kind.ROTATION:
        from kfusd.paper.motion_graph import axis_labels, graph_order, motion_graph

        order = graph_order(track, clip.skeleton.up_axis)
        about = axis_labels(order)
        return motion_graph(values, order), [f"{k} (about {v})" for k, v in about.items()], "deg"
    if track.kind == Kind.TRANSLATION:
        return values * clip.skeleton.meters_per_unit * 1e3, ["X", "Y", "Z"], "mm"
    if track.kind == Kind.SCALE:
        return values, ["X", "Y", "Z"], "scale"
    return values[:, :_MAX_WEIGHT_CURVES], [f"w{i}" for i in range(min(values.shape[1], _MAX_WEIGHT_CURVES))], ""


def _played(track: Track, reduced: Track | None, times: np.ndarray) -> np.ndarray:
    """The reduced track as the output plays it (storage rounding included) at ``times``; without a reduced
    track, the original's values."""
    from kfusd.interpolate import evaluate
    from kfusd.storage import stored_track

    return evaluate(stored_track(reduced if reduced is not None else track), times)


def _align_branch(after: np.ndarray, before: np.ndarray) -> np.ndarray:
    """Shift angle curves by whole turns so they start on the same branch as the original (degrees)."""
    if not len(after):
        return after
    turns = np.round((before[0] - after[0]) / 360.0)
    return after + 360.0 * turns


def choose_joints(res: ClipResult, errors_mm: np.ndarray, count: int = DEFAULT_JOINTS) -> list[int]:
    """The ``count`` joints with the largest position error among those with a drawable (joint) track,
    largest first; ties keep skeleton order."""
    clip = res.original
    drawable = sorted({t.joint for t in clip.tracks if t.joint >= 0 and t.kind != Kind.WEIGHTS})
    if not drawable or errors_mm.size == 0:
        return drawable[:count]
    peak = errors_mm.max(axis=0)
    return sorted(drawable, key=lambda j: (-peak[j], j))[:count]


def _options(result: CompressResult, res: ClipResult) -> Any:
    """The options a clip was reduced with: resolved for its skeleton (relative lengths, default bound)."""
    return getattr(res, "options", None) or result.options


def _tolerance_mm(o: Any) -> float | None:
    return o.max_error_m * 1e3 if o.method == "bounded" and o.keep is None else None


def _method_text(o: Any, weights: bool = False) -> str:
    if o.method == "paper":
        text = f"paper method, threshold {o.threshold:g}"
    elif weights:
        text = f"bounded, max weight error {o.max_weight_error:g}"
    else:
        text = f"bounded, max error {o.max_error_m * 1e3:.3g} mm"
    return text + (f", keep {o.keep:g}" if o.keep is not None else "")


def _save(fig: Any, canvas_cls: Any, path: Path) -> Path:
    import io

    from kfusd.io.atomic import write_bytes_atomic

    canvas_cls(fig)
    _fit_left(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI, metadata={"Software": None})
    write_bytes_atomic(path, buf.getvalue())
    return path


def _error_axis(ax: Any, times: np.ndarray, err: np.ndarray, tol: float | None, label: str) -> None:
    ax.plot(times, err, color=_ERROR, lw=1.2, label=label)
    if len(err):
        k = int(np.argmax(err))
        ax.plot([times[k]], [err[k]], "v", color=_ERROR, ms=7, label=f"max {err[k]:.3g} mm at {times[k]:.2f} s")
    if tol is not None:
        ax.axhline(tol, color="black", ls="--", lw=0.9, label=f"bound {tol:g} mm")
    ax.set_ylabel("position error (mm)")
    _headroom(ax, max(float(err.max()) if len(err) else 0.0, tol or 0.0))
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8, framealpha=0.9)


_SPARSE_KEYS = 150
"""Up to this many kept keys per curve, they are drawn as open circles; more get smaller filled dots."""


def _key_marker(n: int, color: str) -> dict[str, Any]:
    """Marker style for ``n`` kept keys on one curve: readable whether a clip keeps 20 keys or 2000."""
    if n <= _SPARSE_KEYS:
        return {"ms": 3.2, "mfc": "white", "mew": 1.0}
    return {"ms": max(1.0, 3.2 * (_SPARSE_KEYS / n) ** 0.5), "mfc": color, "mew": 0.0}


def _margins(fig: Any, top_in: float, bottom_in: float = 0.55, gap_in: float = 0.25, right: float = 0.985) -> None:
    """Fixed margins in inches (as tight as ``tight_layout`` for these figures, at a fraction of its cost)."""
    h = fig.get_figheight()
    rows = max(1, len(fig.axes))
    avg = (h - top_in - bottom_in - gap_in * (rows - 1)) / rows
    fig.subplots_adjust(
        left=0.085, right=right, bottom=bottom_in / h, top=1 - top_in / h, hspace=gap_in / max(avg, 0.1)
    )


def _fit_left(fig: Any, pad_in: float = 0.08) -> None:
    """Widen the left margin until every y label and tick label is inside the figure (none clipped), and line
    the y labels up; measured on one draw."""
    fig.align_ylabels(fig.axes)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    width_px = fig.get_figwidth() * fig.dpi
    x0 = min((ax.get_tightbbox(renderer).x0 for ax in fig.axes), default=0.0)
    need = pad_in * fig.dpi - x0
    if need > 0:
        left = fig.subplotpars.left + need / width_px
        fig.subplots_adjust(left=min(left, 0.4))


def _plain_ticks(ax: Any) -> None:
    """y tick labels as plain values: no offset text (``1e-5-1.0721``) above a nearly constant translation."""
    formatter = ax.yaxis.get_major_formatter()
    if hasattr(formatter, "set_useOffset"):
        formatter.set_useOffset(False)
        formatter.set_scientific(False)


def _headroom(ax: Any, top: float) -> None:
    """y from 0 to 15% above ``top`` (the max marker stays inside the axes)."""
    ax.set_ylim(0, top * 1.15 if top > 0 else 1.0)


def _panels(res: ClipResult, track: Track) -> dict[str, Any]:
    """One track's curves before and after, the kept keys on the after curve, labels and unit."""
    clip = res.original
    reduced = {t.id: t for t in res.reduced.tracks}.get(track.id)
    before, labels, unit = _graphs(track, track.values, clip)
    after, _, _ = _graphs(track, _played(track, reduced, track.times), clip)
    if track.kind == Kind.ROTATION:
        after = _align_branch(after, before)
    kept_t = reduced.times if reduced is not None else track.times
    kept_v = np.stack([np.interp(kept_t, track.times, after[:, c]) for c in range(after.shape[1])], axis=1)
    return {
        "track": track,
        "before": before,
        "after": after,
        "kept_t": kept_t,
        "kept_v": kept_v,
        "labels": labels,
        "unit": unit,
        "keys_after": len(kept_t),
    }


_WHAT = {Kind.ROTATION: "rotation", Kind.TRANSLATION: "translation", Kind.SCALE: "scale"}


def _joint_figure(
    result: CompressResult, res: ClipResult, joint: int, times: np.ndarray, errors_mm: np.ndarray, path: Path
) -> Path:
    opts = _options(result, res)
    Figure, Canvas = _matplotlib()
    from matplotlib.lines import Line2D

    clip = res.original
    name = clip.skeleton.names[joint]
    panels = [_panels(res, t) for t in _joint_tracks(clip, joint)]
    rows = [(p, c) for p in panels for c in range(p["after"].shape[1])]
    row_height = 2.0 if len(rows) <= 3 else 1.55
    height = row_height * len(rows) + 2.6
    fig = Figure(figsize=(11, height))
    axes = fig.subplots(len(rows) + 1, 1, sharex=True, gridspec_kw={"height_ratios": [1] * len(rows) + [1.2]})
    axes = np.atleast_1d(axes)
    keys = (
        ", ".join(f"{_WHAT[p['track'].kind]} {p['track'].keys} -> {p['keys_after']} keys" for p in panels)
        or "no animated channel (its error comes from its parents)"
    )
    fig.suptitle(f"{clip.name} - joint {name}: {keys}; {_method_text(opts)}", fontsize=11, y=1 - 0.22 / height)
    err = errors_mm[:, joint]
    t_max = float(times[int(np.argmax(err))]) if len(err) else None
    for ax, (p, c) in zip(axes[:-1], rows, strict=True):
        track = p["track"]
        color = _AFTER[c % len(_AFTER)]
        ax.plot(track.times, p["before"][:, c], color=_ORIGINAL, lw=3.2, alpha=0.8)
        ax.plot(track.times, p["after"][:, c], color=color, lw=1.1)
        ax.plot(p["kept_t"], p["kept_v"][:, c], "o", color=color, **_key_marker(p["keys_after"], color))
        if t_max is not None:
            ax.axvline(t_max, color=_ERROR, ls=":", lw=0.9)
        unit = f" ({p['unit']})" if p["unit"] else ""
        prefix = "" if track.kind == Kind.ROTATION else f"{_WHAT[track.kind]} "
        ax.set_ylabel(f"{prefix}{p['labels'][c]}{unit}")
        _plain_ticks(ax)
        ax.grid(alpha=0.3)
    handles = [
        Line2D([], [], color=_ORIGINAL, lw=3.2, alpha=0.8, label="original (every key)"),
        Line2D([], [], color="#333333", lw=1.1, label="after reduction, as the output plays back"),
        Line2D(
            [],
            [],
            color="#333333",
            ls="",
            marker="o",
            label="kept keys",
            **_key_marker(max((p["keys_after"] for p in panels), default=0), "#333333"),
        ),
        Line2D([], [], color=_ERROR, ls=":", lw=0.9, label="time of the largest error"),
    ]
    if rows:
        anchor = (0.5, 1 - 0.38 / height)
        fig.legend(handles=handles, loc="upper center", bbox_to_anchor=anchor, ncol=4, fontsize=9, frameon=False)
    _error_axis(
        axes[-1],
        times,
        err,
        _tolerance_mm(opts),
        f"{name}, world space (its parents' errors included)",
    )
    axes[-1].set_xlabel("time (s)")
    _margins(fig, top_in=0.85 if rows else 0.45)
    return _save(fig, Canvas, path)


def _weights_figure(result: CompressResult, res: ClipResult, track: Track, path: Path) -> Path:
    from kfusd.metric import track_error

    opts = _options(result, res)

    Figure, Canvas = _matplotlib()
    clip = res.original
    reduced = {t.id: t for t in res.reduced.tracks}.get(track.id)
    played = _played(track, reduced, track.times)
    before, labels, _ = _graphs(track, track.values, clip)
    after = played[:, : before.shape[1]]
    kept_t = reduced.times if reduced is not None else track.times
    n_after = len(kept_t)
    fig = Figure(figsize=(11, 6.5))
    ax, ax_err = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    fig.suptitle(
        f"{clip.name} - {track.id}: weights, {track.keys} -> {n_after} keys; {_method_text(opts, weights=True)}",
        fontsize=11,
    )
    for c in range(before.shape[1]):
        color = _WEIGHT_COLORS[c % len(_WEIGHT_COLORS)]
        ax.plot(track.times, before[:, c], color=_ORIGINAL, lw=3.0, alpha=0.7, label="original" if c == 0 else None)
        ax.plot(track.times, after[:, c], color=color, lw=1.1, label=labels[c])
        ax.plot(kept_t, np.interp(kept_t, track.times, after[:, c]), "o", color=color, **_key_marker(n_after, color))
    ax.set_ylabel("weight")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8, title="o = kept keys", title_fontsize=8)
    err = track_error(Kind.WEIGHTS, track.values, played)
    ax_err.plot(track.times, err, color=_ERROR, lw=1.2, label="largest weight difference")
    if opts.method == "bounded" and opts.keep is None:
        ax_err.axhline(opts.max_weight_error, color="black", ls="--", lw=0.9, label=f"bound {opts.max_weight_error:g}")
    ax_err.set_ylabel("weight error")
    ax_err.set_xlabel("time (s)")
    ax_err.set_ylim(bottom=0)
    ax_err.grid(alpha=0.3)
    ax_err.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8)
    _margins(fig, top_in=0.5, right=0.82)
    return _save(fig, Canvas, path)


def _overview_figure(
    result: CompressResult, res: ClipResult, joints: list[int], times: np.ndarray, errors_mm: np.ndarray, path: Path
) -> Path:
    Figure, Canvas = _matplotlib()
    clip = res.original
    fig = Figure(figsize=(11, 4.2))
    ax = fig.subplots(1, 1)
    names = clip.skeleton.names
    worst = errors_mm.max(axis=1)
    worst_joint = np.argmax(errors_mm, axis=1)
    k = int(np.argmax(worst))
    ax.fill_between(times, 0, worst, color=_ERROR, alpha=0.18, lw=0, label="worst joint at each time")
    for i, j in enumerate(joints):
        ax.plot(times, errors_mm[:, j], lw=1.0, color=f"C{i}", label=names[j])
    ax.plot([times[k]], [worst[k]], "v", color=_ERROR, ms=8, label=f"max {worst[k]:.3g} mm: {names[worst_joint[k]]}")
    opts = _options(result, res)
    tol = _tolerance_mm(opts)
    if tol is not None:
        ax.axhline(tol, color="black", ls="--", lw=0.9, label=f"bound {tol:g} mm")
    ax.set_title(
        f"{clip.name}: world-space position error, {clip.keys} -> {res.reduced.keys} keys "
        f"({100.0 * res.reduced.keys / max(clip.keys, 1):.1f}% kept); {_method_text(opts)}",
        fontsize=11,
    )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error (mm)")
    _headroom(ax, max(float(worst[k]), tol or 0.0))
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    _margins(fig, top_in=0.4)
    return _save(fig, Canvas, path)


def _named_joints(clip: Clip, joints: list[str]) -> tuple[list[int], set[str]]:
    """Indices of the joints of ``clip`` named in ``joints`` (full name or, for USD paths, the last element),
    and the names found."""
    chosen, found = [], set()
    for want in joints:
        for j, n in enumerate(clip.skeleton.names):
            if want in (n, n.rsplit("/", 1)[-1]) and j not in chosen:
                chosen.append(j)
                found.add(want)
                break
    return chosen, found


def _worst_weights_track(res: ClipResult) -> Track | None:
    weights = [t for t in res.original.tracks if t.kind == Kind.WEIGHTS]
    if not weights:
        return None
    by_id = {te.track_id: te.max for te in getattr(res.error, "tracks", [])}
    return max(weights, key=lambda t: by_id.get(t.id, 0.0))


def plot_result(result: CompressResult, folder: Path, joints: list[str] | None = None) -> list[Path]:
    """Draw the pictures of ``result`` into ``folder`` (created if missing); returns the PNG paths written, in a
    fixed order (per animation: the error overview, one file per joint in the order drawn, then the weights).

    ``joints``: names to draw (USD joint paths may be given by their last element); default: the
    :data:`DEFAULT_JOINTS` with the largest position error, and the weights track with the largest error.
    A named joint found in no animation is a UsageError (raised before anything is drawn).
    """
    _matplotlib()
    named: list[tuple[list[int], set[str]]] = []
    if joints is not None:
        named = [_named_joints(res.original, joints) for res in result.clips]
        found = set().union(*(f for _, f in named)) if named else set()
        missing = [j for j in joints if j not in found]
        if missing:
            raise UsageError(None, f"no joint named {', '.join(map(repr, missing))} in {result.input}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    stem = result.input.stem
    written: list[Path] = []
    for a, res in enumerate(result.clips):
        clip = res.original
        prefix = f"{stem}.a{a:02d}"
        if not clip.tracks or not len(clip.sample_times()):
            continue
        if len(clip.skeleton):
            times, errors_mm = point_errors_mm(res, _options(result, res).virtual_distance_m)
            chosen = choose_joints(res, errors_mm) if joints is None else named[a][0]
            if chosen:
                written.append(_overview_figure(result, res, chosen, times, errors_mm, folder / f"{prefix}.error.png"))
            for j in chosen:
                path = folder / f"{prefix}.j{j:03d}.{_slug(clip.skeleton.names[j])}.png"
                written.append(_joint_figure(result, res, j, times, errors_mm, path))
        weights = _worst_weights_track(res) if joints is None else None
        if weights is not None:
            written.append(_weights_figure(result, res, weights, folder / f"{prefix}.weights.png"))
    return written
