"""The sidecar JSON report of a compress run, its short human summary, and its printed tables.

The report's schema is ``schemas/report.schema.json`` (JSON Schema 2020-12). ``REPORT_VERSION`` changes when a
field changes meaning or disappears; added optional fields keep the version.

Units in the report: errors are in the units users think in -- world-space and translation errors in
**millimetres** (``*_mm``), rotation errors in **degrees** (``*_deg``), scale errors as a scale factor, weight
errors in weight units; times in seconds (``*_s``); sizes in bytes. ``options`` repeats the run's options as the
tool takes them (``max_error_m`` in metres). Each track's error appears once, under its key-sharing group; the
animation level holds the aggregates (worst track of each kind, world-space error per joint). Local track errors
are measured as the output's client plays it (``track_errors``, :data:`TRACK_ERRORS`): a quantized glTF output's
stored keys as three.js plays them. Long listings are capped (:data:`TRACKS_LISTED` tracks per group,
:data:`GROUPS_LISTED` groups, :data:`JOINTS_LISTED` joints), their omissions counted; every total and maximum
covers everything.

``animation_bytes`` says how much of a file is animation data, and how that was counted (``method``):

- glTF: the packed bytes of every accessor the animation samplers use (key times shared by samplers counted
  once, sparse indices and values included), read from the file;
- BVH: the bytes of the ``MOTION`` section of the file;
- USD: an **estimate** (``"estimate": true``): the raw payload of the time samples, per animated attribute
  key times x (8-byte time code + elements x components x component bytes). The file itself (usdc with its
  compression, usda text, usdz packaging) may hold them in more or fewer bytes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import stat
import threading
import zlib
from pathlib import Path
from typing import Any, BinaryIO
from urllib.parse import unquote

import numpy as np

from kfusd import __version__
from kfusd.compress import ClipResult, CompressResult
from kfusd.convert.web import converted_gltf
from kfusd.errors import NAME_CHARS, InputError, short_name
from kfusd.interpolate import evaluate, evaluate_keys
from kfusd.io import format_of
from kfusd.io.atomic import write_bytes_atomic
from kfusd.io.gltf_accessors import animation_bytes, animation_bytes_by_kind
from kfusd.io.gltf_read import load_container
from kfusd.metric import track_error
from kfusd.model import Clip, Interpolation, Kind, Storage, Track
from kfusd.threads import workers

REPORT_VERSION = 2
"""2: errors in mm / deg / weight units, sizes with animation bytes, warnings as objects."""

QUANTITY = {
    Kind.ROTATION: "rotation_deg",
    Kind.TRANSLATION: "translation_mm",
    Kind.SCALE: "scale",
    Kind.WEIGHTS: "weights",
}
"""The report's name for each kind's local track error."""

TRACK_UNIT = {Kind.ROTATION: "deg", Kind.TRANSLATION: "mm", Kind.SCALE: "scale", Kind.WEIGHTS: "weight"}
"""The unit of each kind's track error in the report."""

_TO_REPORT_UNIT = {Kind.ROTATION: 1.0, Kind.TRANSLATION: 1e3, Kind.SCALE: 1.0, Kind.WEIGHTS: 1.0}
"""From kfusd.metric's units (deg, m, scale, weight) to the report's (deg, mm, scale, weight)."""

_COMPONENT_BYTES = {
    Storage.FLOAT32: 4,
    Storage.FLOAT16: 2,
    Storage.INT8_NORM: 1,
    Storage.UINT8_NORM: 1,
    Storage.INT16_NORM: 2,
    Storage.UINT16_NORM: 2,
}

_USD_COPY_NOTE = re.compile(r"^wrote (?P<name>.+?): copy of (?P<source>.+?) with ")
"""The USD writer's note for a layer copy it wrote (see kfusd.io.usd_write.plan)."""

_TOLERANCE_SLACK = 1e-9
"""Relative slack when checking measured errors against the options' bounds (float rounding only)."""


# --------------------------------------------------------------------------------------------------- numbers


def _sig(x: float | None, digits: int = 6) -> float | None:
    """``x`` rounded to ``digits`` significant digits (readable, stable JSON); None stays None."""
    if x is None:
        return None
    x = float(x)
    if x != x or x in (float("inf"), float("-inf")):
        return None
    return float(f"{x:.{digits}g}")


def _time(t: float | None) -> float | None:
    return None if t is None else round(float(t), 6)


def _share(after: int, before: int) -> float | None:
    return round(after / before, 6) if before else None


# --------------------------------------------------------------------------------------------------- files


def default_report_path(result: CompressResult) -> Path:
    """``<output stem>.report.json`` beside the output; for a run with no output, ``<input stem>.kf.report.json``."""
    if result.output is not None:
        return result.output.with_name(result.output.stem + ".report.json")
    return result.input.with_name(result.input.stem + ".kf.report.json")


def _input_files(path: Path) -> list[Path]:
    """The file and the files it needs that kfusd also reads and writes (a .gltf's external .bin buffers)."""
    files = [path]
    if path.suffix.lower() == ".gltf":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            for b in data.get("buffers", []):
                uri = b.get("uri") if isinstance(b, dict) else None
                if isinstance(uri, str) and uri and not uri.startswith("data:"):
                    files.append(path.parent / unquote(uri))
        except (OSError, ValueError, AttributeError):
            pass
    return files


def _file_rows(paths: list[Path]) -> list[dict[str, Any]]:
    rows, seen = [], set()
    for p in paths:
        if p in seen:
            continue
        seen.add(p)
        rows.append({"path": str(p), "bytes": p.stat().st_size if p.is_file() else None})
    return rows


def _total(rows: list[dict[str, Any]]) -> int:
    return sum(r["bytes"] or 0 for r in rows)


def _usd_layer_sources(notes: list[str]) -> list[Path]:
    """Input layers of which the USD writer wrote thinned copies (from its notes), so the input total counts the
    same files the output total does."""
    out = []
    for n in notes:
        m = _USD_COPY_NOTE.match(n)
        if m:
            out.append(Path(m.group("source")))
    return out


# --------------------------------------------------------------------------------------------------- animation bytes


def gltf_animation_bytes(path: Path, doc: dict[str, Any] | None = None) -> int:
    """Bytes of the data the animation samplers use in the glTF file ``path``
    (:func:`kfusd.io.gltf_accessors.animation_bytes`: each byte once, compressed size where meshopt). ``doc``:
    its JSON, if already read. InputError if the file cannot be read."""
    doc = load_container(path).doc if doc is None else doc
    try:
        return animation_bytes(doc)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
        raise InputError(path, f"an animation accessor is malformed: {type(e).__name__}: {e}") from None


def gltf_animation_bytes_by_kind(path: Path, doc: dict[str, Any] | None = None) -> dict[str, int]:
    """:func:`gltf_animation_bytes` by kind of data (times, rotation, translation, scale, weights, other; see
    :func:`kfusd.io.gltf_accessors.animation_bytes_by_kind`)."""
    doc = load_container(path).doc if doc is None else doc
    try:
        return animation_bytes_by_kind(doc)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
        raise InputError(path, f"an animation accessor is malformed: {type(e).__name__}: {e}") from None


GZIP_MAX_BYTES = 1 << 28
"""Largest total (256 MiB) of files :func:`gzip_bytes` compresses; beyond it the figure is None (a report must not
take minutes, nor read a huge .bin that declares a small byteLength)."""


def gzip_bytes(paths: list[Path]) -> int | None:
    """What a web server sends: the sum over ``paths`` (a .glb, or a .gltf and its .bin) of each file's size
    after ``gzip -9`` (deterministic: mtime 0, no file name; streamed in 1 MiB pieces); None when a file is
    missing or not a regular file, or together they exceed :data:`GZIP_MAX_BYTES`."""
    files = _open_for_gzip(paths)
    return None if files is None else _gzip_size(files)


