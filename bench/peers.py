"""kfusd against the tools web developers use, in one run: issue 18's bytes and three.js error (default), issue 5's
keys at equal error (``--keys``).

Default (issue 18), per file (CesiumMan, Fox, RiggedFigure from the corpus, the CMU clips converted to .glb by
``kfusd.convert``, and a 20,000-frame 120 fps baked walk built by ``bench/smooth_clip.py`` at run time), each tool
its own process: ``kfusd compress`` (default, and ``--meshopt``) at 1 mm beside ``gltfpack -af 0``, ``gltfpack -af
0 -c``, ``gltf-transform resample`` and ``gltf-transform resample`` then ``gltf-transform meshopt``. For each output:
animation bytes (:func:`kfusd.io.gltf_accessors.animation_bytes`, compressed size where meshopt), file and gzip -9
bytes, the Khronos validator's error count, and the worst distance between the world positions of the same node
in three.js r187's playback (GLTFLoader with MeshoptDecoder set, AnimationMixer; tests/node/three_playback.mjs) of
the output and of the original, at every original key time and (separately) at the midpoints. Then kfusd's
animation bytes over the smallest peer output that three.js plays within 1 mm (+5% at midpoints): the default
against the uncompressed peers, ``--meshopt`` against all four; where no peer is within 1 mm, kfusd runs again
with ``--max-error`` = each peer's own three.js error and the worst ratio is shown. The gzip ratio likewise.
Figures are printed, never asserted.

``--keys`` (issue 4/5): every moving corpus glTF and long CMU clips, ``gltf-transform resample``, ``gltfpack``,
``gltfpack -af 0``, ``kfusd compress --max-error 1mm`` and ``--max-error E`` (E = gltf-transform's error measured by
kfusd's metric): keys, bytes, world-space error, wall time (see ``bench/README.md``).

    python bench/peers.py [--only CesiumMan Fox] [--keep-outputs DIR] [--smooth-frames 20000]
    python bench/peers.py --keys [--only CesiumMan] [--repeat 3]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import sys
import tempfile
import time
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


# ------------------------------------------------------------------------------------------------ issue 18 (default)

PLAYBACK = Path(__file__).resolve().parents[1] / "tests" / "node" / "three_playback.mjs"
VALIDATE = Path(__file__).resolve().parents[1] / "tests" / "node" / "validate.mjs"
NODE_MODULES = Path(__file__).resolve().parents[1] / "tools" / "node_modules"
WEB_BOUND_M = 1e-3
MID_SLACK = 1.05
"""Issue 18: within the bound at every original key time, within 5% more at the midpoints between them."""
UNCOMPRESSED_PEERS = ("gltfpack -af 0", "gltf-transform resample")
ALL_PEERS = (*UNCOMPRESSED_PEERS, "gltfpack -af 0 -c", "gltf-transform resample+meshopt")
KFUSD_ROWS = {"kfusd": (False, UNCOMPRESSED_PEERS), "kfusd --meshopt": (True, ALL_PEERS)}
"""kfusd's rows: (meshopt?, the peers it is compared with)."""


@dataclass
class WebRow:
    tool: str
    path: Path | None
    anim_bytes: int | None = None
    file_bytes: int | None = None
    gzip_bytes: int | None = None
    validator_errors: int | None = None
    key_mm: float | None = None
    """Worst node distance three.js shows, output against original, at the original key times (mm)."""
    mid_mm: float | None = None
    """The same at the midpoints between consecutive key times (mm)."""
    reported_mm: float | None = None
    note: str = ""

    @property
    def error_m(self) -> float:
        return max(self.key_mm or 0.0, self.mid_mm or 0.0) / 1e3

    def within(self, bound_m: float) -> bool:
        return (
            self.key_mm is not None
            and self.key_mm <= bound_m * 1e3 * (1 + 1e-9)
            and (self.mid_mm or 0.0) <= bound_m * 1e3 * MID_SLACK
        )


