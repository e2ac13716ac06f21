"""``kfusd inspect``: what animation a file holds, without changing anything.

:func:`describe` returns the facts as a JSON-ready dict; :func:`inspect_file` prints them for humans. Both only
read: the file (and the files it uses) are opened read-only and nothing is written.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from kfusd.errors import printable, short_name
from kfusd.io import open_document
from kfusd.model import Clip, Skeleton
from kfusd.report import _animation_bytes, _input_files

_JOINTS_SHOWN = 8
"""Joint names listed per skeleton before "... N more"."""


def _key_rate(clip: Clip) -> float | None:
    """Keys per second from the median spacing of the densest track's keys (None with fewer than 2 keys)."""
    dense = max(clip.tracks, key=lambda t: t.keys, default=None)
    if dense is None or dense.keys < 2:
        return None
    step = float(np.median(np.diff(dense.times)))
    return 1.0 / step if step > 0 else None


def _skeleton_dict(skel: Skeleton) -> dict[str, Any]:
    roots = [j.name for j in skel.joints if j.parent < 0]
    return {
        "joints": len(skel),
        "roots": roots,
        "names": skel.names,
        "meters_per_unit": skel.meters_per_unit,
        "up_axis": skel.up_axis,
    }


def _clip_dict(clip: Clip, skeleton_index: int) -> dict[str, Any]:
    times = clip.sample_times()
    names = clip.skeleton.names
    channels: dict[tuple[str, str, str], dict[str, Any]] = {}
    for t in clip.tracks:
        c = channels.setdefault(
            (t.kind.value, t.interpolation.value, t.storage.value),
            {
                "kind": t.kind.value,
                "interpolation": t.interpolation.value,
                "storage": t.storage.value,
                "tracks": 0,
                "keys": 0,
                "min_keys": t.keys,
                "max_keys": t.keys,
            },
        )
        c["tracks"] += 1
        c["keys"] += t.keys
        c["min_keys"] = min(c["min_keys"], t.keys)
        c["max_keys"] = max(c["max_keys"], t.keys)
    animated = sorted({t.joint for t in clip.tracks if t.joint >= 0})
    return {
        "name": clip.name,
        "skeleton": skeleton_index,
        "animated_joints": len(animated),
        "tracks": len(clip.tracks),
        "groups": len(clip.groups()),
        "keys": clip.keys,
        "samples": len(times),
        "start_s": float(times[0]) if len(times) else 0.0,
        "duration_s": float(times[-1] - times[0]) if len(times) else 0.0,
        "frame_rate": clip.frame_rate,
        "key_rate": _key_rate(clip),
        "channels": sorted(channels.values(), key=lambda c: (c["kind"], c["interpolation"], c["storage"])),
        "track_list": [
            {
                "id": t.id,
                "joint": names[t.joint] if t.joint >= 0 else None,
                "kind": t.kind.value,
                "interpolation": t.interpolation.value,
                "storage": t.storage.value,
                "group": t.group,
                "components": t.components,
                "keys": t.keys,
                "start_s": float(t.times[0]),
                "end_s": float(t.times[-1]),
            }
            for t in clip.tracks
        ],
    }


def describe(path: str | Path) -> dict[str, Any]:
    """The animation content of ``path`` (USD, glTF or BVH) as a dict: files and bytes, animation bytes,
    skeletons (deduplicated by joint names and parents), animations with their channels and tracks, notes.
    Raises InputError on unreadable input; never writes."""
    path = Path(path)
    doc = open_document(path, plan_reduction=False)  # inspect reduces nothing: no reduction-memory refusal
    anims = doc.animations
    files = [p for p in _input_files(path) if p.is_file()]
    skeletons: list[Skeleton] = []
    keys: list[tuple] = []
    clips = []
    for clip in anims.clips:
        sig = (tuple(clip.skeleton.names), tuple(clip.skeleton.parents.tolist()), clip.skeleton.meters_per_unit)
        if sig not in keys:
            keys.append(sig)
            skeletons.append(clip.skeleton)
        clips.append(_clip_dict(clip, keys.index(sig)))
    return {
        "path": str(path),
        "format": anims.format,
        "bytes": sum(p.stat().st_size for p in files),
        "files": [{"path": str(p), "bytes": p.stat().st_size} for p in files],
        "animation_bytes": _animation_bytes(anims.format, files, list(anims.clips)),
        "skeletons": [_skeleton_dict(s) for s in skeletons],
        "animations": clips,
        "notes": list(anims.notes),
    }