def _open_for_gzip(paths: list[Path]) -> list[BinaryIO] | None:
    """``paths`` (each once) opened for reading, or None (none left open) when one is missing, is not a regular
    file (opened non-blocking: a FIFO never blocks) or together they exceed :data:`GZIP_MAX_BYTES`."""
    files: list[BinaryIO] = []
    try:
        for p in dict.fromkeys(paths):
            fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
            files.append(os.fdopen(fd, "rb"))
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise OSError(f"{p}: not a regular file")
        if sum(os.fstat(f.fileno()).st_size for f in files) <= GZIP_MAX_BYTES:
            return files
    except OSError:
        pass
    for f in files:
        f.close()
    return None


def _gzip_size(files: list[BinaryIO], stop: threading.Event | None = None) -> int | None:
    """The sum of each open file's size after ``gzip -9`` (see :func:`gzip_bytes`), read from where it is to its
    end in 1 MiB pieces; closes the files. None on a read error, or when ``stop`` is set before the end."""
    total = 0
    try:
        for f in files:
            packer = zlib.compressobj(9, zlib.DEFLATED, 31)  # gzip container: 10-byte header (mtime 0), 8-byte trailer
            while chunk := f.read(1 << 20):  # zlib releases the GIL while it deflates a piece
                if stop is not None and stop.is_set():
                    return None
                total += len(packer.compress(chunk))
            total += len(packer.flush())
        return total
    except OSError:
        return None
    finally:
        for f in files:
            f.close()


