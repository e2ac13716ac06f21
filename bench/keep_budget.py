"""``--keep F`` as a whole-file budget (issue 17.5) beside issue 5's per-group rule and the default method.

For each input clip (a glTF, USD or BVH file; the first clip), in-process: the keys kept (share of all keys),
the verified world error (joints and virtual points) and the wall seconds of

- ``whole-file``: today's budget mode, ``reduce_bounded(clip, keep=F)``;
- ``per-group``: the old rule, ``round(F * N)`` keys in every group that moves (:func:`per_group_reduction`);
- ``default``: the bounded method at ``--max-error`` (for the wall-time ratio).

Figures are printed, never asserted. Timings on a shared machine are noisy.

    python bench/keep_budget.py FILE... [--keep 0.25] [--max-error 1mm]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from kfusd.io import open_document
from kfusd.metric import ErrorMeter
from kfusd.model import Clip
from kfusd.options import DEFAULT_MAX_ERROR_M, DEFAULT_MAX_WEIGHT_ERROR
from kfusd.reduce import reduce_bounded
from kfusd.reduce.budget import hierarchy_budget, track_tolerances
from kfusd.reduce.build import Builder
from kfusd.reduce.groups import prepare_groups
from kfusd.reduce.keep import budget_planner, per_group_selection
from kfusd.reduce.planner import Planner
from kfusd.units import parse_length_m


def per_group_reduction(clip: Clip, keep: float) -> tuple[Clip, float]:
    """Issue 5's budget mode (the reference): the reduced clip and its world error (metres)."""
    meter = ErrorMeter(clip)
    budget = hierarchy_budget(meter, clip)
    tolerances = track_tolerances(
        clip,
        budget,
        max_error_m=DEFAULT_MAX_ERROR_M,
        max_rotation_deg=None,
        max_weight_error=DEFAULT_MAX_WEIGHT_ERROR,
        scale_weights=True,
    )
    groups = prepare_groups(clip, tolerances, meter.times)
    plan = budget_planner(Planner, groups, keep, 1024, batched=False)
    reduced = Builder(clip, groups, False)(per_group_selection(plan, keep))
    return reduced, meter.measure(reduced).position_max_m


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("files", nargs="+", type=Path)
    parser.add_argument("--keep", type=float, default=0.25)
    parser.add_argument("--max-error", default="1mm")
    args = parser.parse_args()
    max_error_m = parse_length_m(args.max_error)
    print(f"{'file':<24} {'mode':<11} {'keys':>7} {'share':>7} {'error mm':>9} {'seconds':>8}")
    for path in args.files:
        clip = open_document(path).animations.clips[0]
        rows = []
        t0 = time.perf_counter()
        whole = reduce_bounded(clip, keep=args.keep)
        rows.append(("whole-file", whole.clip.keys, whole.error.position_max_m, time.perf_counter() - t0))
        t0 = time.perf_counter()
        reduced, error = per_group_reduction(clip, args.keep)
        rows.append(("per-group", reduced.keys, error, time.perf_counter() - t0))
        t0 = time.perf_counter()
        default = reduce_bounded(clip, max_error_m=max_error_m)
        rows.append(("default", default.clip.keys, default.error.position_max_m, time.perf_counter() - t0))
        for mode, keys, error, seconds in rows:
            share = keys / max(clip.keys, 1)
            print(f"{path.name:<24} {mode:<11} {keys:>7} {share:>7.2%} {error * 1e3:>9.3f} {seconds:>8.2f}")
        print(f"{path.name:<24} target {round(args.keep * clip.keys)} of {clip.keys} keys")


if __name__ == "__main__":
    main()
