"""``kfusd check``: a pre-publish policy gate. Writes nothing.

Two rules, each failing with one line that says why:

- **Could shed more.** Reducing the asset at the tolerance would remove more than ``max_savings`` of its keys
  (default 20%, :data:`DEFAULT_MAX_SAVINGS`): the asset was published unthinned.
- **Too far from its source** (with ``against=SOURCE``): the asset's world-space error against SOURCE, measured
  at every sample time of SOURCE with the asset's own interpolation, exceeds ``max_error_m``; or its clips or
  tracks do not match SOURCE's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kfusd.compress import CompressOptions, reduce_clip
from kfusd.io import open_document
from kfusd.units import format_length

DEFAULT_MAX_SAVINGS = 0.20
"""Share of keys a published asset may still shed. Reduction is not idempotent: thinning kfusd's own output again
at the same tolerance sheds a few more keys (0-12% on the corpus and samples at 1 mm, most under 5%), while the
unthinned corpus files that can shed anything shed 14-97% (all but one, a 21-key clip, over 20%)."""


@dataclass
class CheckOutcome:
    path: Path
    passed: bool
    reason: str
    figures: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"input": str(self.path), "passed": self.passed, "reason": self.reason, **self.figures}


def check_file(
    path: str | Path,
    options: CompressOptions | None = None,
    *,
    max_savings: float = DEFAULT_MAX_SAVINGS,
    against: str | Path | None = None,
) -> CheckOutcome:
    """Apply the policy to one file. Raises InputError if it (or SOURCE) cannot be read; a file that is not a
    version of SOURCE (other animations, tracks or skeleton) fails the check."""
    options = options or CompressOptions()
    path = Path(path)
    doc = open_document(path, bvh_units=options.bvh_units)
    clips = doc.animations.clips
    if against is not None:
        return _check_against(path, clips, Path(against), options)
    before = sum(c.keys for c in clips)
    if before == 0:
        return CheckOutcome(path, True, "no animation to check", {"keys": 0})
    after = sum(reduce_clip(c, options).reduced.keys for c in clips)
    sheddable = 1.0 - after / before
    figures = {"keys": before, "keys_at_tolerance": after, "sheddable": round(sheddable, 4)}
    tol = format_length(options.max_error_m)
    if sheddable > max_savings:
        reason = (
            f"could still shed {100 * sheddable:.1f}% of its {before} keys at {tol} "
            f"(policy allows {100 * max_savings:.0f}%): run kfusd compress"
        )
        return CheckOutcome(path, False, reason, figures)
    return CheckOutcome(path, True, f"{100 * sheddable:.1f}% of {before} keys sheddable at {tol}", figures)


def _check_against(path: Path, clips: list, source: Path, options: CompressOptions) -> CheckOutcome:
    from kfusd.metric import measure

    src_clips = {c.name: c for c in open_document(source, bvh_units=options.bvh_units).animations.clips}
    worst = 0.0
    where = ""
    for clip in clips:
        original = src_clips.get(clip.name)
        if original is None:
            return CheckOutcome(path, False, f"animation {clip.name!r} is not in {source}")
        missing = {t.id for t in original.tracks} - {t.id for t in clip.tracks}
        if missing:
            return CheckOutcome(path, False, f"animation {clip.name!r} lacks {len(missing)} tracks of {source}")
        try:
            err = measure(original, clip, virtual_distance_m=options.virtual_distance_m)
        except ValueError as e:  # another skeleton, other track ids: not a version of SOURCE
            problem = " ".join(str(e).split())
            return CheckOutcome(path, False, f"animation {clip.name!r} does not match {source}: {problem}")
        if err.position_max_m >= worst:
            worst = err.position_max_m
            where = f"{clip.name}: {err.position_max_joint} at t={err.position_max_time:.3f}s"
    absent = [name for name in src_clips if name not in {c.name for c in clips}]
    if absent:
        return CheckOutcome(path, False, f"lacks animation {absent[0]!r} of {source}")
    figures = {"max_error_m": worst, "against": str(source)}
    if worst > options.max_error_m:
        budget = format_length(options.max_error_m)
        reason = f"error against {source} is {format_length(worst)} ({where}), over the {budget} budget"
        return CheckOutcome(path, False, reason, figures)
    return CheckOutcome(path, True, f"error against {source} is {format_length(worst)}, within budget", figures)