class InputGzip:
    """The input's :func:`gzip_bytes` (the report's ``input.gzip_bytes``), computed on a background thread from
    the start of a run, so that it overlaps the reduction instead of adding its time to the report (0.44 s CPU
    of zlib on a 22 MB glb, 1.2-3 s wall on a loaded machine). Start it (``InputGzip(path)``) before the input
    is read, hand it to :func:`build_report`; use it as a context manager so that a run that fails stops and
    joins the thread.

    The files are opened when it starts (an in-place run that replaced the input later would not change what it
    reads); the figure is the one :func:`gzip_bytes` gives, byte for byte. With one core to use
    (:func:`kfusd.threads.workers`, ``KFUSD_THREADS=1``) no thread runs: :meth:`result` computes it then.
    Nothing is read for an input that is not glTF (the report gives no input gzip size then)."""

    def __init__(self, path: str | Path) -> None:
        """Start measuring the glTF file ``path`` and its external buffers (a thread, see the class doc)."""
        self.path = Path(path)
        gltf = _format_of(self.path) == "gltf" and self.path.is_file()  # a FIFO's JSON is not read
        self.files = _input_files(self.path) if gltf else []
        """The files measured (:func:`_input_files` of ``path``): the report uses the figure only for these."""
        self._open = _open_for_gzip(self.files) if self.files else None
        self._stop = threading.Event()
        self._value: int | None = None
        self._thread: threading.Thread | None = None
        if self._open is not None and workers() > 1:  # the kfusd command keeps one malloc arena (kfusd.threads)
            self._thread = threading.Thread(target=self._run, name="kfusd-input-gzip", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        files, self._open = self._open, None
        self._value = _gzip_size(files or [], self._stop)

    def result(self) -> int | None:
        """The figure (waits for the thread; computes it here when no thread ran); None as :func:`gzip_bytes`."""
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        elif self._open is not None:
            self._run()
        return self._value

    def close(self) -> None:
        """Stop the thread (it ends at its next 1 MiB piece) and wait for it; close any file left open."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        for f in self._open or []:
            f.close()
        self._open = None

    def __enter__(self) -> InputGzip:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def bvh_motion_bytes(path: Path) -> int:
    """Bytes of the MOTION section of a BVH file (from the ``MOTION`` line to the end)."""
    data = path.read_bytes()
    m = re.search(rb"(?m)^[ \t]*MOTION\b", data)
    return len(data) - m.start() if m else 0


def track_payload_bytes(track: Track) -> int:
    """Raw bytes of a track's values as stored (keys x components x component bytes; CUBICSPLINE x 3)."""
    per_key = track.components * _COMPONENT_BYTES.get(track.storage, 4)
    return track.keys * per_key * (3 if track.in_tangents is not None else 1)


def usd_sample_bytes(clips: list[Clip]) -> int:
    """Estimated raw payload of USD time samples: per key-sharing group (one attribute) its key times x
    (8-byte time code + the values of every member track at one time)."""
    total = 0
    for clip in clips:
        for tracks in clip.groups().values():
            total += 8 * tracks[0].keys + sum(track_payload_bytes(t) for t in tracks)
    return total


def usd_sample_bytes_by_kind(clips: list[Clip]) -> dict[str, int]:
    """:func:`usd_sample_bytes` by kind of data, keyed as glTF's ``by_kind``: ``times`` (8 bytes per time code of
    each attribute), then each attribute's values by the kind it animates (``rotation``: quatf[] 16 bytes or
    quath[] 8 per joint; ``translation``: float3[] 12; ``scale``: half3[] 6; ``weights``: float[] 4 or half[] 2
    per blend shape), as kfusd writes them (each attribute keeps its authored value type)."""
    out: dict[str, int] = {"times": 0}
    for clip in clips:
        for tracks in clip.groups().values():
            out["times"] += 8 * tracks[0].keys
            for t in tracks:
                out[t.kind.value] = out.get(t.kind.value, 0) + track_payload_bytes(t)
    return out


def _animation_bytes(fmt: str, files: list[Path], clips: list[Clip]) -> dict[str, Any] | None:
    """``{"bytes", "method", "estimate"}`` for a file of format ``fmt`` holding ``clips``; None if unknown."""
    main = files[0] if files else None
    try:
        if fmt == "gltf" and main is not None and main.is_file():
            doc = load_container(main).doc  # read once for both figures (a 20k-channel glb's JSON: ~1 s each)
            return {
                "bytes": gltf_animation_bytes(main, doc),
                "method": "glTF accessors of animation samplers, packed, each counted once",
                "estimate": False,
                "by_kind": gltf_animation_bytes_by_kind(main, doc),
            }
        if fmt == "bvh" and main is not None and main.is_file():
            return {"bytes": bvh_motion_bytes(main), "method": "BVH MOTION section", "estimate": False}
    except (InputError, OSError):
        return None
    if fmt == "usd":
        return {
            "bytes": usd_sample_bytes(clips),
            "method": "USD time samples: key times x (8-byte time code + elements x components x component bytes)",
            "estimate": True,
            "by_kind": usd_sample_bytes_by_kind(clips),
        }
    return None


def _format_of(path: Path) -> str | None:
    try:
        return format_of(path)
    except InputError:
        return None


# --------------------------------------------------------------------------------------------------- errors


def _stat(max_v: float, mean_v: float, joint: str | None, time: float | None, track: str | None = None) -> dict:
    out = {"max": _sig(max_v), "mean": _sig(mean_v), "joint": joint, "time_s": _time(time)}
    if track is not None:
        out["track"] = track
    return out


def _track_error_stats(track_errors: list[Any]) -> dict[str, dict[str, Any]]:
    """Per quantity (rotation_deg, translation_mm, scale, weights): the worst track's max (with its joint, track id
    and time) and the mean over all samples of all tracks of that kind, in the report's units."""
    by_kind: dict[Kind, list[Any]] = {}
    for te in track_errors:
        by_kind.setdefault(te.kind, []).append(te)
    out = {}
    for kind in (Kind.ROTATION, Kind.TRANSLATION, Kind.SCALE, Kind.WEIGHTS):
        tes = by_kind.get(kind)
        if not tes:
            continue
        f = _TO_REPORT_UNIT[kind]
        worst = max(tes, key=lambda te: te.max)
        mean = sum(te.mean for te in tes) / len(tes)
        out[QUANTITY[kind]] = _stat(worst.max * f, mean * f, worst.joint, worst.time_of_max, worst.track_id)
    return out


def _clip_error(err: Any, has_joints: bool) -> dict[str, Any]:
    """The animation-level error block: world-space position (mm) and the local track aggregates."""
    out: dict[str, Any] = {
        "samples": int(err.samples),
        "virtual_distance_mm": _sig(err.virtual_distance_m * 1e3),
        "position_mm": None,
        "joint_origin_max_mm": None,
    }
    if has_joints:
        out["position_mm"] = _stat(
            err.position_max_m * 1e3, err.position_mean_m * 1e3, err.position_max_joint, err.position_max_time
        )
        out["joint_origin_max_mm"] = _sig(err.joint_position_max_m * 1e3)
    out.update(_track_error_stats(err.tracks))
    return out


JOINTS_LISTED = 1000
"""Most joints an animation entry lists in ``joints_error``: those with the largest position error, in skeleton
order; ``joints_omitted`` counts the others (the animation's ``error`` covers every joint)."""


def _joint_rows(err: Any) -> tuple[list[dict[str, Any]], int]:
    """The :data:`JOINTS_LISTED` joints with the largest position error (skeleton order), and how many others."""
    joints = err.joints
    shown = range(len(joints))
    if len(joints) > JOINTS_LISTED:
        shown = sorted(sorted(shown, key=lambda i: (-joints[i].max_m, i))[:JOINTS_LISTED])
    rows = [
        {
            "joint": joints[i].joint,
            "max_mm": _sig(joints[i].max_m * 1e3),
            "mean_mm": _sig(joints[i].mean_m * 1e3),
            "time_s": _time(joints[i].time_of_max),
        }
        for i in shown
    ]
    return rows, len(joints) - len(rows)


TRACKS_LISTED = 1000
"""Most tracks one key-sharing group lists in the report (``groups[].tracks``): those with the largest error, in
the group's order, the others counted in ``groups[].tracks_omitted``. The group's and the animation's figures
(keys, errors, ``channels``) cover every track. A glb with 20,000 channels on one sampler wrote a 14 MB report."""


GROUPS_LISTED = 1000
"""Most key-sharing groups an animation lists (``groups``): those whose worst track has the largest error (in report
units, as :func:`_listed` ranks tracks; groups without a measured error last), in the clip's group order, the others
counted in ``groups_omitted``. glTF exporters give each channel its own sampler, so each channel is a group:
RecursiveSkeletons (840 channels) wrote a 1.06 MB report. The animation's figures cover every group."""


def _track_row(t: Track, r: Track | None, te: Any, names: list[str]) -> dict[str, Any]:
    """One track's entry: what it is, its keys before and after, its local error (report units) or None."""
    row: dict[str, Any] = {
        "id": t.id,
        "joint": names[t.joint] if t.joint >= 0 else None,
        "kind": t.kind.value,
        "interpolation": t.interpolation.value,
        "storage": t.storage.value,
        "keys_before": t.keys,
        "keys_after": r.keys if r is not None else 0,
        "error": None,
    }
    if te is not None:
        f = _TO_REPORT_UNIT[t.kind]
        row["error"] = {
            "unit": TRACK_UNIT[t.kind],
            "max": _sig(te.max * f),
            "mean": _sig(te.mean * f),
            "time_s": _time(te.time_of_max),
        }
    return row


def _listed(tracks: list[Track], per_track: dict[str, Any], limit: int) -> list[int]:
    """Indices (ascending) of the ``limit`` tracks of a group with the largest error in report units (tracks
    without a measured error last; ties: the earlier track)."""
    if len(tracks) <= limit:
        return list(range(len(tracks)))

    def rank(i: int) -> tuple[float, int]:
        te = per_track.get(tracks[i].id)
        return (-(te.max * _TO_REPORT_UNIT[tracks[i].kind]) if te is not None else math.inf, i)

    return sorted(sorted(range(len(tracks)), key=rank)[:limit])


def _group_rows(original: Clip, reduced: Clip, err: Any, limit: int | None = None) -> tuple[list[dict[str, Any]], int]:
    """Per key-sharing group: its keys and key times before and after, its worst track errors, and at most
    ``limit`` (default :data:`TRACKS_LISTED`) of its tracks, the worst; ``tracks_omitted`` counts the others.
    At most :data:`GROUPS_LISTED` groups, the worst; returns the rows and how many groups are not listed."""
    limit = TRACKS_LISTED if limit is None else limit
    per_track = {te.track_id: te for te in err.tracks}
    reduced_by_id = {t.id: t for t in reduced.tracks}
    names = original.skeleton.names
    groups = list(original.groups().items())
    if len(groups) > GROUPS_LISTED:

        def worst(tracks: list[Track]) -> float:
            found = [per_track[t.id].max * _TO_REPORT_UNIT[t.kind] for t in tracks if t.id in per_track]
            return -max(found) if found else math.inf

        ranked = sorted(range(len(groups)), key=lambda g: (worst(groups[g][1]), g))
        groups = [groups[g] for g in sorted(ranked[:GROUPS_LISTED])]
    omitted = len(original.groups()) - len(groups)
    rows = []
    for group, tracks in groups:
        after = [reduced_by_id.get(t.id) for t in tracks]
        shown = _listed(tracks, per_track, limit)
        kinds = {t.kind.value for t in tracks}
        rows.append(
            {
                "group": group,
                "kind": kinds.pop() if len(kinds) == 1 else "mixed",
                "tracks_count": len(tracks),
                "key_times_before": max(t.keys for t in tracks),
                "key_times_after": max((r.keys for r in after if r is not None), default=0),
                "keys_before": sum(t.keys for t in tracks),
                "keys_after": sum(r.keys for r in after if r is not None),
                "error": _track_error_stats([per_track[t.id] for t in tracks if t.id in per_track]),
                "tracks_omitted": len(tracks) - len(shown),
                "tracks": [_track_row(tracks[i], after[i], per_track.get(tracks[i].id), names) for i in shown],
            }
        )
    return rows, omitted


def _channel_rows(original: Clip, reduced: Clip) -> list[dict[str, Any]]:
    """Tracks and keys before and after by kind and interpolation, over every track of the clip (the groups list
    only the worst :data:`TRACKS_LISTED` tracks each)."""
    reduced_by_id = {t.id: t for t in reduced.tracks}
    out: dict[tuple[str, str], dict[str, Any]] = {}
    for t in original.tracks:
        key = (t.kind.value, t.interpolation.value)
        empty = {"kind": key[0], "interpolation": key[1], "tracks": 0, "keys_before": 0, "keys_after": 0}
        row = out.setdefault(key, empty)
        r = reduced_by_id.get(t.id)
        row["tracks"] += 1
        row["keys_before"] += t.keys
        row["keys_after"] += r.keys if r is not None else 0
    return list(out.values())


def _paper_entry(res: ClipResult) -> dict[str, Any] | None:
    """Tables 1-2 of the paper (rows with their graph order and ISD threshold, and the Average row)."""
    paper = res.paper
    if paper is None:
        return None
    table = paper.table.to_dict()
    rotations = [t for t in paper.tracks if t.kind == Kind.ROTATION]
    for row, t in zip(table["rows"], rotations, strict=True):
        row["order"] = t.order
        row["threshold"] = _sig(t.threshold)
    for row in table["rows"] + ([table["average"]] if table["average"] else []):
        row["ratio"] = _sig(row["ratio"])
        for k in ("F", "H", "P", "B", "Lap", "Del"):
            if isinstance(row.get(k), float):
                row[k] = _sig(row[k])
    return {"ratio_definition": "(F - Del) / F, the share of frames removed", **table}


def _within_tolerance(res: ClipResult, options: Any, err: Any = None) -> bool | None:
    """For the bounded method without a budget: whether the measured errors keep the options' bounds. ``err``:
    the ClipError as reported (its tracks as played, :func:`_track_errors`; default ``res.error``)."""
    if options.method != "bounded" or options.keep is not None:
        return None
    err = res.error if err is None else err
    slack = 1.0 + _TOLERANCE_SLACK
    ok = err.position_max_m <= options.max_error_m * slack and err.weights_max <= options.max_weight_error * slack
    vertex = getattr(res, "vertex", None)  # the mesh points are a hull, thinned past 64 per joint: check the vertices
    if vertex is not None:
        ok = ok and vertex.max_m <= options.max_error_m * slack
    if options.max_rotation_deg is not None:
        ok = ok and err.rotation_max_deg <= options.max_rotation_deg * slack
    return bool(ok)


TRACK_ERRORS = {
    "as stored": "each track's keys after the output's storage rounding (float32, USD's half scales), "
    "interpolated as the format plays them, against the input at every original sample time",
    "as played": "the glTF output's stored keys (quantized, meshopt-filtered) as three.js plays them "
    "(dequantized, not renormalized, its slerp), against the input at every original sample time",
    "before quantization": "the reduced keys before the glTF output's quantization (a conversion to glTF whose "
    "tracks do not match the input's one to one by joint name and kind); the quantization is in position_mm, "
    "joint_origin_max_mm and vertex_error, and added to the weights figures as the measured bound",
}
"""What the per-track local errors (deg, mm, scale, weight) of an animation entry measure (``track_errors``)."""


def _track_errors(res: ClipResult) -> tuple[list[Any], str]:
    """The per-track local errors of ``res`` as the output's client plays them, and which of
    :data:`TRACK_ERRORS` they are. With a glTF storage plan (``res.storage``) every track is measured again at
    the original's sample times from its stored keys as three.js plays them (:func:`played_keys`; a track the
    plan leaves as it is, after storage rounding): the reduction's figures exclude the quantization. A
    cross-format plan (on the converted clip's tracks) is measured in the converted terms
    (:func:`_converted_track_errors`), or keeps the reduction's figures where the tracks do not match."""
    err, plan = res.error, res.storage
    if err is None or plan is None or not plan.tracks:
        return ([] if err is None else err.tracks), "as stored"
    reduced = {t.id: t for t in res.reduced.tracks}
    times = res.original.sample_times()
    if len(times) != err.samples or not len(times):
        return err.tracks, "before quantization"
    if not set(plan.tracks) <= set(reduced):  # a conversion: the plan holds the converted clip's tracks
        converted = _converted_track_errors(res)
        return (err.tracks, "before quantization") if converted is None else (converted, "as played")
    measured = {t.id for t in res.original.tracks if t.id in reduced}
    before = _evaluated([t for t in res.original.tracks if t.id in measured], times)
    after = played_keys([reduced[i] for i in sorted(measured)], plan.tracks, times)
    meters = float(res.original.skeleton.error_meters_per_unit)
    found: dict[str, tuple[float, float, float]] = {}
    kinds = {t.id: (t.kind, t.components) for t in res.original.tracks if t.id in measured}
    for (kind, _), ids in _batches(sorted(measured), lambda i: kinds[i]).items():
        e = track_error(kind, np.stack([before[i] for i in ids], 1), np.stack([after[i] for i in ids], 1), meters)
        k, mean = np.argmax(e, axis=0), np.mean(e, axis=0)
        for b, i in enumerate(ids):
            found[i] = (float(e[k[b], b]), float(mean[b]), float(times[k[b]]))
    return _with_found(err.tracks, found), "as played"


def _converted_track_errors(res: ClipResult) -> list[Any] | None:
    """:func:`_track_errors` of a clip converted to glTF and stored with ``res.storage``: the input converted the
    same way (:func:`kfusd.convert.web.converted_gltf`: metres, Y-up, times from 0) against the converted
    reduction as three.js plays its stored keys, at the input's sample times as converted; tracks matched by
    joint name and kind. None when they do not match one to one."""
    plan, err = res.storage, res.error
    played_clip = plan.clip
    source = converted_gltf(res.original, Path("converted.glb")).animations.clips[0]

    def keyed(clip: Clip, tracks: list[Track]) -> dict[tuple[str, str], Track] | None:
        names = [n.rsplit("/", 1)[-1] for n in clip.skeleton.names]
        out = {(names[t.joint] if t.joint >= 0 else t.id, t.kind.value): t for t in tracks}
        return out if len(out) == len(tracks) else None

    mine = keyed(res.original, res.original.tracks)
    theirs, played = keyed(source, source.tracks), keyed(played_clip, played_clip.tracks)
    if mine is None or theirs is None or played is None or not set(played) <= set(theirs) <= set(mine):
        return None

    def start(tracks: list[Track]) -> float:
        return min((float(t.times[0]) for t in tracks), default=0.0)

    times = res.original.sample_times() - start(res.original.tracks)
    before = _evaluated([theirs[k] for k in played], times + start(source.tracks))
    after = played_keys(list(played.values()), plan.tracks, times + start(played_clip.tracks))
    found: dict[str, tuple[float, float, float]] = {}
    for k, t in played.items():
        e = track_error(t.kind, before[theirs[k].id], after[t.id], 1.0)  # converted: metres
        i = int(np.argmax(e))
        found[mine[k].id] = (float(e[i]), float(np.mean(e)), float(res.original.sample_times()[i]))
    return _with_found(err.tracks, found)


def _with_found(tracks: list[Any], found: dict[str, tuple[float, float, float]]) -> list[Any]:
    """The TrackErrors ``tracks`` with (max, mean, time of max) replaced where ``found`` has their track."""
    out = []
    for te in tracks:
        if te.track_id in found:
            worst, mean, at = found[te.track_id]
            te = dataclasses.replace(te, max=worst, mean=mean, time_of_max=at)
        out.append(te)
    return out


def _batches(items: list[Any], key: Any) -> dict[Any, list[Any]]:
    """``items`` by ``key(item)``, in their order."""
    out: dict[Any, list[Any]] = {}
    for t in items:
        out.setdefault(key(t), []).append(t)
    return out


def _evaluated(tracks: list[Track], times: np.ndarray) -> dict[str, np.ndarray]:
    """Each track's values (M, C) at ``times`` (:func:`kfusd.interpolate.evaluate`), tracks with the same key
    times, kind, interpolation and storage evaluated together."""
    out: dict[str, np.ndarray] = {}

    def key(t: Track) -> Any:
        alone = t.in_tangents is not None or t.out_tangents is not None
        return (t.kind, t.interpolation, t.storage, t.components, t.times.tobytes(), t.id if alone else None)

    for batch in _batches(tracks, key).values():
        if len(batch) == 1 or batch[0].in_tangents is not None:
            out.update((t.id, evaluate(t, times)) for t in batch)
            continue
        first = batch[0]
        values = np.stack([t.values for t in batch], axis=1)  # (N, B, C)
        played = evaluate_keys(first.kind, first.interpolation, first.times, values, times, storage=first.storage)
        out.update((t.id, played[:, b]) for b, t in enumerate(batch))
    return out


def played_keys(tracks: list[Track], plan: dict[str, Any], times: np.ndarray) -> dict[str, np.ndarray]:
    """Per track, the values (M, C) a client plays at ``times`` (seconds): for a track of ``plan`` (track id ->
    :class:`kfusd.io.gltf_quantize.Quantized`) its stored keys as three.js plays them
    (:func:`kfusd.io.three_playback.three_play`: dequantized, not renormalized, slerpFlat), else the track after
    storage rounding (:func:`kfusd.interpolate.evaluate`). Tracks with the same stored key times share one segment
    lookup (:func:`kfusd.io.three_playback.segments`); their lerps and steps play as one block of columns."""
    from kfusd.io.three_playback import play_segments, segments  # only for quantized outputs (start-up time)

    out = _evaluated([t for t in tracks if t.id not in plan], times)

    def key(t: Track) -> Any:  # the key times as stored (float32; meshopt-filtered times as decoded)
        q = plan[t.id]
        key_times = np.asarray(t.times if q.times is None else q.times, dtype=np.float32)
        return (t.kind, t.interpolation, t.components, key_times.tobytes())

    for batch in _batches([t for t in tracks if t.id in plan], key).values():
        first, q = batch[0], plan[batch[0].id]
        seg = segments(first.times if q.times is None else q.times, times)
        keys = [plan[t.id].played[:, 0] for t in batch]  # (N, C) each
        if first.kind == Kind.ROTATION and first.interpolation != Interpolation.STEP:  # slerps: row by row
            out.update((t.id, play_segments(t.kind, t.interpolation, k, seg)) for t, k in zip(batch, keys, strict=True))
            continue
        played = play_segments(first.kind, first.interpolation, np.concatenate(keys, axis=1), seg)  # column-wise
        c = keys[0].shape[1]
        out.update((t.id, played[:, b * c : (b + 1) * c]) for b, t in enumerate(batch))
    return out


def written_clip(res: ClipResult) -> Clip:
    """The reduced clip as the output writes it: tracks planned at rest (``WebPlan.at_rest``: three.js plays the
    node's own value, so their channels are not written) left out; their keys after count 0."""
    at_rest = getattr(getattr(res, "storage", None), "at_rest", None) or {}
    if not at_rest:
        return res.reduced
    return res.reduced.with_tracks([t for t in res.reduced.tracks if t.id not in at_rest])


def clip_entry(res: ClipResult, options: Any = None) -> dict[str, Any]:
    """The report entry of one animation."""
    clip = res.original
    tracks, measured = _track_errors(res)
    err = res.error if res.error is None else dataclasses.replace(res.error, tracks=tracks)
    times = clip.sample_times()
    has_joints = len(clip.skeleton) > 0
    joints, joints_omitted = _joint_rows(err) if has_joints else ([], 0)
    written = written_clip(res)
    groups, groups_omitted = _group_rows(clip, written, err)
    entry: dict[str, Any] = {
        "name": clip.name,
        "joints": len(clip.skeleton),
        "tracks": len(clip.tracks),
        "groups_count": len(clip.groups()),
        "meters_per_unit": clip.skeleton.meters_per_unit,
        "up_axis": clip.skeleton.up_axis,
        "frame_rate": clip.frame_rate,
        "duration_s": _time(float(times[-1] - times[0]) if len(times) else 0.0),
        "keys_before": clip.keys,
        "keys_after": written.keys,
        "keys_kept": res.reduced.keys,
        "kept_share": _share(written.keys, clip.keys),
        "seconds": round(res.seconds, 4),
        "within_tolerance": None if options is None else _within_tolerance(res, options, err),
        "error": _clip_error(err, has_joints),
        "track_errors": measured,
        "joints_error": joints,
        "joints_omitted": joints_omitted,
        "channels": _channel_rows(clip, written),
        "groups": groups,
        "groups_omitted": groups_omitted,
        "paper": _paper_entry(res),
        "bound": getattr(res, "bound", "joints"),
        "vertex_error": _vertex_entry(getattr(res, "vertex", None)),
        "storage": _storage_entry(res, {t["id"] for g in groups for t in g["tracks"]}),
    }
    return entry


def _storage_entry(res: ClipResult, listed: set[str] | None = None) -> dict[str, Any] | None:
    """How a glTF output stores the clip's keys (quantized, meshopt; kfusd.io.web_plan.WebPlan), None when
    stored as read. ``error`` and ``vertex_error`` include ``deviation_mm``. ``channels`` lists the tracks of
    ``listed`` (the tracks the groups list; None: all), ``by_storage`` counts every channel by its storage."""
    plan = getattr(res, "storage", None)
    if plan is None:
        return None
    kinds = {t.id: t.kind.value for t in res.reduced.tracks}
    stored = sorted(plan.storage().items())
    by_storage: dict[str, int] = {}
    for _, name in stored:
        by_storage[name] = by_storage.get(name, 0) + 1
    shown = stored
    if listed is not None and len(stored) > TRACKS_LISTED:
        shown = [(i, name) for i, name in stored if i in listed]
    return {
        "deviation_mm": _sig(plan.deviation_m * 1e3),
        "joint_deviation_mm": _sig(plan.joint_deviation_m * 1e3),
        "weights_deviation": _sig(plan.weights_deviation),
        "budget_mm": _sig(plan.budget_m * 1e3),
        "time_bits": plan.time_bits,
        "by_storage": dict(sorted(by_storage.items())),
        "channels_omitted": len(stored) - len(shown),
        "channels": [{"track": i, "kind": kinds.get(i), "storage": name} for i, name in shown],
    }


def _vertex_entry(vertex: Any) -> dict[str, Any] | None:
    """The worst mesh vertex (kfusd.mesh.VertexError) in the report's units, None without a mesh set."""
    if vertex is None:
        return None
    return {
        "max_mm": _sig(vertex.max_m * 1e3),
        "mesh": vertex.mesh,
        "vertex": vertex.vertex,
        "time_s": _time(vertex.time),
    }


def _bound_used(entries: list[dict[str, Any]]) -> str | None:
    """What the run's position bound covered: "mesh", "joints", "mesh and joints" (some clips each), None."""
    used = sorted({e["bound"] for e in entries}, key=("mesh", "joints").index)
    return " and ".join(used) if used else None


# --------------------------------------------------------------------------------------------------- warnings


def _warnings(
    result: CompressResult,
    entries: list[dict[str, Any]],
    in_bytes: int,
    out_bytes: int | None,
    output_format: str | None,
) -> list[dict[str, Any]]:
    """Reader and writer notes, single-key tracks, broken bounds, and a same-format output larger than its input
    (a conversion, e.g. BVH text to USD, is not compared)."""
    out: list[dict[str, Any]] = [{"code": "note", "message": n} for n in result.notes]
    for res, entry in zip(result.clips, entries, strict=True):
        name = res.original.name
        if not res.original.tracks:
            out.append({"code": "no_tracks", "animation": name, "message": f"{name}: no animated tracks"})
        single = [t.id for t in res.original.tracks if t.keys == 1]
        if single:
            out.append(
                {
                    "code": "single_key",
                    "animation": name,
                    "tracks": single[:TRACKS_LISTED],
                    "message": f"{name}: {len(single)} track(s) hold a single key (a constant; nothing to reduce)"
                    + f", e.g. {single[0]}",
                }
            )
        if entry["within_tolerance"] is False:
            e = entry["error"]
            pos = e["position_mm"]
            where = f" at {pos['joint']} t={pos['time_s']:.3f}s" if pos and pos["joint"] else ""
            vertex = entry.get("vertex_error") or {}
            bound_mm = res.options.max_error_m * 1e3 if getattr(res, "options", None) is not None else None
            over = (  # the figure past the bound named first (QA Q7: the vertex, with the position within)
                f"worst vertex {vertex['max_mm']} mm at {vertex['mesh']} #{vertex['vertex']} "
                f"t={vertex['time_s']:.3f}s, over {_sig(bound_mm)} mm; "
                if bound_mm is not None
                and vertex.get("max_mm") is not None
                and vertex["max_mm"] > bound_mm * (1.0 + _TOLERANCE_SLACK)
                else ""
            )
            out.append(
                {
                    "code": "over_tolerance",
                    "animation": name,
                    "message": f"{name}: measured error exceeds the options' bounds ({over}position "
                    f"{(pos or {}).get('max')} mm{where}, weights {e.get('weights', {}).get('max', 0)}"
                    + (f", rotation {e['rotation_deg']['max']} deg" if "rotation_deg" in e else "")
                    + ")",
                }
            )
    same_format = output_format == result.input_format
    if out_bytes is not None and result.written and same_format and out_bytes > in_bytes:
        out.append(
            {
                "code": "output_larger",
                "message": f"the output files ({out_bytes} bytes) are larger than the input ({in_bytes} bytes)",
            }
        )
    return out


# --------------------------------------------------------------------------------------------------- report


def build_report(
    result: CompressResult, config: Path | str | None = None, *, input_gzip: InputGzip | None = None
) -> dict[str, Any]:
    """The report as a JSON-ready dict (see ``schemas/report.schema.json``). ``config``: the config file whose
    settings applied, if any. ``input_gzip``: the input's gzip size started with the run (:class:`InputGzip`),
    used when it measured the files the report lists; else it is computed here. Its file sizes are those on disk
    now: after writing the output, call :func:`refresh_files` (cheap) instead of building it again."""
    entries = [clip_entry(c, c.options or result.options) for c in result.clips]
    options = result.options.to_dict()
    options["bounds"] = [c.options.bound_entry(c.original.name) for c in result.clips if c.options is not None]
    if result.input_format == "bvh":
        options["bvh_units"] = result.options.bvh_units
    before = sum(c.original.keys for c in result.clips)
    after = sum(written_clip(c).keys for c in result.clips)
    tolerance = [e["within_tolerance"] for e in entries if e["within_tolerance"] is not None]
    worst = max(
        (e for e in entries if e["error"]["position_mm"] is not None),
        key=lambda e: e["error"]["position_mm"]["max"] or 0.0,
        default=None,
    )
    vertices = [e for e in entries if e["vertex_error"] is not None]
    worst_vertex = max(vertices, key=lambda e: e["vertex_error"]["max_mm"] or 0.0, default=None)
    report = {
        "report_version": REPORT_VERSION,
        "tool": {"name": "kfusd", "version": __version__},
        "options": options,
        "config": None if config is None else str(config),
        "input": _input_block(result, input_gzip),
        "output": None,
        "wall_seconds": round(result.seconds, 4),
        "keys_before": before,
        "keys_after": after,
        "summary": {
            "animations": len(entries),
            "kept_share": _share(after, before),
            "max_position_error_mm": None if worst is None else worst["error"]["position_mm"]["max"],
            "max_position_error_at": None
            if worst is None
            else {
                "animation": worst["name"],
                "joint": worst["error"]["position_mm"]["joint"],
                "time_s": worst["error"]["position_mm"]["time_s"],
            },
            "within_tolerance": all(tolerance) if tolerance else None,
            "bound": _bound_used(entries),
            "max_vertex_error_mm": None if worst_vertex is None else worst_vertex["vertex_error"]["max_mm"],
            "max_vertex_error_at": None
            if worst_vertex is None
            else {
                "animation": worst_vertex["name"],
                **{k: worst_vertex["vertex_error"][k] for k in ("mesh", "vertex", "time_s")},
            },
        },
        "animations": entries,
        "warnings": [],
    }
    return refresh_files(report, result)


def _input_block(result: CompressResult, input_gzip: InputGzip | None = None) -> dict[str, Any]:
    """The report's ``input``: the files read (a .gltf's buffers) with their sizes, animation bytes and gzip size
    (from ``input_gzip`` where it measured these files)."""
    in_paths = _input_files(result.input)
    in_files = _file_rows(in_paths)
    gz = None
    if result.input_format == "gltf" and input_gzip is not None and input_gzip.files == in_paths:
        gz = input_gzip.result()
    elif result.input_format == "gltf":
        gz = gzip_bytes(in_paths)
    return {
        "path": str(result.input),
        "format": result.input_format,
        "bytes": _total(in_files),
        "files": in_files,
        "animation_bytes": _animation_bytes(result.input_format, in_paths, [c.original for c in result.clips]),
        "gzip_bytes": gz,
    }


def refresh_files(report: dict[str, Any], result: CompressResult) -> dict[str, Any]:
    """Set the report's ``output`` and ``warnings`` from the files on disk and ``result.written`` (after the
    output was written), and add the input layers the USD writer made copies of; returns ``report``.

    The input's own files are measured once, by :func:`build_report` before anything is written, so an
    in-place run reports the input's bytes, not the output's that replaced them."""
    if report.get("input") is None:
        report["input"] = _input_block(result)
    if result.input_format == "usd":
        known = {row["path"] for row in report["input"]["files"]}
        extra = [p for p in _usd_layer_sources(result.notes) if str(p) not in known]
        report["input"]["files"] += _file_rows(extra)
        report["input"]["bytes"] = _total(report["input"]["files"])
    in_bytes = report["input"]["bytes"]
    output = None
    out_bytes = None
    if result.output is not None:
        out_format = _format_of(result.output)
        out_paths: list[Path] = []
        for p in result.written:
            out_paths += _input_files(p)
        out_files = _file_rows(out_paths)
        out_bytes = _total(out_files) if result.written else None
        output = {
            "path": str(result.output),
            "format": out_format,
            "written": bool(result.written),
            "bytes": out_bytes,
            "files": out_files,
            "animation_bytes": _animation_bytes(out_format or "", out_paths, [c.reduced for c in result.clips])
            if result.written
            else None,
            "gzip_bytes": gzip_bytes(out_paths) if result.written and out_format == "gltf" else None,
        }
    report["output"] = output
    report["wall_seconds"] = round(result.seconds, 4)
    report["warnings"] = _warnings(
        result, report["animations"], in_bytes, out_bytes, None if output is None else output["format"]
    )
    return report


def max_position_error_m(report: dict[str, Any]) -> float | None:
    """The largest world-space position error over all animations of a report, metres (None: none measured)."""
    mm = report.get("summary", {}).get("max_position_error_mm")
    return None if mm is None else _sig(mm / 1e3)


def finite(value: Any) -> Any:
    """``value`` (nested dicts, lists, tuples) with every non-finite float (inf, NaN) replaced by None, and numpy
    scalars made Python numbers: JSON has no inf (a config's ``max_weight_error = inf`` must not make a report
    that other tools cannot read)."""
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, (str, int)):
        return value
    if isinstance(value, float) or hasattr(value, "dtype"):
        x = value.item() if hasattr(value, "item") else value
        return x if not isinstance(x, float) or math.isfinite(x) else None
    return value


