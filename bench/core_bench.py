"""The bounded reducer in-process on CMU mocap: keys, verified error, wall time; a ~20,000-frame clip and the
time curve from 1,000 to 20,000 frames; fast selection against the exact DP reference.

    python bench/core_bench.py                 # everything (about 2 minutes on 2 cores)
    python bench/core_bench.py --skip-dp       # without the exact reference (the slow part)
    python bench/core_bench.py --max-error 0.5mm --frames 1000 20000

Errors are re-measured independently with kfusd.metric.measure against the input clip (joints and virtual
points 10 cm out, every original sample time, format-true playback after float32 storage).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kfusd.io.bvh import read_bvh  # noqa: E402
from kfusd.metric import measure  # noqa: E402
from kfusd.model import Clip  # noqa: E402
from kfusd.reduce import reduce_bounded  # noqa: E402
from kfusd.reduce.optimal import reduce_optimal  # noqa: E402
from kfusd.units import parse_length_m as parse_length  # noqa: E402

CORPUS = Path(os.environ.get("KFUSD_CORPUS", ROOT.parent / "shared" / "corpus"))
CMU = ["cmu_01_01", "cmu_01_03", "cmu_131_01", "cmu_131_03", "cmu_60_12_scaled"]


def clip(stem: str) -> Clip:
    return read_bvh(CORPUS / "bvh" / f"{stem}.bvh").clips[0]


def long_clip(frames: int) -> Clip:
    """CMU 01_01 then 01_03 (same skeleton, 120 fps), repeated and cut to ``frames``."""
    parts = [clip("cmu_01_01"), clip("cmu_01_03")]
    base = parts[0]
    dt = base.tracks[0].times[1] - base.tracks[0].times[0]
    tracks = []
    for k, t in enumerate(base.tracks):
        chunks, n = [], 0
        while n < frames:
            for p in parts:
                chunks.append(p.tracks[k].values)
                n += p.tracks[k].keys
        tracks.append(t.with_keys(np.arange(frames) * dt, np.concatenate(chunks)[:frames]))
    return Clip(f"cmu_01_01+01_03[{frames}]", base.skeleton, tracks, base.frame_rate)


def run(c: Clip, max_error_m: float, **options: object) -> tuple[object, float]:
    t0 = time.perf_counter()
    result = reduce_bounded(c, max_error_m=max_error_m, **options)
    return result, time.perf_counter() - t0


def row(c: Clip, result: object, seconds: float) -> str:
    err = measure(c, result.clip)
    d = result.diagnostics
    return (
        f"| {c.name} | {len(c.skeleton)} | {c.tracks[0].keys} | {c.keys} | {result.clip.keys} | "
        f"{100.0 * result.clip.keys / c.keys:.1f}% | {err.position_max_m * 1e3:.3f} ({err.position_max_joint}) | "
        f"{result.iterations} | {seconds:.2f} | {d['seconds_reach']:.2f} | {d['seconds_verify']:.2f} |"
    )


HEADER = (
    "| clip | joints | frames | keys in | keys out | kept | max error mm (joint) | verifies | s | s reach "
    "| s verify |\n|---|---|---|---|---|---|---|---|---|---|---|"
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-error", default="1mm")
    ap.add_argument("--frames", type=int, nargs="+", default=[1000, 2000, 5000, 10000, 20000])
    ap.add_argument("--skip-dp", action="store_true")
    ap.add_argument("--dp-frames", type=int, default=120, help="window length for the exact reference")
    args = ap.parse_args()
    bound = parse_length(args.max_error)
    print(f"bound {bound * 1e3:g} mm, virtual points 0.1 m, defaults otherwise\n")

    print("## CMU clips\n")
    print(HEADER)
    for stem in CMU:
        c = clip(stem)
        result, seconds = run(c, bound)
        print(row(c, result, seconds))

    print("\n## Time curve (CMU 01_01 + 01_03 concatenated)\n")
    print(HEADER)
    for n in args.frames:
        c = long_clip(n)
        result, seconds = run(c, bound)
        print(row(c, result, seconds))

    if args.skip_dp:
        return
    print(f"\n## Fast against the exact DP reference ({args.dp_frames}-frame windows, same verified criterion)\n")
    print("| window | keys in | fast | exact DP | fast / DP | fast mm | DP mm | fast s | DP s |")
    print("|---|---|---|---|---|---|---|---|---|")
    fast_total = dp_total = 0
    for stem in ("cmu_01_01", "cmu_131_03", "cmu_60_12_scaled"):
        full = clip(stem)
        for start in (200, 600):
            w = full.with_tracks([t.subset(np.arange(start, start + args.dp_frames)) for t in full.tracks])
            t0 = time.perf_counter()
            a = reduce_bounded(w, max_error_m=bound)
            ta = time.perf_counter() - t0
            t0 = time.perf_counter()
            b = reduce_optimal(w, max_error_m=bound)
            tb = time.perf_counter() - t0
            fast_total += a.clip.keys
            dp_total += b.clip.keys
            print(
                f"| {stem}[{start}:{start + args.dp_frames}] | {w.keys} | {a.clip.keys} | {b.clip.keys} | "
                f"{a.clip.keys / b.clip.keys:.3f} | {a.error.position_max_m * 1e3:.3f} | "
                f"{b.error.position_max_m * 1e3:.3f} | {ta:.2f} | {tb:.1f} |"
            )
    print(f"| total | | {fast_total} | {dp_total} | {fast_total / dp_total:.3f} | | | | |")


if __name__ == "__main__":
    main()
