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

``--web`` (issue 18) prints instead, per file, the bytes a web page downloads beside the error three.js shows:
kfusd (default, quantized, meshopt) beside ``gltfpack -af 0``, ``gltfpack -af 0 -c``, ``gltf-transform resample``
and ``gltf-transform resample`` then ``gltf-transform meshopt``: animation bytes (the bufferViews of animation
accessors, compressed size where meshopt), gzip -9 of the whole file, and the worst node distance between what
three.js r187 (GLTFLoader with MeshoptDecoder set, AnimationMixer) shows for the output and for the original, at
every original key time and midpoint. kfusd's web rows are written through the writer's ``WebStorage`` API (the
CLI options are pending): the reduction gets a share of the 1 mm bound, quantization the measured rest; the
smallest of a few shares is shown.

    python bench/peers.py [--only CesiumMan Fox] [--repeat 1] [--keep-outputs DIR] [--web]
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


# ------------------------------------------------------------------------------------------------ --web (issue 18)

PLAYBACK = Path(__file__).resolve().parents[1] / "tests" / "node" / "three_playback.mjs"
WEB_BOUND_M = 1e-3
WEB_SHARES = (0.9, 0.75, 0.6)
"""Shares of the bound the reduction gets in kfusd's web rows; quantization gets the measured rest."""