def dumps(report: dict[str, Any]) -> str:
    """Stable JSON text (keys in the order built: the report reads top-down); non-finite numbers become null."""
    return json.dumps(finite(report), indent=2, allow_nan=False) + "\n"


def write_report(report: dict[str, Any], path: Path) -> None:
    """Write ``report`` to ``path`` atomically."""
    write_bytes_atomic(Path(path), dumps(report).encode("utf-8"))


# --------------------------------------------------------------------------------------------------- human text


def _mm(v: float | None) -> str:
    if v is None:
        return "-"
    return f"{v:.3g} mm" if v < 1000 else f"{v / 1e3:.3g} m"


def _size(n: int | None) -> str:
    if n is None:
        return "-"
    if n < 10_000:
        return f"{n} B"
    if n < 10_000_000:
        return f"{n / 1e3:.1f} kB"
    return f"{n / 1e6:.1f} MB"


def _short_names(message: str, names: list[str]) -> str:
    """``message`` with every name of ``names`` longer than :data:`NAME_CHARS` shortened (:func:`short_name`)."""
    for name in sorted({n for n in names if len(n) > NAME_CHARS}, key=len, reverse=True):
        message = message.replace(name, short_name(name))
    return message


def summary_lines(result: CompressResult, report: dict[str, Any] | None = None, max_warnings: int = 3) -> list[str]:
    """A short human summary (the CLI prints it on stderr): one line per file, one per animation (keys before and
    after, the largest position error with its joint and time), and at most ``max_warnings`` warnings."""
    report = report if report is not None else build_report(result)
    before, after = report["keys_before"], report["keys_after"]
    share = f"{100.0 * after / before:.1f}%" if before else "-"
    if result.output is None:
        dest = "(no animation file written)"
    else:
        dest = f"{result.output}" if result.written else f"{result.output} (dry run: not written)"
    size = _size(report["input"]["bytes"])
    if report["output"] is not None and report["output"]["bytes"] is not None:
        size += f" -> {_size(report['output']['bytes'])}"
    lines = [f"{result.input} -> {dest}: keys {before} -> {after} ({share} kept), {size}, {result.seconds:.2f} s"]
    web = _web_line(report)
    if web:
        lines.append(f"  {web}")
    if report["animations"]:
        lines.append(f"  {bound_line(report['options'])}{_covers(report['summary'].get('bound'), report['options'])}")
    for a in report["animations"]:
        line = f"  {short_name(a['name'])}: {a['keys_before']} -> {a['keys_after']} keys, "
        lines.append(line + f"{_error_text(a)}{_vertex_text(a)}")
    warnings = list(report["warnings"])
    names = [a["name"] for a in report["animations"]]
    if not report["animations"] and not any("nothing to reduce" in w["message"] for w in warnings):
        warnings.insert(0, {"code": "note", "message": "no animation in the file: nothing to reduce"})
    for w in warnings[:max_warnings]:
        lines.append(f"  warning: {_short_names(w['message'], names)}")
    if len(warnings) > max_warnings:
        lines.append(f"  ({len(warnings) - max_warnings} more warning(s) in the report)")
    return lines