def _rate_text(a: dict[str, Any]) -> str:
    if a["frame_rate"]:
        return f"{a['frame_rate']:g} fps"
    if a["key_rate"]:
        return f"~{a['key_rate']:.3g} keys/s (no frame rate stated)"
    return "no frame rate"


def _joint_names(names: list[str]) -> str:
    """The first names, USD joint paths shortened to their last element ("Hips/Torso" -> "Torso"), each at most
    :data:`kfusd.errors.NAME_CHARS` characters (:func:`kfusd.errors.short_name`)."""
    shown = ", ".join(printable(short_name(n.rsplit("/", 1)[-1])) for n in names[:_JOINTS_SHOWN])
    return shown + (f", ... {len(names) - _JOINTS_SHOWN} more" if len(names) > _JOINTS_SHOWN else "")


def format_description(info: dict[str, Any], tracks: bool = False) -> str:
    """:func:`describe`'s dict as text; ``tracks`` also lists every track (id, joint, kind, keys, times)."""
    size = f"{info['bytes']} bytes"
    if len(info["files"]) > 1:
        size += " (" + " + ".join(f"{printable(Path(f['path']).name)} {f['bytes']}" for f in info["files"]) + ")"
    ab = info["animation_bytes"]
    if ab:
        size += f", animation data {'~' if ab['estimate'] else ''}{ab['bytes']} bytes ({ab['method']})"
    lines = [f"{printable(info['path'])}: {info['format']}, {size}"]
    lines.append(f"  {len(info['skeletons'])} skeleton(s), {len(info['animations'])} animation(s)")
    for i, s in enumerate(info["skeletons"]):
        lines.append(
            f"  skeleton {i}: {s['joints']} joints, root(s) {_joint_names(s['roots']) or '-'}; "
            f"{s['meters_per_unit']:g} m/unit, {s['up_axis']}-up"
        )
        if s["names"]:
            lines.append(f"    joints: {_joint_names(s['names'])}")
    for a in info["animations"]:
        lines.append(
            f"  animation {short_name(a['name'])!r} (skeleton {a['skeleton']}): {a['tracks']} tracks on "
            f"{a['animated_joints']} joints, {a['groups']} key-sharing groups, {a['keys']} keys, "
            f"{a['duration_s']:.3f} s from {a['start_s']:.3f} s, {_rate_text(a)}"
        )
        rows = [
            [
                c["kind"],
                c["interpolation"],
                c["storage"],
                str(c["tracks"]),
                str(c["keys"]),
                str(c["min_keys"]) if c["min_keys"] == c["max_keys"] else f"{c['min_keys']}-{c['max_keys']}",
            ]
            for c in a["channels"]
        ]
        if rows:
            head = ["channel", "interpolation", "storage", "tracks", "keys", "keys/track"]
            widths = [max(len(r[i]) for r in [head] + rows) for i in range(len(head))]
            for r in [head] + rows:
                cells = [c.ljust(w) if i < 3 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True))]
                lines.append("    " + "  ".join(cells))
        if tracks:
            for t in a["track_list"]:
                lines.append(
                    f"      {short_name(t['id'])}: {short_name(t['joint'] or '-')} {t['kind']} {t['interpolation']} "
                    f"{t['storage']} x{t['components']}, {t['keys']} keys, {t['start_s']:.3f}..{t['end_s']:.3f} s, "
                    f"group {short_name(t['group'])}"
                )
    counts = Counter(info["notes"])
    for n, k in counts.items():
        lines.append(f"  note: {printable(n)}" + (f" (x{k})" if k > 1 else ""))
    return "\n".join(printable(line) for line in lines) + "\n"  # one line each, whatever the file's names hold


def inspect_file(path: str | Path, tracks: bool = False) -> str:
    """A human-readable description of the animation content of ``path`` (see :func:`describe`)."""
    return format_description(describe(path), tracks=tracks)
