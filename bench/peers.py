"""kfusd against the tools web developers use, in one run (issue 4 figures, issue 5 "half the keys at equal error").

For each glTF file with a moving animation (CesiumMan, Fox, MorphStressTest and every other corpus glTF that
moves, plus long CMU clips converted to .glb by kfusd), it runs, each as its own process:

- ``gltf-transform resample`` (default tolerance 1e-4),
- ``gltfpack -i in -o out`` (default: resample to 30 Hz) and ``gltfpack -af 0`` (original times); no ``-c``,
- ``kfusd compress --max-error 1mm`` (the default),
- ``kfusd compress --max-error E`` where E is the max world-space error measured on gltf-transform's output
  (and, for morph files, ``--max-weight-error`` = its measured weight error): issue 5's equal-error comparison,

then decodes every output with kfusd and measures it against the original at every original sample time with
the file's own interpolation (see ``bench/common.py`` and ``bench/README.md``). Figures are printed, never
asserted.

    python bench/peers.py [--only CesiumMan Fox] [--repeat 1] [--keep-outputs DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import (  # noqa: E402
    CORPUS,
    MOVE_TOLERANCE,
    FileFigures,
    GltfFile,
    Run,
    compare,
    gltf_transform_resample,
    gltfpack,
    has_moving_animation,
    kfusd_compress,
    local_pose,
    moving_targets,
    node_tools_present,
    reducer_present,
    world_transforms,
)

from kfusd.convert import convert  # noqa: E402

HEADLINE = ("CesiumMan.glb", "Fox.glb", "MorphStressTest.glb")
CMU_CLIPS = ("cmu_01_03", "cmu_131_01", "cmu_60_12_scaled")
TINY_M = 1e-9
"""kfusd needs a positive tolerance: used where gltf-transform's measured error is 0."""
EXACT_M = 1e-6
"""gltf-transform's output counts as exact when its position error is at most 1 micrometre (float32 re-encoding
noise) and its weight error at most 1e-6."""


@dataclass
class Row:
    tool: str
    short: str
    """Column name in the per-animation and summary tables."""
    run: Run | None
    figures: FileFigures | None
    note: str = ""


def corpus_files() -> list[Path]:
    folder = CORPUS / "gltf"
    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in (".glb", ".gltf"))
    head = [folder / name for name in HEADLINE if (folder / name).exists()]
    return head + [p for p in files if p not in head]


def extent_m(original: GltfFile) -> float:
    """Diagonal of the box holding every node's world position over all animations (scene size, metres)."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for anim in original.animations:
        times = anim.clip.sample_times()[:: max(1, len(anim.clip.sample_times()) // 200)]
        _, WT = world_transforms(anim.clip.skeleton.parents, *local_pose(anim.clip, times))
        lo, hi = np.minimum(lo, WT.min(axis=(0, 1))), np.maximum(hi, WT.max(axis=(0, 1)))
    return float(np.linalg.norm(hi - lo)) if np.all(np.isfinite(lo)) else 0.0


def best_of(repeat: int, job) -> Run:
    runs = [job() for _ in range(max(1, repeat))]
    ok = [r for r in runs if r.ok]
    return min(ok, key=lambda r: r.seconds) if ok else runs[-1]


def kfusd_self_report(dest: Path) -> float | None:
    """kfusd's own max position error (mm) from the report it wrote beside ``dest``."""
    report = dest.with_name(dest.stem + ".report.json")
    try:
        return float(json.loads(report.read_text())["summary"]["max_position_error_mm"])
    except (OSError, KeyError, TypeError, ValueError):
        return None