def _web_line(report: dict[str, Any]) -> str | None:
    """Animation bytes by kind before and after and the gzip sizes, for glTF outputs written; else None."""
    out, inp = report.get("output"), report.get("input") or {}
    if not out or out.get("format") != "gltf" or not out.get("animation_bytes"):
        return None
    after = out["animation_bytes"]
    before = inp.get("animation_bytes") or {}
    kinds_after = after.get("by_kind") or {}
    kinds_before = before.get("by_kind") or {}
    parts = [
        f"{k} {_size(kinds_before[k]) + ' -> ' if k in kinds_before else ''}{_size(v)}"
        for k, v in kinds_after.items()
        if v or kinds_before.get(k)
    ]
    text = f"animation {_size(before.get('bytes'))} -> {_size(after['bytes'])}"
    if parts:
        text += f" ({', '.join(parts)})"
    if out.get("gzip_bytes") is not None:
        text += f"; gzip -9 {_size(inp.get('gzip_bytes'))} -> {_size(out['gzip_bytes'])}"
    stored: dict[str, int] = {}
    for a in report["animations"]:
        storage = a.get("storage") or {}
        counts = storage.get("by_storage") or {}
        if not counts:  # a report written before by_storage: its channels are all of them
            for c in storage.get("channels", []):
                counts[c["storage"]] = counts.get(c["storage"], 0) + 1
        for name, n in counts.items():
            family = re.sub(r"(\+[a-z]+)\d+$", r"\1", name)  # int16n+quaternion12 -> int16n+quaternion
            stored[family] = stored.get(family, 0) + n
    if stored:
        text += f"; stored as {', '.join(f'{k} x{n}' for k, n in sorted(stored.items()))}"
    return text