def three_positions(path: Path, times: dict[int, np.ndarray], work: Path) -> dict[int, dict[str, np.ndarray]]:
    """Per animation index: node key (see common._node_keys) -> (M, 3) world positions three.js shows."""
    import subprocess

    from common import _node_keys, read_container

    doc, _ = read_container(path)
    nodes = doc.get("nodes") or []
    parent = [-1] * len(nodes)
    for i, n in enumerate(nodes):
        for c in n.get("children") or []:
            parent[c] = i
    keys = _node_keys(doc, parent)
    request = work / f"{path.stem}.times.json"
    request.write_text(json.dumps({str(a): t.tolist() for a, t in times.items()}))
    nm = Path(__file__).resolve().parents[1] / "tools" / "node_modules"
    proc = subprocess.run(["node", str(PLAYBACK), str(nm), str(path), str(request)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "three.js failed")
    out = {}
    for anim in json.loads(proc.stdout)["animations"]:
        out[anim["index"]] = {keys[int(n)]: np.asarray(p, dtype=np.float64) for n, p in anim["positions"].items()}
    return out


def three_error_m(reference: dict, played: dict) -> float:
    """Worst distance between the same nodes in two three.js playbacks (scene units; glTF is metres)."""
    worst = 0.0
    for a, nodes in reference.items():
        got = played.get(a, {})
        for key, pos in nodes.items():
            if key in got and got[key].shape == pos.shape:
                worst = max(worst, float(np.linalg.norm(got[key] - pos, axis=-1).max(initial=0.0)))
    return worst


def kfusd_web(src: Path, dest: Path, quantize: bool, meshopt: bool) -> tuple[int, str]:
    """kfusd's smallest web output over WEB_SHARES (animation bytes), written to ``dest``; (bytes, note)."""
    from common import animation_bytes, read_container

    from kfusd.compress import CompressOptions, compress_document
    from kfusd.io.gltf import GltfDocument
    from kfusd.io.gltf_write import WebStorage, patch_document, to_glb

    best = None
    for share in WEB_SHARES:
        doc = GltfDocument.open(src)
        res = compress_document(
            doc, None, CompressOptions(max_error_m=WEB_BOUND_M * share, max_error_share=None), dry_run=True
        )
        spent = max(r.error.position_max_m for r in res.clips)
        web = WebStorage(quantize=quantize, meshopt=meshopt, budget_m=WEB_BOUND_M - spent)
        c = doc._container
        out, blob, notes = patch_document(c.doc, c.buffers, doc._sources, [r.reduced for r in res.clips], web=web)
        data = to_glb(out, blob)
        tmp = dest.with_suffix(".try.glb")
        tmp.write_bytes(data)
        size = animation_bytes(read_container(tmp)[0])
        if best is None or size < best[0]:
            best = (size, data, f"reduce {share:g} of 1 mm")
        tmp.unlink()
    assert best is not None
    dest.write_bytes(best[1])
    return best[0], best[2]


def web_file(src: Path, label: str, work: Path) -> list[tuple]:
    import gzip

    from common import GltfFile, animation_bytes, read_container

    original = GltfFile.load(src)
    times = {}
    for a, anim in enumerate(original.animations):
        keys = anim.clip.sample_times()
        times[a] = np.unique(np.concatenate([keys, (keys[1:] + keys[:-1]) / 2]))
    samples = sum(len(t) for t in times.values())
    print(f"\n== {label}: {len(times)} animation(s), {samples} key times and midpoints; error = worst node distance "
          "three.js shows, output against the original")  # fmt: skip
    reference = three_positions(src, times, work)
    stem = "".join(ch if ch.isalnum() else "_" for ch in label.split(" ")[0])
    jobs: list[tuple[str, Path, object]] = []
    gp0, gpc, gt, gtm = (work / f"{stem}.{t}.glb" for t in ("gp0", "gpc", "gt", "gtm"))
    kf, kfq, kfm = (work / f"{stem}.{t}.glb" for t in ("kf", "kfq", "kfm"))
    notes: dict[str, str] = {}

    def kf_web(dest: Path, q: bool, m: bool):
        def job():
            _, note = kfusd_web(src, dest, q, m)
            notes[dest.name] = note

        return job

    jobs = [
        ("original", src, None),
        ("kfusd 1mm (default)", kf, lambda: kfusd_compress(src, kf, WEB_BOUND_M)),
        ("kfusd --quantize", kfq, kf_web(kfq, True, False)),
        ("kfusd --meshopt", kfm, kf_web(kfm, True, True)),
        ("gltfpack -af 0", gp0, lambda: gltfpack(src, gp0, "-af", "0")),
        ("gltfpack -af 0 -c", gpc, lambda: gltfpack(src, gpc, "-af", "0", "-c")),
        ("gltf-transform resample", gt, lambda: gltf_transform_resample(src, gt)),
        ("gltf-transform resample+meshopt", gtm, lambda: _gt_meshopt(gt, gtm)),
    ]
    rows = []
    print(f"  {'tool':<32} {'anim B':>9} {'gzip -9 B':>10} {'three.js mm':>12}  notes")
    for name, dest, job in jobs:
        try:
            if job is not None:
                job()
            doc, _ = read_container(dest)
            anim_b = animation_bytes(doc)
            gz = len(gzip.compress(dest.read_bytes(), 9, mtime=0))
            err = three_error_m(reference, three_positions(dest, times, work)) * 1e3
            note = notes.get(dest.name, "")
            rows.append((label, name, anim_b, gz, err))
            print(f"  {name:<32} {anim_b:>9} {gz:>10} {err:>12.4f}  {note}")
        except Exception as e:  # a tool failing is a finding, not a crash of the bench
            rows.append((label, name, None, None, None))
            print(f"  {name:<32} failed: {type(e).__name__}: {str(e)[:100]}")
    return rows


def _gt_meshopt(src: Path, dest: Path) -> Run:
    from common import GLTF_TRANSFORM, run

    return run([GLTF_TRANSFORM, "meshopt", src, dest])


def web_main(inputs: list[tuple[Path, str]], work: Path) -> None:
    results = []
    for src, label in inputs:
        results.extend(web_file(src, label, work))
    print("\n== summary (animation bytes / gzip -9 file bytes / three.js error mm)")
    for label, name, a, g, e in results:
        cell = "failed" if a is None else f"{a} / {g} / {e:.4f}"
        print(f"  {label[:36]:<36} {name:<32} {cell}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="names (stems) of the files to run, e.g. CesiumMan cmu_01_03")
    parser.add_argument("--repeat", type=int, default=1, help="runs per tool; the fastest successful one is shown")
    parser.add_argument("--keep-outputs", type=Path, help="folder to keep every tool's output in")
    parser.add_argument("--web", action="store_true", help="issue 18's table: bytes on the wire and three.js error")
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
        if args.web:
            web_main(inputs, work)
            inputs = []
        results = []
        for src, label in inputs:
            res = bench_file(src, label, work, args.repeat, have_kfusd)
            if res is not None:
                results.append(res)
        if results or not args.web:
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