def tool_versions() -> dict[str, str]:
    """Versions of the node tools run (from their package.json in tools/node_modules) and of gltfpack's binary."""
    import subprocess

    out = {}
    for name, pkg in (
        ("gltfpack", "gltfpack"),
        ("gltf-transform", "@gltf-transform/cli"),
        ("three.js", "three"),
        ("gltf-validator", "gltf-validator"),
        ("meshoptimizer (PyPI meshopt)", None),
    ):
        try:
            if pkg is None:
                from importlib.metadata import version

                out[name] = version("meshopt")
            else:
                out[name] = json.loads((NODE_MODULES / pkg / "package.json").read_text())["version"]
        except Exception:  # noqa: BLE001  (a version we cannot read is printed as unknown)
            out[name] = "unknown"
    proc = subprocess.run([str(NODE_MODULES / ".bin" / "gltfpack"), "-v"], capture_output=True, text=True)
    out["gltfpack binary"] = (proc.stdout + proc.stderr).strip().splitlines()[0] if proc.stdout + proc.stderr else "?"
    try:
        argv = ["git", "-C", str(ROOT_DIR), "rev-parse", "--short", "HEAD"]
        head = subprocess.run(argv, capture_output=True, text=True)
        out["kfusd"] = head.stdout.strip() or "?"
    except OSError:
        out["kfusd"] = "?"
    return out


ROOT_DIR = Path(__file__).resolve().parents[1]


def three_positions(path: Path, times: dict[int, np.ndarray], work: Path) -> dict[int, dict[str, np.ndarray]]:
    """Per animation index: node key (see common._node_keys) -> (M, 3) world positions three.js r187 shows
    (GLTFLoader with MeshoptDecoder, AnimationMixer; tests/node/three_playback.mjs)."""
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
    proc = subprocess.run(
        ["node", "--max-old-space-size=4096", str(PLAYBACK), str(NODE_MODULES), str(path), str(request)],
        capture_output=True,
        text=True,
    )
    request.unlink()
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "three.js failed")
    out = {}
    for anim in json.loads(proc.stdout)["animations"]:
        out[anim["index"]] = {keys[int(n)]: np.asarray(p, dtype=np.float64) for n, p in anim["positions"].items()}
    return out


def three_error_m(reference: dict, played: dict, mask: dict[int, np.ndarray] | None = None) -> float:
    """Worst distance between the same nodes in two three.js playbacks (scene units; glTF is metres), over the
    samples where ``mask[animation]`` is True (all without a mask). A node or animation missing from ``played``
    is an infinite error."""
    worst = 0.0
    for a, nodes in reference.items():
        got = played.get(a)
        if got is None:
            return math.inf
        use = mask[a] if mask is not None else slice(None)
        for key, pos in nodes.items():
            if key not in got or got[key].shape != pos.shape:
                return math.inf
            d = np.linalg.norm(got[key][use] - pos[use], axis=-1)
            worst = max(worst, float(d.max(initial=0.0)))
    return worst


def validator_errors(paths: list[Path]) -> dict[Path, int]:
    """The Khronos glTF-Validator's error count of each file (one node process for all)."""
    import subprocess

    proc = subprocess.run(["node", str(VALIDATE), str(NODE_MODULES), *map(str, paths)], capture_output=True, text=True)
    out = {}
    for line in proc.stdout.splitlines():
        if line.startswith("{"):
            r = json.loads(line)
            out[Path(r["file"])] = int(r["numErrors"])
    return out


def kfusd_cli(src: Path, dest: Path, max_error_m: float, meshopt: bool) -> str:
    """``kfusd compress src -o dest --max-error <m>m [--meshopt]`` (glTF default: bounded quantization)."""
    from common import kfusd_env, run

    argv: list[str | Path] = [sys.executable, "-m", "kfusd", "compress", src, "-o", dest, "--no-config", "-q"]
    argv += ["--max-error", f"{max_error_m!r}m"] + (["--meshopt"] if meshopt else [])
    r = run(argv, env=kfusd_env())
    if not r.ok:
        raise RuntimeError(r.failure())
    return f"{r.seconds:.1f} s"


