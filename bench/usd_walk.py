"""Issue 17 figures (items 3 and 4): a noisy 60 fps mocap walk in USD at 1 mm, played by UsdSkel itself.

Builds the walk from the corpus (CMU 131_01 "Start Walk Stop", 120 fps BVH: every other frame kept, so 60 fps,
497 frames, 31 joints), converts it with ``kfusd convert`` to .usda and authors half3 scales with a little noise
(1 + N(0, 0.0003) per joint and frame, rounded to half as USD stores them), like the walk of issue 17. Then
``kfusd compress --max-error 1mm --bound joints`` and prints the time samples kept per attribute and the error as
``UsdSkel.SkeletonQuery.ComputeJointWorldTransforms`` plays both files: every joint and its 3 virtual points
(10 cm along its axes), at every original time code and every midpoint.

``--floors`` also prints, per attribute, the fewest samples it keeps when every other attribute keeps every sample
(:func:`group_floors`).

    python bench/usd_walk.py [--corpus ../shared/corpus] [--max-error 1mm] [--clip cmu_131_01] [--scale-noise S]
                             [--refit] [--floors] [--keep-dir DIR]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout without installing

SCALE_NOISE = 0.0003
"""Standard deviation of the authored scale noise (half precision near 1 is 0.00098 a step)."""


def half_rate_bvh(src: Path, dest: Path) -> Path:
    """``src`` with every other frame (a 120 fps capture at 60 fps)."""
    lines = src.read_text().splitlines()
    i = next(k for k, line in enumerate(lines) if line.strip() == "MOTION")
    frame_time = float(lines[i + 2].split(":")[1])
    frames = [f for f in lines[i + 3 :] if f.strip()][::2]
    head = [*lines[: i + 1], f"Frames: {len(frames)}", f"Frame Time: {2 * frame_time:.7f}"]
    dest.write_text("\n".join(head + frames) + "\n")
    return dest


def add_noisy_scales(path: Path, sigma: float = SCALE_NOISE, seed: int = 17) -> None:
    """Author ``half3[] scales`` time samples (1 + N(0, sigma), half) at every time code of the file's
    SkelAnimation rotations, in place."""
    from pxr import Sdf, Usd, UsdSkel, Vt

    stage = Usd.Stage.Open(str(path))
    anim = next(UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    times = anim.GetRotationsAttr().GetTimeSamples()
    nj = len(anim.GetJointsAttr().Get())
    rng = np.random.default_rng(seed)
    attr = anim.GetScalesAttr() or anim.CreateScalesAttr()
    attr.Clear()
    with Sdf.ChangeBlock():
        for t in times:
            attr.Set(Vt.Vec3hArray.FromNumpy((1.0 + rng.normal(0.0, sigma, (nj, 3))).astype(np.float16)), t)
    stage.GetRootLayer().Save()


def skel_points(path: Path, times: np.ndarray, distance_m: float = 0.1) -> tuple[np.ndarray, list[str]]:
    """World positions (T, J, 4, 3) in metres of every joint and its 3 virtual points ``distance_m`` along its
    local axes, as ``UsdSkel.SkeletonQuery.ComputeJointWorldTransforms`` plays the file at ``times`` (time
    codes), and the joint names."""
    from pxr import Usd, UsdGeom, UsdSkel

    stage = Usd.Stage.Open(str(path))
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    query = UsdSkel.Cache().GetSkelQuery(skel)
    d = distance_m / mpu
    local = np.array([[0, 0, 0, 1], [d, 0, 0, 1], [0, d, 0, 1], [0, 0, d, 1]], dtype=np.float64)
    out = []
    for t in times:
        xf = np.asarray(query.ComputeJointWorldTransforms(UsdGeom.XformCache(float(t))), dtype=np.float64)
        out.append(np.einsum("pc,jcd->jpd", local, xf)[..., :3])  # row vectors: p @ M
    names = [str(n) for n in query.GetJointOrder()]
    return np.asarray(out) * mpu, names


def usdskel_error(original: Path, reduced: Path, times: np.ndarray) -> tuple[float, str, float]:
    """Largest distance (metres) between the two files' joint and virtual points as UsdSkel plays them at
    ``times``, with the joint and time code where it occurs."""
    a, names = skel_points(original, times)
    b, _ = skel_points(reduced, times)
    dist = np.linalg.norm(a - b, axis=-1).max(axis=-1)  # (T, J)
    ti, j = np.unravel_index(int(np.argmax(dist)), dist.shape)
    return float(dist[ti, j]), names[j].rsplit("/", 1)[-1], float(times[ti])


def time_samples(path: Path) -> dict[str, int]:
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(path))
    anim = next(UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    return {
        name: anim.GetPrim().GetAttribute(name).GetNumTimeSamples()
        for name in ("rotations", "translations", "scales")
        if anim.GetPrim().GetAttribute(name)
    }


def group_floors(path: Path, max_error_m: float) -> dict[str, tuple[int, int]]:
    """Per key-sharing group (USD attribute): (time samples, the fewest it keeps when every other group keeps
    every sample and so spends none of the bound): the floor any trade of the budget between the groups, or
    between the joints of one attribute at the verified multiplier, starts from. Bisects the group's level
    with the real planner and verifier (joints and virtual points)."""
    from kfusd.io import open_document
    from kfusd.metric import ErrorMeter
    from kfusd.reduce.budget import hierarchy_budget, track_tolerances
    from kfusd.reduce.build import Builder
    from kfusd.reduce.groups import prepare_groups
    from kfusd.reduce.planner import LEVEL_STEP, Planner, multiplier_grid
    from kfusd.reduce.verify import Verifier

    clip = open_document(path).animations.clips[0]
    meter = ErrorMeter(clip)
    budget = hierarchy_budget(meter, clip)
    tol = track_tolerances(clip, budget, max_error_m=max_error_m, max_rotation_deg=None, max_weight_error=1e-3)
    groups = prepare_groups(clip, tol, meter.times)
    plan = Planner(groups, multiplier_grid(-2 * LEVEL_STEP, 8 * LEVEL_STEP), 1024)
    verify = Verifier(meter, clip, max_error_m, None, 1e-3)
    build = Builder(clip, groups, False)
    out = {}
    for gi, g in enumerate(groups):
        levels = [-1] * len(groups)
        lo, hi, best = 0, len(plan.multipliers) - 1, g.n
        while lo <= hi:
            levels[gi] = mid = (lo + hi) // 2
            if verify(build([plan.keys(k, levels[k]) for k in range(len(groups))])).passed:
                best, lo = plan.count(gi, mid), mid + 1
            else:
                hi = mid - 1
        out[g.name.rsplit(".", 1)[-1]] = (g.n, best)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--corpus", default=os.environ.get("KFUSD_CORPUS", str(ROOT.parent / "shared" / "corpus")))
    ap.add_argument("--clip", default="cmu_131_01")
    ap.add_argument("--max-error", default="1mm")
    ap.add_argument("--scale-noise", type=float, default=SCALE_NOISE, help="0: no scales authored")
    ap.add_argument("--refit", action="store_true", help="compress with --refit (key values refit)")
    ap.add_argument("--floors", action="store_true", help="also each attribute's floor (see group_floors)")
    ap.add_argument("--keep-dir", default=None, help="write the files here (default: a temporary folder)")
    args = ap.parse_args()
    from pxr import Usd

    from kfusd.units import parse_length_m

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.keep_dir or tmp)
        work.mkdir(parents=True, exist_ok=True)
        bvh = half_rate_bvh(Path(args.corpus) / "bvh" / f"{args.clip}.bvh", work / f"{args.clip}_60.bvh")
        src = work / f"{args.clip}_60.usda"
        subprocess.run([sys.executable, "-m", "kfusd", "convert", str(bvh), str(src), "-q"], check=True)
        if args.scale_noise > 0:
            add_noisy_scales(src, args.scale_noise)
        dest = work / f"{args.clip}_60.kf.usda"
        t0 = time.perf_counter()
        cmd = [sys.executable, "-m", "kfusd", "compress", str(src), "-o", str(dest)]
        cmd += ["--max-error", args.max_error, "--bound", "joints", "-q"] + (["--refit"] if args.refit else [])
        subprocess.run(cmd, check=True)
        wall = time.perf_counter() - t0
        before, after = time_samples(src), time_samples(dest)
        stage = Usd.Stage.Open(str(src))
        t = np.arange(stage.GetStartTimeCode(), stage.GetEndTimeCode() + 1.0)
        mids = 0.5 * (t[:-1] + t[1:])
        on, joint, at = usdskel_error(src, dest, t)
        mid, mjoint, mat = usdskel_error(src, dest, mids)
        print(f"clip {args.clip} at 60 fps: {len(t)} frames, bound {args.max_error} (joints and virtual points)")
        for name in before:
            print(f"  {name:13s} {before[name]:5d} -> {after.get(name, 0):5d} time samples")
        kept = sum(after.values()) / sum(before.values())
        print(f"  all           {sum(before.values()):5d} -> {sum(after.values()):5d} ({100 * kept:.1f}% kept)")
        print(f"  UsdSkel error at original times: {on * 1e3:.4f} mm ({joint}, t={at:g})")
        print(f"  UsdSkel error at midpoints:      {mid * 1e3:.4f} mm ({mjoint}, t={mat:g})")
        print(f"  kfusd compress wall time {wall:.2f} s (one run, machine shared: noisy)")
        if args.floors:
            for name, (n, floor) in group_floors(src, parse_length_m(args.max_error)).items():
                print(f"  floor of {name}: {floor} of {n} samples when every other attribute keeps every sample")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