def _source_text(source: str | None) -> str:
    if source in (None, "default"):
        return "default"
    return "--max-error" if source == "option" else f"from {source}"


def bound_line(opts: dict[str, Any]) -> str:
    """What bounded the run and where the bound came from (option, config file, default), with the skeleton's
    size and the bound in metres after relative lengths were resolved, e.g. ``bound 0.876 mm (default: 1 mm or
    0.05% of the skeleton's size, whichever is smaller; skeleton 1.75 m)``."""
    if opts.get("method") == "paper":
        return "no bound: --method paper does not limit the error (measured and reported below)"
    if opts.get("keep") is not None:
        return f"no bound: budget mode keeps {100 * opts['keep']:g}% of keys per group and minimizes the error"
    spec = opts.get("max_error") or _mm((opts.get("max_error_m") or 0.0) * 1e3)
    bounds = opts.get("bounds") or []
    used = sorted({b["max_error_m"] for b in bounds})
    sizes = sorted({b["size_m"] for b in bounds if b.get("size_m")})

    def span(values: list[float]) -> str:
        return " to ".join(dict.fromkeys(_mm(v * 1e3) for v in (values[0], values[-1])))

    source = _source_text(opts.get("max_error_source"))
    text = f"bound {span(used)} ({source}: {spec}" if used else f"bound {spec} ({source}"
    if sizes:
        text += f"; skeleton {span(sizes)}"
    text += f"); weights within {opts['max_weight_error']:g}" if opts.get("max_weight_error") is not None else ")"
    return text