def measure_row(row: WebRow, reference: dict, times: dict, is_key: dict, work: Path) -> None:
    import gzip

    from common import file_bytes, read_container

    from kfusd.io.gltf_accessors import animation_bytes

    doc, _ = read_container(row.path)
    row.anim_bytes = animation_bytes(doc)
    row.file_bytes = file_bytes(row.path)
    row.gzip_bytes = len(gzip.compress(row.path.read_bytes(), 9, mtime=0))
    played = three_positions(row.path, times, work)
    row.key_mm = three_error_m(reference, played, is_key) * 1e3
    row.mid_mm = three_error_m(reference, played, {a: ~m for a, m in is_key.items()}) * 1e3
    report = row.path.with_name(row.path.stem + ".report.json")
    if report.exists():
        with contextlib.suppress(KeyError, TypeError, ValueError):
            row.reported_mm = float(json.loads(report.read_text())["summary"]["max_position_error_mm"])


def web_file(src: Path, label: str, work: Path, kfusd_run) -> dict:
    """Every tool on one file: rows measured, kfusd's ratios against its peers (see KFUSD_ROWS)."""
    original = GltfFile.load(src)
    times, is_key = {}, {}
    for a, anim in enumerate(original.animations):
        keys = anim.clip.sample_times()
        t = np.unique(np.concatenate([keys, (keys[1:] + keys[:-1]) / 2]))
        times[a], is_key[a] = t, np.isin(t, keys)
    n_keys = sum(int(m.sum()) for m in is_key.values())
    print(
        f"\n== {label}: {len(times)} animation(s), {n_keys} key times + {sum(len(t) for t in times.values()) - n_keys}"
        f" midpoints, {len(original.node_keys)} nodes, scene extent {extent_m(original):.3g} m"
    )
    reference = three_positions(src, times, work)
    stem = "".join(ch if ch.isalnum() else "_" for ch in label.split(" ")[0])
    dest = {t: work / f"{stem}.{t}.glb" for t in ("kf", "kfm", "gp0", "gpc", "gt", "gtm")}
    jobs = [
        ("original", src, None),
        ("kfusd", dest["kf"], lambda: kfusd_run(src, dest["kf"], WEB_BOUND_M, False)),
        ("kfusd --meshopt", dest["kfm"], lambda: kfusd_run(src, dest["kfm"], WEB_BOUND_M, True)),
        ("gltfpack -af 0", dest["gp0"], lambda: gltfpack(src, dest["gp0"], "-af", "0")),
        ("gltfpack -af 0 -c", dest["gpc"], lambda: gltfpack(src, dest["gpc"], "-af", "0", "-c")),
        ("gltf-transform resample", dest["gt"], lambda: gltf_transform_resample(src, dest["gt"])),
        ("gltf-transform resample+meshopt", dest["gtm"], lambda: _gt_meshopt(dest["gt"], dest["gtm"])),
    ]
    rows: dict[str, WebRow] = {}
    for name, path, job in jobs:
        row = WebRow(name, path)
        rows[name] = row
        try:
            if job is not None:
                r = job()
                if isinstance(r, Run) and not r.ok:
                    raise RuntimeError(r.failure())
                row.note = r if isinstance(r, str) else ""
            measure_row(row, reference, times, is_key, work)
        except Exception as e:  # a tool failing is a finding, not a crash of the bench
            row.path, row.note = None, f"failed: {type(e).__name__}: {str(e)[:120]}"
    errors = validator_errors([r.path for r in rows.values() if r.path is not None])
    for r in rows.values():
        if r.path is not None:
            r.validator_errors = errors.get(r.path)
    print_web_rows(list(rows.values()))
    print_parts(rows)
    verdicts = {}
    for kf_name, (meshopt, peers) in KFUSD_ROWS.items():
        verdicts[kf_name] = ratio_against(src, rows[kf_name], [rows[p] for p in peers], meshopt, work, stem, kfusd_run,
                                          reference, times, is_key)  # fmt: skip
    o = rows["original"]
    share = o.anim_bytes / o.file_bytes if o.anim_bytes is not None and o.file_bytes else float("nan")
    return {"file": label, "rows": rows, "verdicts": verdicts, "anim_share": share}


