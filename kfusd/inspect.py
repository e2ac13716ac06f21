"""``kfusd inspect``: what animation a file holds, without changing anything."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from kfusd.io import open_document
from kfusd.model import Clip


def _clip_lines(clip: Clip) -> list[str]:
    times = clip.sample_times()
    duration = float(times[-1] - times[0]) if len(times) else 0.0
    rate = f"{clip.frame_rate:g} fps" if clip.frame_rate else "-"
    lines = [
        f"  animation {clip.name!r}: {len(clip.skeleton)} joints/nodes, {len(clip.tracks)} tracks, "
        f"{clip.keys} keys, {len(clip.groups())} key-sharing groups, {duration:.3f} s, {rate}, "
        f"{clip.skeleton.meters_per_unit:g} m/unit, {clip.skeleton.up_axis}-up"
    ]
    by_kind: Counter[tuple[str, str]] = Counter()
    keys_by_kind: Counter[tuple[str, str]] = Counter()
    for t in clip.tracks:
        k = (t.kind.value, t.interpolation.value)
        by_kind[k] += 1
        keys_by_kind[k] += t.keys
    for (kind, interp), n in sorted(by_kind.items()):
        lines.append(f"    {kind:<11} {interp:<11} {n:>5} tracks {keys_by_kind[(kind, interp)]:>9} keys")
    return lines


def inspect_file(path: Path) -> str:
    """A human-readable description of the animation content of ``path``."""
    doc = open_document(path)
    anims = doc.animations
    size = path.stat().st_size
    lines = [f"{path}: {anims.format}, {size} bytes, {len(anims.clips)} animation(s)"]
    for clip in anims.clips:
        lines.extend(_clip_lines(clip))
    for n in anims.notes:
        lines.append(f"  note: {n}")
    return "\n".join(lines) + "\n"