def _covers(bound: str | None, opts: dict[str, Any]) -> str:
    """``, on mesh vertices`` and the like: what the bound covered (the summary's ``bound``)."""
    if bound is None or opts.get("method") == "paper" or opts.get("keep") is not None:
        return ""
    return {
        "mesh": ", on the mesh vertices",
        "joints": ", on joints and virtual points",
        "mesh and joints": ", on the mesh vertices (joints and virtual points where no mesh applies)",
    }.get(bound, "")


def _vertex_text(a: dict[str, Any]) -> str:
    """``; worst vertex 0.98 mm at Cesium_Man/0 #1234 t=0.500s`` (kfusd.mesh.vertex_error), or nothing."""
    v = a.get("vertex_error")
    if not v:
        return ""
    where = f" at {short_name(v['mesh'])} #{v['vertex']} t={v['time_s']:.3f}s" if v.get("mesh") is not None else ""
    return f"; worst vertex {_mm(v['max_mm'])}{where}"


def _channels(a: dict[str, Any]) -> list[dict[str, Any]]:
    """An animation entry's ``channels`` (every track by kind and interpolation); for a report written before
    kfusd listed them, made from the tracks its groups list (then all of them)."""
    if a.get("channels") is not None:
        return a["channels"]
    return [{**t, "tracks": 1} for g in a.get("groups", []) for t in g["tracks"]]


def _error_text(a: dict[str, Any]) -> str:
    """An animation's largest errors: world position for joints, weight error for morph targets (both when it
    has both), with where they occur."""
    kinds = {c["kind"] for c in _channels(a)}
    e = a["error"]
    parts = []
    pos = e.get("position_mm")
    if pos is not None and (kinds - {"weights"} or "weights" not in e):
        text = f"max position error {_mm(pos['max'])}"
        if pos["joint"] is not None and pos["time_s"] is not None:
            text += f" at {short_name(pos['joint'])} t={pos['time_s']:.3f}s"
        parts.append(text)
    if "weights" in e:
        w = e["weights"]
        where = f" at {short_name(w['track'])}" if w.get("track") else ""
        where += f" t={w['time_s']:.3f}s" if w.get("time_s") is not None else ""
        parts.append(f"max weight error {w['max']:.3g}{where}")
    return ", ".join(parts) if parts else "no error measured"


def _table(head: list[str], rows: list[list[str]], align: str | None = None) -> list[str]:
    """Plain-text columns; ``align`` has one letter per column, "l" (left) or "r" (right; default for all
    columns but the first)."""
    align = align or "l" + "r" * (len(head) - 1)
    widths = [max(len(r[i]) for r in [head] + rows) for i in range(len(head))]

    def line(r: list[str]) -> str:
        cells = [c.ljust(w) if a == "l" else c.rjust(w) for c, w, a in zip(r, widths, align, strict=True)]
        return "  ".join(cells).rstrip()

    body = [line(r) for r in rows]
    return [line(head), "-" * max(len(b) for b in [line(head)] + body)] + body


def _num(v: float | None, fmt: str = ".3g") -> str:
    return "-" if v is None else format(v, fmt)


def _where(stat: dict[str, Any]) -> str:
    parts = []
    if stat.get("joint"):
        parts.append(short_name(stat["joint"]))
    elif stat.get("track"):
        parts.append(short_name(stat["track"]))
    if stat.get("time_s") is not None:
        parts.append(f"t={stat['time_s']:.3f}s")
    return " ".join(parts)


_QUANTITY_LABEL = {
    "rotation_deg": ("rotation", "deg"),
    "translation_mm": ("translation", "mm"),
    "scale": ("scale", ""),
    "weights": ("weights", ""),
}