def ratio_against(src, kf: WebRow, peers: list[WebRow], meshopt: bool, work, stem, kfusd_run, reference, times,
                  is_key) -> dict:  # fmt: skip
    """Issue 18's target for one kfusd row: animation bytes (and gzip bytes) over the smallest peer output that
    three.js plays within 1 mm; where no peer is within 1 mm, kfusd again at each peer's own measured error, and
    the worst of those ratios."""
    ok_peers = [p for p in peers if p.anim_bytes is not None and p.within(WEB_BOUND_M)]
    name = kf.tool
    if kf.anim_bytes is None:
        return {"kind": "failed"}
    if ok_peers:
        best = min(ok_peers, key=lambda p: p.anim_bytes)
        best_gz = min(ok_peers, key=lambda p: p.gzip_bytes)
        line = {
            "kind": "1 mm",
            "peer": best.tool,
            "ratio": kf.anim_bytes / best.anim_bytes,
            "gzip_peer": best_gz.tool,
            "gzip_ratio": kf.gzip_bytes / best_gz.gzip_bytes,
            "kf_within": kf.within(WEB_BOUND_M),
            "kf_valid": kf.validator_errors == 0,
        }
        print(
            f"  {name}: animation bytes / smallest peer within 1 mm ({best.tool}) = {line['ratio']:.3f}; gzip / "
            f"smallest within 1 mm ({best_gz.tool}) = {line['gzip_ratio']:.3f}; kfusd within 1 mm (+5% mid): "
            f"{'yes' if line['kf_within'] else 'NO'}; target <= 0.5: {'met' if line['ratio'] <= 0.5 else 'NOT met'}"
        )
        return line
    worst = None
    for p in peers:
        if p.anim_bytes is None or not math.isfinite(p.error_m):
            continue
        e = p.error_m
        row = WebRow(f"{name} @{p.tool}", work / f"{stem}.at.{len(p.tool)}.{int(meshopt)}.glb")
        try:
            row.note = kfusd_run(src, row.path, e, meshopt)
            measure_row(row, reference, times, is_key, work)
        except Exception as ex:  # noqa: BLE001
            print(f"  {name} at {p.tool}'s error {e * 1e3:.4f} mm: failed: {type(ex).__name__}: {str(ex)[:120]}")
            continue
        r, g = row.anim_bytes / p.anim_bytes, row.gzip_bytes / p.gzip_bytes
        print(
            f"  {name} --max-error {e * 1e3:.4f}mm ({p.tool}'s three.js error): anim B {row.anim_bytes} vs "
            f"{p.anim_bytes} = {r:.3f}, gzip {row.gzip_bytes} vs {p.gzip_bytes} = {g:.3f}, three.js keys / mid "
            f"{fmt(row.key_mm, 4)} / {fmt(row.mid_mm, 4)} mm (within: {'yes' if row.within(e) else 'NO'})"
        )
        if worst is None or r > worst["ratio"]:
            worst = {"kind": "peer's error", "peer": p.tool, "ratio": r, "gzip_peer": p.tool, "gzip_ratio": g,
                     "kf_within": row.within(e), "kf_valid": None, "at_mm": e * 1e3}  # fmt: skip
    if worst is None:
        return {"kind": "failed"}
    print(f"  {name}: no peer within 1 mm; worst ratio at a peer's own error: {worst['ratio']:.3f} "
          f"({worst['peer']}); target <= 0.5: {'met' if worst['ratio'] <= 0.5 else 'NOT met'}")  # fmt: skip
    return worst