def fmt(x: float | None, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and math.isnan(x):
        return "n/a"
    return f"{x:.{digits}f}"


def print_table(rows: list[Row], original_row: Row) -> None:
    head = (
        f"  {'tool':<26} {'keys':>7} {'keys all':>8} {'anim B':>8} {'file B':>9} {'pos mm':>9} {'joint mm':>9} "
        f"{'rot deg':>8} {'weights':>8} {'wall s':>7} {'MiB':>6}  notes"
    )
    print(head)
    for row in [original_row, *rows]:
        f, r = row.figures, row.run
        if f is None:
            print(f"  {row.tool:<26} {'failed':>7}  {row.note}")
            continue
        wall = fmt(r.seconds, 2) if r else "-"
        peak = f"{r.peak_mib:.0f}" if r else "-"
        notes = [row.note] if row.note else []
        if f.dropped:
            notes.append(f"{f.dropped} moving ch. dropped")
        if f.unmatched_nodes:
            notes.append(f"{f.unmatched_nodes} moving nodes missing")
        if f.rest_mismatches:
            notes.append(f"{f.rest_mismatches} rest TRS changed")
        print(
            f"  {row.tool:<26} {f.keys_moving:>7} {f.keys_all:>8} {f.anim_bytes:>8} {f.file_bytes:>9} "
            f"{fmt(f.position_max_m * 1e3, 4):>9} {fmt(f.joint_max_m * 1e3, 4):>9} {fmt(f.rotation_max_deg, 4):>8} "
            f"{fmt(f.weights_max, 5):>8} {wall:>7} {peak:>6}  {'; '.join(notes)}"
        )


def print_clips(rows: list[Row], original_row: Row) -> None:
    """Per animation: keys and position error (mm; weights error for morph animations) of each tool."""
    clips = original_row.figures.clips
    if len(clips) < 2:
        return
    tools = [r for r in [original_row, *rows] if r.figures is not None]
    print("  per animation (keys / pos mm, or keys / weights for morph animations):")
    print("    " + f"{'animation':<24}" + "".join(f" {r.short:>18}" for r in tools))
    for i, clip in enumerate(clips):
        cells = []
        for r in tools:
            c = r.figures.clips[i]
            err = c.weights_max if c.weights_max is not None and c.position_max_m == 0 else c.position_max_m * 1e3
            cells.append(f"{c.keys_moving} / {fmt(err, 4)}")
        print("    " + f"{clip.name[:24]:<24}" + "".join(f" {cell:>18}" for cell in cells))


def bench_file(src: Path, label: str, work: Path, repeat: int, have_kfusd: bool) -> dict | None:
    original = GltfFile.load(src)
    if not has_moving_animation(original):
        print(f"\n== {label}: no channel moves (by more than {MOVE_TOLERANCE:g}); skipped")
        return None
    moving = moving_targets(original)
    n_moving = sum(len(v) for v in moving.values())
    n_channels = sum(len(a.channels) for a in original.animations)
    samples = sum(len(a.clip.sample_times()) for a in original.animations)
    print(
        f"\n== {label}: {len(original.animations)} animation(s), {samples} original sample times, "
        f"{len(original.node_keys)} nodes, {n_moving} of {n_channels} channels move, scene extent "
        f"{extent_m(original):.3g} m"
    )
    stem = "".join(ch if ch.isalnum() else "_" for ch in label.split(" ")[0])
    rows: list[Row] = []

    def tool(name: str, short: str, dest: Path, job) -> Row:
        r = best_of(repeat, job)
        if not r.ok or not dest.exists():
            row = Row(name, short, r, None, r.failure())
        else:
            try:
                row = Row(name, short, r, compare(original, GltfFile.load(dest)))
            except Exception as e:  # a tool's output kfusd cannot read is a finding, not a crash of the bench
                row = Row(name, short, r, None, f"could not measure: {type(e).__name__}: {e}")
        rows.append(row)
        return row

    gt_dest = work / f"{stem}.gt.glb"
    gt = tool("gltf-transform resample", "GT", gt_dest, lambda: gltf_transform_resample(src, gt_dest))
    gp_dest, gp0_dest, kf_dest = (work / f"{stem}.{tag}.glb" for tag in ("gp", "gp0", "kf"))
    tool("gltfpack", "gltfpack", gp_dest, lambda: gltfpack(src, gp_dest))
    tool("gltfpack -af 0", "gltfpack -af 0", gp0_dest, lambda: gltfpack(src, gp0_dest, "-af", "0"))
    kf_gt = None
    if have_kfusd:
        kf = tool("kfusd 1mm", "kfusd 1mm", kf_dest, lambda: kfusd_compress(src, kf_dest, 1e-3))
        reported = kfusd_self_report(kf_dest)
        if kf.figures is not None and reported is not None:
            kf.note = f"self-reported {reported:.4f} mm"
        if gt.figures is not None:
            e_pos = gt.figures.position_max_m
            e_w = gt.figures.weights_max
            tol = e_pos if e_pos > 0 else TINY_M
            wtol = None if e_w is None else (e_w if e_w > 0 else TINY_M)
            dest = work / f"{stem}.kfgt.glb"
            label_gt = f"kfusd @GT {tol * 1e3:.4g}mm" + (f" w{wtol:.3g}" if wtol is not None else "")
            kf_gt = tool(label_gt, "kfusd @GT", dest, lambda: kfusd_compress(src, dest, tol, wtol))
            reported = kfusd_self_report(dest)
            if kf_gt.figures is not None and reported is not None:
                kf_gt.note = f"self-reported {reported:.4f} mm"
    original_row = Row("original", "original", None, compare(original, original))
    print_table(rows, original_row)
    print_clips(rows, original_row)
    out = {"file": label, "original": original_row, "rows": rows, "gt": gt, "kf_gt": kf_gt}
    if gt.figures is not None and kf_gt is not None and kf_gt.figures is not None:
        g, k = gt.figures, kf_gt.figures
        ratio = k.keys_moving / g.keys_moving if g.keys_moving else float("nan")
        ratio_all = k.keys_all / g.keys_all if g.keys_all else float("nan")
        ratio_bytes = k.anim_bytes / g.anim_bytes if g.anim_bytes else float("nan")
        print(
            f"  issue 5: kfusd keys / gltf-transform keys at gltf-transform's measured error = {ratio:.3f} "
            f"(all channels {ratio_all:.3f}; animation bytes {ratio_bytes:.3f}); target <= 0.5: "
            f"{target_verdict(g, ratio)}"
        )
        out.update(ratio=ratio, ratio_all=ratio_all, ratio_bytes=ratio_bytes)
    return out


def target_verdict(gt: FileFigures, ratio: float) -> str:
    """Issue 5's target for one file. Where gltf-transform's output is exact (0 position and weight error), the
    equal-error comparison asks both tools for a lossless result and the target does not apply (EXACT_M)."""
    if gt.position_max_m <= EXACT_M and (gt.weights_max or 0.0) <= 1e-6:
        return "n/a (GT exact)"
    return "met" if ratio <= 0.5 else "NOT met"


def print_summary(results: list[dict]) -> None:
    print("\n== summary: issue 5, kfusd at gltf-transform's own measured max error (pos mm incl. virtual points)")
    print(
        f"  {'file':<44} {'orig keys':>9} {'GT keys':>8} {'kf keys':>8} {'ratio':>6} {'ratio all':>9} "
        f"{'bytes':>6} {'GT mm':>9} {'kf mm':>9} {'GT w':>8} {'kf w':>8}  target"
    )
    tot = {"o": 0, "g": 0, "k": 0}
    met = missed = exact = 0
    for res in results:
        if "ratio" not in res:
            print(f"  {res['file'][:44]:<44} (no equal-error comparison: a run failed)")
            continue
        o, g, k = res["original"].figures, res["gt"].figures, res["kf_gt"].figures
        tot["o"] += o.keys_moving
        tot["g"] += g.keys_moving
        tot["k"] += k.keys_moving
        verdict = target_verdict(g, res["ratio"])
        met += verdict == "met"
        missed += verdict == "NOT met"
        exact += verdict.startswith("n/a")
        print(
            f"  {res['file'][:44]:<44} {o.keys_moving:>9} {g.keys_moving:>8} {k.keys_moving:>8} {res['ratio']:>6.3f} "
            f"{res['ratio_all']:>9.3f} {res['ratio_bytes']:>6.3f} {fmt(g.position_max_m * 1e3, 4):>9} "
            f"{fmt(k.position_max_m * 1e3, 4):>9} {fmt(g.weights_max, 5):>8} {fmt(k.weights_max, 5):>8}  "
            f"{verdict}"
        )
    if tot["g"]:
        print(
            f"  {'all files':<44} {tot['o']:>9} {tot['g']:>8} {tot['k']:>8} {tot['k'] / tot['g']:>6.3f}"
            f"   -> ratio <= 0.5 on {met} of {met + missed} files ({exact} more where gltf-transform was exact)"
        )
    print("\n== summary: every tool (keys of moving channels / max pos error mm / wall s)")
    tools: list[str] = []
    for res in results:
        for r in res["rows"]:
            if r.short not in tools:
                tools.append(r.short)
    print(f"  {'file':<44}" + "".join(f" {t:>22}" for t in tools))
    for res in results:
        cells = {}
        for r in res["rows"]:
            name = r.short
            f = r.figures
            cells[name] = (
                "failed"
                if f is None
                else f"{f.keys_moving} / {fmt(f.position_max_m * 1e3, 3)} / {fmt(r.run.seconds, 2)}"
            )
        print(f"  {res['file'][:44]:<44}" + "".join(f" {cells.get(t, '-'):>22}" for t in tools))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="names (stems) of the files to run, e.g. CesiumMan cmu_01_03")
    parser.add_argument("--repeat", type=int, default=1, help="runs per tool; the fastest successful one is shown")
    parser.add_argument("--keep-outputs", type=Path, help="folder to keep every tool's output in")
    args = parser.parse_args(argv)
    if not node_tools_present():
        print("node tools missing: run `bash scripts/setup-node.sh`", file=sys.stderr)
        return 1
    have_kfusd = reducer_present()
    if not have_kfusd:
        print("kfusd.reduce is not present yet: kfusd rows are skipped", file=sys.stderr)
    work_dir = tempfile.mkdtemp(prefix="kfusd-peers-")
    work = Path(work_dir)
    try:
        inputs: list[tuple[Path, str]] = [(p, str(p.relative_to(CORPUS / "gltf"))) for p in corpus_files()]
        for name in CMU_CLIPS:
            bvh = CORPUS / "bvh" / f"{name}.bvh"
            if bvh.exists():
                dest = work / f"{name}.glb"
                convert(bvh, dest)
                inputs.append((dest, f"{name}.glb (from BVH)"))
        if args.only:
            inputs = [(p, label) for p, label in inputs if p.stem in args.only]
        results = []
        for src, label in inputs:
            res = bench_file(src, label, work, args.repeat, have_kfusd)
            if res is not None:
                results.append(res)
        print_summary(results)
        if args.keep_outputs:
            args.keep_outputs.mkdir(parents=True, exist_ok=True)
            for p in work.iterdir():
                shutil.copy2(p, args.keep_outputs / p.name)
    finally:
        shutil.rmtree(work_dir, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
