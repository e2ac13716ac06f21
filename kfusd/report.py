"""The sidecar JSON report of a compress run, and its short human summary.

The report's schema is ``schemas/report.schema.json``; ``REPORT_VERSION`` changes when a field changes
meaning or disappears (added fields keep the version).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from kfusd import __version__
from kfusd.compress import ClipResult, CompressResult
from kfusd.io.atomic import write_bytes_atomic
from kfusd.model import Clip
from kfusd.units import format_length

REPORT_VERSION = 1


def default_report_path(result: CompressResult) -> Path:
    """``<output stem>.report.json`` beside the output; for a run with no output, ``<input stem>.kf.report.json``."""
    if result.output is not None:
        return result.output.with_name(result.output.stem + ".report.json")
    return result.input.with_name(result.input.stem + ".kf.report.json")


def _bytes(paths: list[Path]) -> int:
    return sum(p.stat().st_size for p in paths if p.exists())


def _input_files(path: Path) -> list[Path]:
    """The input and the files it needs that kfusd also reads (a .gltf's .bin)."""
    files = [path]
    if path.suffix.lower() == ".gltf":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            for b in data.get("buffers", []):
                uri = b.get("uri")
                if uri and not uri.startswith("data:"):
                    files.append(path.parent / uri)
        except (OSError, ValueError):
            pass
    return files


def _group_rows(original: Clip, reduced: Clip, error: Any) -> list[dict[str, Any]]:
    per_track = {}
    if hasattr(error, "tracks"):
        per_track = {t.track_id: t for t in error.tracks}
    reduced_by_id = {t.id: t for t in reduced.tracks}
    rows = []
    for group, tracks in original.groups().items():
        track_rows = []
        for t in tracks:
            r = reduced_by_id.get(t.id, t)
            row: dict[str, Any] = {
                "id": t.id,
                "joint": original.skeleton.joints[t.joint].name if t.joint >= 0 else None,
                "kind": t.kind.value,
                "interpolation": t.interpolation.value,
                "keys_before": t.keys,
                "keys_after": r.keys,
            }
            te = per_track.get(t.id)
            if te is not None:
                row["error"] = te.to_dict()
            track_rows.append(row)
        rows.append(
            {
                "group": group,
                "tracks_count": len(tracks),
                "keys_before": tracks[0].keys if len({t.keys for t in tracks}) == 1 else None,
                "keys_after": reduced_by_id.get(tracks[0].id, tracks[0]).keys,
                "tracks": track_rows,
            }
        )
    return rows


def clip_entry(res: ClipResult) -> dict[str, Any]:
    entry: dict[str, Any] = {
        "name": res.original.name,
        "joints": len(res.original.skeleton),
        "tracks": len(res.original.tracks),
        "meters_per_unit": res.original.skeleton.meters_per_unit,
        "keys_before": res.original.keys,
        "keys_after": res.reduced.keys,
        "seconds": round(res.seconds, 4),
        "error": res.error.to_dict() if hasattr(res.error, "to_dict") else None,
        "groups": _group_rows(res.original, res.reduced, res.error),
    }
    if res.paper is not None and hasattr(res.paper, "to_dict"):
        entry["paper"] = res.paper.to_dict()
    return entry


def build_report(result: CompressResult) -> dict[str, Any]:
    """The report as a JSON-ready dict."""
    in_files = _input_files(result.input)
    return {
        "report_version": REPORT_VERSION,
        "tool": {"name": "kfusd", "version": __version__},
        "options": result.options.to_dict(),
        "input": {"path": str(result.input), "format": result.input_format, "bytes": _bytes(in_files)},
        "output": None
        if result.output is None
        else {
            "path": str(result.output),
            "written": [str(p) for p in result.written],
            "bytes": _bytes(result.written),
        },
        "wall_seconds": round(result.seconds, 4),
        "keys_before": sum(c.original.keys for c in result.clips),
        "keys_after": sum(c.reduced.keys for c in result.clips),
        "animations": [clip_entry(c) for c in result.clips],
        "warnings": list(result.notes),
    }


def dumps(report: dict[str, Any]) -> str:
    """Stable JSON text (sorted keys are not used: the order above reads top-down)."""
    return json.dumps(report, indent=2, allow_nan=False) + "\n"


def write_report(report: dict[str, Any], path: Path) -> None:
    write_bytes_atomic(path, dumps(report).encode("utf-8"))


def summary_lines(result: CompressResult) -> list[str]:
    """A short human summary (the CLI prints it on stderr)."""
    lines = []
    before = sum(c.original.keys for c in result.clips)
    after = sum(c.reduced.keys for c in result.clips)
    share = f"{100.0 * after / before:.1f}%" if before else "-"
    dest = result.output if result.output is not None else "(no animation file written)"
    lines.append(f"{result.input} -> {dest}: keys {before} -> {after} ({share} kept), {result.seconds:.2f} s")
    for c in result.clips:
        err = c.error
        pos = getattr(err, "position_max_m", None)
        where = ""
        if pos is not None and getattr(err, "position_max_joint", None):
            where = f" at {err.position_max_joint} t={err.position_max_time:.3f}s"
        pos_text = format_length(pos) if pos is not None else "n/a"
        lines.append(
            f"  {c.original.name}: {c.original.keys} -> {c.reduced.keys} keys, max position error {pos_text}{where}"
        )
    for n in result.notes:
        lines.append(f"  note: {n}")
    return lines