def print_web_rows(rows: list[WebRow]) -> None:
    print(
        f"  {'tool':<32} {'anim B':>9} {'file B':>10} {'gzip -9 B':>10} {'valid. err':>10} {'keys mm':>9} "
        f"{'mid mm':>9} {'reported':>9}  notes"
    )
    for r in rows:
        if r.anim_bytes is None:
            print(f"  {r.tool:<32} {r.note}")
            continue
        print(
            f"  {r.tool:<32} {r.anim_bytes:>9} {r.file_bytes:>10} {r.gzip_bytes:>10} "
            f"{'-' if r.validator_errors is None else r.validator_errors:>10} {fmt(r.key_mm, 4):>9} "
            f"{fmt(r.mid_mm, 4):>9} {fmt(r.reported_mm, 4):>9}  {r.note}"
        )


BREAKDOWN_ROWS = ("kfusd", "gltfpack -af 0", "gltf-transform resample")
"""Uncompressed outputs whose animation data :func:`print_parts` breaks down."""
WHAT_IF_BITS = (14, 12)
"""SHORT rotation bits of the deflate what-if printed for kfusd's default output (the bound NOT checked)."""


def print_parts(rows: dict[str, WebRow]) -> None:
    """Per uncompressed output, where its animation bytes go (:func:`common.animation_parts`: accessors, keys,
    bytes, deflated bytes per times / channel kind and component type), and for kfusd's default output what its
    SHORT rotations would deflate to at fewer bits."""
    from common import animation_parts

    for name in BREAKDOWN_ROWS:
        row = rows.get(name)
        if row is None or row.path is None:
            continue
        parts = animation_parts(row.path)
        text = ", ".join(f"{k} x{n} {c} keys {b}/{z} B" for k, (n, c, b, z) in parts.items())
        print(f"  parts {name:<26} (accessors, keys, bytes/deflated): {text}")
        if name == "kfusd" and "rotation SHORT" in parts:
            what = [f"{bits} bits {animation_parts(row.path, bits)['rotation SHORT'][3]}" for bits in WHAT_IF_BITS]
            print(
                f"    what-if, SHORT rotations deflated at 16 bits {parts['rotation SHORT'][3]} B, "
                + ", ".join(what)
                + " B (rounded; the bound NOT checked)"
            )


def _gt_meshopt(src: Path, dest: Path) -> Run:
    from common import GLTF_TRANSFORM, run

    return run([GLTF_TRANSFORM, "meshopt", src, dest])


