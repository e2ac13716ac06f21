"""The paper method (kfusd.paper) on the CMU BVH clips of the corpus, against Matsuda & Kondo's Tables 1-3.

    PYTHONPATH=. python bench/paper_experiment.py [--corpus ../shared/corpus] [--threshold 0.13]

(a) Every clip resampled to 30 fps (every 4th frame of the 120 fps file) and cut into consecutive windows of 51
    and 62 frames (the lengths of the paper's Figs. 8-9); the method runs on each window. Printed: one window
    as a Table 1-2 style table, then per clip the Average row over all windows, as shares of F, for comparison
    with the paper's averages.
(b) Whole clips at their own 120 fps (and, for the length effect alone, at 30 fps): reduction, the paper's
    reconstruction error (natural spline through the kept keys of the H/P/B graphs, degrees), and for
    reference the playback error of the kept quaternion keys under slerp (what USD/glTF players do).
(c) Ratio control: keep=0.4 on the 51-frame windows: every joint must keep exactly round(0.4 F) keys.

The first frame of every clip is dropped: the cgspeed conversions of CMU subject 01 start with a T-pose
calibration frame, which is not part of the motion (and makes the first Euler step 150 degrees).
Averages are over *animated* joints: rotation tracks with at least one non-constant graph in the window
(the CMU skeleton has constant joints, e.g. LHipJoint, which the paper's 18 parts do not have).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from kfusd import quat
from kfusd.interpolate import evaluate
from kfusd.io.bvh import read_bvh
from kfusd.model import Clip, Kind
from kfusd.paper import PaperResult, reduce_paper
from kfusd.paper.ratio import target_count
from kfusd.paper.statistics import PartRow, average_row, format_table

PAPER = {
    # Average rows of Tables 1 and 2, and the shares of F they stand for
    51: dict(F=48.1, H=20.9, P=19.1, B=17.9, Lap=34.7, Del=25.2, Ratio=0.476),
    62: dict(F=58.7, H=23.9, P=25.2, B=22.6, Lap=43.0, Del=28.4, Ratio=0.509),
}


def corpus_dir(arg: str | None) -> Path:
    for cand in [arg, os.environ.get("KFUSD_CORPUS"), Path(__file__).resolve().parents[2] / "shared" / "corpus"]:
        if cand and Path(cand).is_dir():
            return Path(cand)
    raise SystemExit("corpus not found: pass --corpus or set KFUSD_CORPUS")


def frames_subset(clip: Clip, keys: np.ndarray) -> Clip:
    return clip.with_tracks([t.subset(keys) for t in clip.tracks])


def drop_first_frame(clip: Clip) -> Clip:
    return frames_subset(clip, np.arange(1, clip.tracks[0].keys))


def resample_30(clip: Clip) -> Clip:
    step = round(clip.frame_rate / 30.0)
    if abs(clip.frame_rate / step - 30.0) > 1e-6:
        raise SystemExit(f"{clip.name}: {clip.frame_rate} fps is not a multiple of 30")
    return frames_subset(clip, np.arange(0, clip.tracks[0].keys, step))


def animated_rows(res: PaperResult) -> list[tuple[PartRow, object]]:
    out = []
    rot = [t for t in res.tracks if t.kind == Kind.ROTATION]
    for t in rot:
        if any(s.amplitude_width > 0 for s in t.extraction.segmentations):
            out.append((t.row, t))
    return out


def playback_error_deg(original: Clip, reduced: Clip) -> tuple[float, float]:
    """Max and mean joint-local rotation error (degrees) of the kept keys played with slerp, over all frames."""
    worst, total, count = 0.0, 0.0, 0
    for a, b in zip(original.tracks, reduced.tracks, strict=True):
        if a.kind != Kind.ROTATION:
            continue
        ang = np.degrees(quat.angle(a.values, evaluate(b, a.times)))
        worst = max(worst, float(ang.max()))
        total += float(ang.sum())
        count += len(ang)
    return worst, total / max(count, 1)


def share(v: float, f: float) -> str:
    return f"{100 * v / f:4.1f}%"


def axes_pct(row: PartRow) -> str:
    return "/".join(f"{100 * a / row.frames:4.1f}" for a in row.axes)


def counts(row: PartRow) -> str:
    """Lap and Del as shares of F, Del/Lap, Ratio."""
    f = row.frames
    return f"{share(row.lap, f):>6} {share(row.kept, f):>6} {row.kept / row.lap:7.2f} {100 * row.ratio:5.1f}%"


def part_a(clips: dict[str, Clip], threshold: float) -> None:
    print("=" * 100)
    print("(a) windows at 30 fps, lengths of the paper's Figs. 8-9")
    for length in (51, 62):
        p = PAPER[length]
        print()
        print(
            f"--- {length}-frame windows. Paper (Table {1 if length == 51 else 2} Average): per axis "
            f"{'/'.join(share(p[k], p['F']) for k in 'HPB')} of F, Lap {share(p['Lap'], p['F'])}, "
            f"Del {share(p['Del'], p['F'])}, Del/Lap {p['Del'] / p['Lap']:.2f}, Ratio {100 * p['Ratio']:.1f}%"
        )
        example_done = False
        all_rows: list[PartRow] = []
        print(
            f"{'clip':<18} {'windows':>7} {'joints':>6}  {'H/P/B (% of F)':<17} {'Lap':>6} {'Del':>6} {'Del/Lap':>7} "
            f"{'Ratio':>6}  {'err max/mean (deg)':>18}  {'seconds':>7}"
        )
        examples = []
        for name, clip in clips.items():
            c30 = resample_30(clip)
            n = c30.tracks[0].keys
            rows: list[PartRow] = []
            errs = []
            t0 = time.perf_counter()
            windows = 0
            for start in range(0, n - length + 1, length):
                res = reduce_paper(frames_subset(c30, np.arange(start, start + length)), threshold=threshold)
                windows += 1
                for row, tr in animated_rows(res):
                    rows.append(row)
                    errs.append((tr.error.max, tr.error.mean))
                if not example_done and name.startswith("cmu_60_12"):
                    examples.append(
                        format_table(
                            [r for r, _ in animated_rows(res)],
                            title=f"Example: {name}, 30 fps frames {start}..{start + length - 1} (animated joints)",
                        )
                    )
                    example_done = True
            dt = time.perf_counter() - t0
            avg = average_row(rows)
            all_rows += rows
            e = np.array(errs)
            print(
                f"{name:<18} {windows:>7} {len(rows) // windows:>6}  {axes_pct(avg):<17} {counts(avg)}  "
                f"{e[:, 0].mean():8.2f} / {e[:, 1].mean():5.2f}  {dt:7.1f}"
            )
        avg = average_row(all_rows)
        print(f"{'all clips':<18} {'':>7} {'':>6}  {axes_pct(avg):<17} {counts(avg)}")
        print("(err: per joint max and mean of the H/P/B natural-spline reconstruction error, averaged over joints)")
        for ex in examples:
            print()
            print(ex)


def part_b(clips: dict[str, Clip], threshold: float) -> None:
    print()
    print("=" * 100)
    print("(b) whole clips (first frame dropped)")
    print(
        f"{'clip':<18} {'fps':>4} {'F':>5} {'joints':>6} {'H/P/B (% of F)':<17} {'Lap':>6} {'Del':>6} {'Del/Lap':>7} "
        f"{'Ratio':>6}  {'spline err deg max/mean':>23}  {'slerp err deg max/mean':>22}  {'seconds':>7}"
    )
    for name, clip in clips.items():
        for label, c in (("120", clip), ("30", resample_30(clip))):
            t0 = time.perf_counter()
            res = reduce_paper(c, threshold=threshold)
            dt = time.perf_counter() - t0
            rows = animated_rows(res)
            avg = average_row([r for r, _ in rows])
            f = avg.frames
            emax = max(t.error.max for _, t in rows)
            emean = float(np.mean([t.error.mean for _, t in rows]))
            pmax, pmean = playback_error_deg(c, res.clip)
            print(
                f"{name:<18} {label:>4} {int(f):>5} {len(rows):>6} {axes_pct(avg):<17} {counts(avg)}  "
                f"{emax:10.2f} / {emean:6.3f}  {pmax:10.2f} / {pmean:6.3f}  {dt:7.2f}"
            )
    print("(spline err: the paper's reconstruction, max over joints / mean over joints and frames;")
    print(" slerp err: joint-local rotation angle of the kept quaternion keys played with slerp, all rotation tracks)")


def part_c(clips: dict[str, Clip], keep: float) -> None:
    print()
    print("=" * 100)
    print(f"(c) ratio control keep={keep} on the 51-frame windows")
    print(f"{'clip':<18} {'tracks':>6} {'exact':>6} {'Ratio':>6}  {'spline err deg max/mean':>23}  {'seconds':>7}")
    for name, clip in clips.items():
        c30 = resample_30(clip)
        n = c30.tracks[0].keys
        exact = total = 0
        rows, errs = [], []
        t0 = time.perf_counter()
        for start in range(0, n - 51 + 1, 51):
            res = reduce_paper(frames_subset(c30, np.arange(start, start + 51)), keep=keep)
            for t in res.tracks:
                total += 1
                exact += len(t.kept) == target_count(t.frames, keep)
            for row, tr in animated_rows(res):
                rows.append(row)
                errs.append((tr.error.max, tr.error.mean))
        dt = time.perf_counter() - t0
        avg = average_row(rows)
        e = np.array(errs)
        print(
            f"{name:<18} {total:>6} {exact:>6} {100 * avg.ratio:5.1f}%  "
            f"{e[:, 0].mean():10.2f} / {e[:, 1].mean():6.3f}  {dt:7.1f}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus")
    ap.add_argument("--threshold", type=float, default=0.13)
    ap.add_argument("--keep", type=float, default=0.4)
    ap.add_argument("--skip", default="", help="comma-separated parts to skip: a,b,c")
    args = ap.parse_args()
    root = corpus_dir(args.corpus)
    clips = {}
    for path in sorted((root / "bvh").glob("*.bvh")):
        clips[path.stem] = drop_first_frame(read_bvh(path).clips[0])
    skip = set(args.skip.split(","))
    listing = ", ".join(f"{k} ({v.tracks[0].keys} frames)" for k, v in clips.items())
    print(f"threshold {args.threshold}; clips: {listing}")
    if "a" not in skip:
        part_a(clips, args.threshold)
    if "b" not in skip:
        part_b(clips, args.threshold)
    if "c" not in skip:
        part_c(clips, args.keep)


if __name__ == "__main__":
    main()