def _paper_table_text(paper: dict[str, Any], title: str) -> str:
    from kfusd.paper import PaperTable, PartRow

    def row(d: dict[str, Any]) -> PartRow:
        axes = tuple(float(d[k]) for k in ("H", "P", "B") if d.get(k) is not None)
        return PartRow(d["name"], float(d["F"]), axes, float(d["Lap"]), float(d["Del"]), bool(d.get("still")))

    rows = tuple(row(r) for r in paper["rows"])
    avg = row(paper["average"]) if paper.get("average") else None
    everything = row(paper["average_all"]) if paper.get("average_all") else None
    return PaperTable(rows, avg, everything).format(title)


def _animation_text(a: dict[str, Any], worst_joints: int) -> list[str]:
    rate = f" at {a['frame_rate']:g} fps" if a.get("frame_rate") else ""
    share = f" ({100 * a['kept_share']:.1f}% kept)" if a.get("kept_share") is not None else ""
    lines = [
        f"animation {short_name(a['name'])}: {a['joints']} joints, {a['tracks']} tracks in {a['groups_count']} "
        f"key-sharing groups, {a['duration_s']:.3f} s{rate}",
        f"  keys {a['keys_before']} -> {a['keys_after']}{share}, {a['seconds']:.2f} s"
        + (
            ""
            if a.get("within_tolerance") is None
            else f", within tolerance: {'yes' if a['within_tolerance'] else 'NO'}"
        ),
        "",
    ]
    e = a["error"]
    rows = []
    if e.get("position_mm") is not None:
        p = e["position_mm"]
        rows.append(["world position (joints + points)", "mm", _num(p["max"]), _num(p["mean"]), _where(p)])
        rows.append(["world position (joint origins)", "mm", _num(e["joint_origin_max_mm"]), "", ""])
    if a.get("vertex_error") is not None:
        v = a["vertex_error"]
        where = f"{short_name(v['mesh'])} #{v['vertex']} t={v['time_s']:.3f}s" if v.get("mesh") is not None else ""
        rows.append(["world position (mesh vertices)", "mm", _num(v["max_mm"]), "", where])
    for q, (label, unit) in _QUANTITY_LABEL.items():
        if q in e:
            s = e[q]
            rows.append([f"local {label}", unit, _num(s["max"]), _num(s["mean"]), _where(s)])
    if rows:
        lines += ["  " + s for s in _table(["error", "unit", "max", "mean", "where (max)"], rows, "llrrl")]
        lines.append(
            f"  (measured at {e['samples']} sample times; points {_num(e['virtual_distance_mm'], 'g')} mm from "
            "each joint)"
        )
        lines.append("")
    joints = sorted(a.get("joints_error") or [], key=lambda j: -(j["max_mm"] or 0.0))[:worst_joints]
    if joints:
        every = len(a["joints_error"]) + (a.get("joints_omitted") or 0)
        lines.append(f"  worst joints (world-space position error, {len(joints)} of {every}):")
        jrows = [
            [short_name(j["joint"]), _num(j["max_mm"]), _num(j["mean_mm"]), _num(j["time_s"], ".3f")] for j in joints
        ]
        lines += ["  " + s for s in _table(["joint", "max mm", "mean mm", "at s"], jrows)]
        lines.append("")
    by_kind: dict[str, list[int]] = {}
    for c in _channels(a):
        k = by_kind.setdefault(f"{c['kind']} {c['interpolation']}", [0, 0, 0])
        k[0] += c["tracks"]
        k[1] += c["keys_before"]
        k[2] += c["keys_after"]
    if by_kind:
        krows = [
            [k, str(n), str(b), str(af), f"{100 * af / b:.1f}%" if b else "-"] for k, (n, b, af) in by_kind.items()
        ]
        lines += ["  " + s for s in _table(["channels", "tracks", "keys before", "after", "kept"], krows)]
        lines.append("")
    if a.get("paper"):
        table = _paper_table_text(a["paper"], "  Tables 1-2 (Matsuda & Kondo): Ratio = (F - Del) / F, frames removed")
        lines += [("  " + s if not s.startswith("  ") else s) for s in table.splitlines()]
        lines.append("")
    return lines


def format_report(report: dict[str, Any], worst_joints: int = 5) -> str:
    """A saved report as plain-text tables for humans (``kfusd report``): the run, then per animation its keys,
    errors, the ``worst_joints`` joints with the largest position error, its channels, and the paper's table
    when present; then the warnings."""
    inp, out = report["input"], report["output"]
    opts = report["options"]
    lines = [f"kfusd {report['tool']['version']} report (version {report['report_version']})", ""]

    def sizes(side: dict[str, Any]) -> str:
        text = f"{side['bytes']} bytes" if side.get("bytes") is not None else "not written"
        ab = side.get("animation_bytes")
        if ab:
            text += f", animation data {'~' if ab['estimate'] else ''}{ab['bytes']} bytes ({ab['method']})"
        return text

    lines.append(f"input    {inp['path']} ({inp['format']}): {sizes(inp)}")
    if out is not None:
        lines.append(f"output   {out['path']} ({out['format']}): {sizes(out)}")
    else:
        lines.append("output   (none written)")
    shown = [f"method {opts['method']}"]
    if opts.get("keep") is not None:
        shown.append(f"keep {opts['keep']:g}")
    if opts["method"] == "paper":
        shown.append(f"threshold {opts.get('threshold')}")
    else:
        shown.append(f"max error {opts.get('max_error') or _mm(opts['max_error_m'] * 1e3)}")
        if opts.get("max_rotation_deg") is not None:
            shown.append(f"max rotation {opts['max_rotation_deg']:g} deg")
        shown.append(f"max weight error {opts['max_weight_error']:g}")
    shown.append(f"virtual points {_mm(opts['virtual_distance_m'] * 1e3)}")
    if "bvh_units" in opts:
        shown.append(f"BVH units {opts['bvh_units']}")
    lines.append(f"options  {', '.join(shown)}")
    lines.append(f"bound    {bound_line(opts)}{_covers(report['summary'].get('bound'), opts)}")
    lines.append(f"config   {report.get('config') or '(none)'}")
    before, after = report["keys_before"], report["keys_after"]
    share = f" ({100 * after / before:.1f}% kept)" if before else ""
    lines.append(
        f"result   keys {before} -> {after}{share} in {len(report['animations'])} animation(s), "
        f"{report['wall_seconds']:.2f} s"
    )
    lines.append("")
    for a in report["animations"]:
        lines += _animation_text(a, worst_joints)
    if report["warnings"]:
        lines.append("warnings:")
        names = [a["name"] for a in report["animations"]]
        lines += [f"  - [{w['code']}] {_short_names(w['message'], names)}" for w in report["warnings"]]
    return "\n".join(lines).rstrip("\n") + "\n"


MAX_REPORT_BYTES = 256 << 20
"""Largest JSON report ``kfusd report`` reads (256 MiB; a report of 200k channels is about 100 MB)."""


def format_report_file(path: Path) -> str:
    """:func:`format_report` of the JSON report at ``path``; InputError if it is not a readable kfusd report of a
    version this kfusd understands. Only regular files are read (a FIFO or ``/dev/zero`` is refused unopened),
    at most :data:`MAX_REPORT_BYTES`; JSON nested too deeply to parse is refused in one line."""
    from kfusd.config import read_regular_file

    path = Path(path)
    raw = read_regular_file(path, MAX_REPORT_BYTES, "report", InputError)
    try:
        data = json.loads(raw.decode("utf-8"))
    except RecursionError:
        raise InputError(path, "not a kfusd report: JSON nested too deeply") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise InputError(path, f"not a JSON file: {e}") from None
    if not isinstance(data, dict) or "report_version" not in data:
        raise InputError(path, "not a kfusd report (no report_version)")
    if data["report_version"] != REPORT_VERSION:
        raise InputError(path, f"report version {data['report_version']!r}; this kfusd reads version {REPORT_VERSION}")
    try:
        return format_report(data)
    except RecursionError:
        raise InputError(path, "malformed kfusd report: nested too deeply") from None
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
        raise InputError(path, f"malformed kfusd report ({type(e).__name__}: {e})") from None