def web_main(inputs: list[tuple[Path, str]], work: Path) -> None:
    kfusd_run = kfusd_cli
    print("issue 18: bytes a web page downloads beside the error three.js shows")
    print("  versions: " + ", ".join(f"{k} {v}" for k, v in tool_versions().items()))
    print(f"  kfusd: python -m kfusd compress IN -o OUT --max-error 1mm [--meshopt]; load at start: "
          f"{os.getloadavg()[0]:.1f} (2 cores, shared)")  # fmt: skip
    start = time.monotonic()
    results = [web_file(src, label, work, kfusd_run) for src, label in inputs]
    print("\n== summary, issue 18 (animation bytes; ratio = kfusd / smallest peer three.js plays within 1 mm, or kfusd "
          "at the peer's own error where none is)")  # fmt: skip
    print(
        f"  {'file':<34} {'kfusd row':<16} {'anim B':>9} {'keys/mid mm':>15} {'val':>4} {'vs':<32} {'ratio':>6} "
        f"{'gzip ratio':>10} {'anim share':>10} {'rep>=3js':>8}  target <= 0.5 (bytes; gzip where animation is most "
        "of the file)"
    )
    for res in results:
        for kf_name, v in res["verdicts"].items():
            r = res["rows"][kf_name]
            if v.get("kind") == "failed" or r.anim_bytes is None:
                print(f"  {res['file'][:34]:<34} {kf_name:<16} failed")
                continue
            vs = v["peer"] + (f" @{v['at_mm']:.3g}mm" if "at_mm" in v else "")
            err = f"{fmt(r.key_mm, 3)}/{fmt(r.mid_mm, 3)}"
            share = res["anim_share"]
            target = "met" if v["ratio"] <= 0.5 else "NOT met"
            if share > 0.5:
                target += "; gzip " + ("met" if v["gzip_ratio"] <= 0.5 else "NOT met")
            honest = "-" if r.reported_mm is None else ("yes" if r.reported_mm >= r.key_mm else "NO")
            print(
                f"  {res['file'][:34]:<34} {kf_name:<16} {r.anim_bytes:>9} {err:>15} {r.validator_errors!s:>4} "
                f"{vs[:32]:<32} {v['ratio']:>6.3f} {v['gzip_ratio']:>10.3f} {share:>10.2f} {honest:>8}  {target}"
            )
    print(
        "  anim share: the original's animation bytes / file bytes; rep>=3js: kfusd's reported error is at least "
        "what three.js shows at the key times"
    )
    print(f"  {time.monotonic() - start:.0f} s wall; load at end: {os.getloadavg()[0]:.1f}")


WEB_FILES = ("CesiumMan.glb", "Fox.glb", "RiggedFigure.glb")
WEB_CMU = ("cmu_01_01", "cmu_01_03", "cmu_131_01", "cmu_131_03", "cmu_60_12_scaled")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="names (stems) of the files to run, e.g. CesiumMan cmu_01_03")
    parser.add_argument("--keys", action="store_true", help="issue 5's tables (keys at equal error) instead")
    parser.add_argument("--repeat", type=int, default=1, help="with --keys: runs per tool; the fastest is shown")
    parser.add_argument("--keep-outputs", type=Path, help="folder to keep every tool's output in")
    parser.add_argument("--smooth-frames", type=int, default=20_000, help="frames of the baked walk (120 fps)")
    args = parser.parse_args(argv)
    if not node_tools_present():
        print("node tools missing: run `bash scripts/setup-node.sh`", file=sys.stderr)
        return 1
    have_kfusd = reducer_present()
    if not have_kfusd:
        print("kfusd.reduce is not present yet: kfusd rows are skipped", file=sys.stderr)
    work_dir = tempfile.mkdtemp(prefix="kfusd-peers-")
    work = Path(work_dir)
    wanted = (lambda stem: stem in args.only) if args.only else (lambda stem: True)
    try:
        if args.keys:
            inputs: list[tuple[Path, str]] = [(p, str(p.relative_to(CORPUS / "gltf"))) for p in corpus_files()]
            clips = CMU_CLIPS
        else:
            inputs = [(CORPUS / "gltf" / n, n) for n in WEB_FILES if (CORPUS / "gltf" / n).exists()]
            clips = WEB_CMU
        inputs = [(p, label) for p, label in inputs if wanted(p.stem)]
        for name in clips:
            bvh = CORPUS / "bvh" / f"{name}.bvh"
            if bvh.exists() and wanted(name):
                dest = work / f"{name}.glb"
                convert(bvh, dest)
                inputs.append((dest, f"{name}.glb (kfusd convert)"))
        if not args.keys and wanted("smooth_walk"):
            from smooth_clip import build

            dest = work / "smooth_walk.glb"
            build(CORPUS / "gltf" / "CesiumMan.glb", dest, args.smooth_frames)
            inputs.append((dest, f"smooth_walk.glb (CesiumMan, 120 fps, {args.smooth_frames} frames)"))
        if not args.keys:
            web_main(inputs, work)
        else:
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
