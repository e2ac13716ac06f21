"""Speed of ``kfusd compress`` against ``gltf-transform resample`` on long glTF clips (issues 5 and 17), in one run.

``--clip cmu`` (default):

Builds one long 120 fps clip by concatenating CMU 01_01, 01_03, 131_01 and 131_03 (9,359 frames; same 38-node
hierarchy with 31 animated joints; subject 131 has other joint names and bone lengths, so the first clip's
skeleton is used with every clip's rotations and root translation, matched by joint index) and repeating it
until it is long enough. Prefixes of 1,000 ... 20,000 frames are written as .glb by kfusd's converter. For each,
both CLIs run as whole processes, ``--repeat`` times each, alternating tools: wall seconds, CPU seconds and peak
RSS (GNU time), kfusd's own in-process seconds (its report), keys kept and the 1-minute load average as the run
ended (the machine may be shared). Medians are compared. Figures are
printed, never asserted.

    python bench/peer_speed.py [--frames 1000 2000 5000 10000 20000] [--repeat 3] [--max-error 1mm]

``--clip smooth`` / ``--clip noisy`` (issue 17): a synthetic 27-joint rig (:func:`synthetic_clip`), 120 fps,
every channel keyed at every frame as most exporters write them: a rotation per joint (sums of slow sines
about slowly turning axes; ``noisy`` adds 0.002 quaternion-component noise), a translation per joint (the root
moves, ``noisy`` adds 0.5 mm noise; the others hold their rest offset), and a unit scale track per joint. Written
bones-only (no mesh), so ``--max-error`` bounds the joints and their virtual points.

    python bench/peer_speed.py --clip smooth noisy --frames 20000 --repeat 3           # the issue 17 ratios
    python bench/peer_speed.py --clip smooth --frames 1000 3000 10000 30000 100000 --repeat 1   # growth table
    python bench/peer_speed.py --clip smooth --frames 20000 --repeat 1 --compile       # + cold/warm numba cache

``--threads N`` runs kfusd with ``KFUSD_THREADS=N`` (1: the serial path; default every core, at most 4: the reach
scan, the metric's chunks of times and the verifier's tracks run on threads, :mod:`kfusd.threads`).

``--compile`` first runs kfusd once with an empty ``NUMBA_CACHE_DIR`` (cold: the kernels compile) and once more
with that cache filled (warm), and prints both; ``--imports`` prints the whole-process time of
``python -c "import kfusd.cli"``, of ``import kfusd.cli, kfusd.reduce.kernels`` and of those plus one call of a
cached kernel (the part of kfusd's wall time that is interpreter start-up, imports and numba's start; ``--clip``
with no name prints only these).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import (  # noqa: E402
    CORPUS,
    GltfFile,
    Run,
    compare,
    gltf_transform_resample,
    kfusd_compress,
    kfusd_env,
    kfusd_report_seconds,
    node_tools_present,
    reducer_present,
    run,
)

from kfusd.convert import write_gltf  # noqa: E402
from kfusd.io.bvh import read_bvh  # noqa: E402
from kfusd.model import Clip, Joint, Kind, Skeleton, Track  # noqa: E402
from kfusd.units import parse_length_m as parse_length  # noqa: E402

CLIPS = ("cmu_01_01", "cmu_01_03", "cmu_131_01", "cmu_131_03")
FPS = 120.0


def long_clip(frames: int) -> tuple[Clip, str]:
    """``frames`` frames of the concatenated CMU clips at 120 fps, and a line describing what was built."""
    sources = [read_bvh(CORPUS / "bvh" / f"{name}.bvh").clips[0] for name in CLIPS]
    base = sources[0]
    parents = list(base.skeleton.parents)
    for name, clip in zip(CLIPS, sources, strict=True):
        if list(clip.skeleton.parents) != parents or len(clip.tracks) != len(base.tracks):
            raise SystemExit(f"{name}: not the same hierarchy as {CLIPS[0]}; cannot concatenate")
        if clip.frame_rate != FPS:
            raise SystemExit(f"{name}: {clip.frame_rate} fps, expected {FPS}")
        for a, b in zip(base.tracks, clip.tracks, strict=True):
            if (a.joint, a.kind) != (b.joint, b.kind) or len(b.times) != len(clip.sample_times()):
                raise SystemExit(f"{name}: track {b.id} does not line up with {a.id}")
    one_pass = sum(len(c.sample_times()) for c in sources)
    repeats = -(-frames // one_pass)
    tracks = []
    for i, track in enumerate(base.tracks):
        values = np.concatenate([c.tracks[i].values for c in sources] * repeats)[:frames]
        tracks.append(track.with_keys(np.arange(frames) / FPS, values))
    clip = Clip(f"cmu_concat_{frames}", base.skeleton, tracks, frame_rate=FPS)
    names = " + ".join(c.removeprefix("cmu_") for c in CLIPS)
    note = f"{names} = {one_pass} frames at {FPS:g} fps, x{repeats} repeats, first {frames} frames"
    return clip, note


SYNTHETIC_JOINTS = 27


def synthetic_clip(frames: int, noisy: bool, joints: int = SYNTHETIC_JOINTS, seed: int = 0) -> tuple[Clip, str]:
    """A ``joints``-joint rig at 120 fps with every channel keyed at every frame (module docstring), and a line
    describing it. Deterministic for a seed."""
    rng = np.random.default_rng(seed)
    parents = [-1] + [(i - 1) // 2 if i < 7 else i - 3 for i in range(1, joints)]
    skeleton = Skeleton(
        [Joint(f"j{i}", p, translation=np.array([0.0, 0.1 if i else 1.0, 0.0])) for i, p in enumerate(parents)]
    )
    t = np.arange(frames) / FPS
    tracks = []
    for i, joint in enumerate(skeleton.joints):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        f = rng.uniform(0.1, 0.6, size=3)
        ph = rng.uniform(0.0, 2.0 * np.pi, size=3)
        angle = 0.4 * np.sin(2 * np.pi * f[0] * t + ph[0]) + 0.2 * np.sin(2 * np.pi * f[1] * t + ph[1])
        ax = np.stack(
            [axis[0] + 0.3 * np.sin(2 * np.pi * f[2] * t + ph[2]), np.full(frames, axis[1]), np.full(frames, axis[2])],
            1,
        )
        ax /= np.linalg.norm(ax, axis=1, keepdims=True)
        q = np.concatenate([ax * np.sin(angle / 2)[:, None], np.cos(angle / 2)[:, None]], axis=1)
        if noisy:
            q = q + rng.normal(scale=0.002, size=q.shape)
            q /= np.linalg.norm(q, axis=1, keepdims=True)
        tr = np.tile(joint.translation, (frames, 1))
        if i == 0:
            tr = tr + np.stack([0.5 * np.sin(0.3 * t), 0.02 * np.sin(2.0 * t), 0.5 * t], axis=1)
            if noisy:
                tr = tr + rng.normal(scale=0.0005, size=tr.shape)
        tracks.append(Track(f"j{i}.rotation", i, Kind.ROTATION, t, q))
        tracks.append(Track(f"j{i}.translation", i, Kind.TRANSLATION, t, tr))
        tracks.append(Track(f"j{i}.scale", i, Kind.SCALE, t, np.ones((frames, 3))))
    kind = "noisy" if noisy else "smooth"
    note = f"synthetic {kind} rig, {joints} joints, {frames} frames at {FPS:g} fps"
    note += ", rotation + translation + unit scale keyed at every frame"
    return Clip(f"synthetic_{kind}_{frames}", skeleton, tracks, frame_rate=FPS), note


def kfusd_cold_warm(src: Path, dest: Path, max_error_m: float, cache: Path) -> tuple[Run, Run]:
    """kfusd once with an empty numba cache (``NUMBA_CACHE_DIR=cache``: every kernel compiles), then once with
    it filled: the first run on a machine, and every later one."""
    shutil.rmtree(cache, ignore_errors=True)
    env = kfusd_env()
    env["NUMBA_CACHE_DIR"] = str(cache)
    argv = [sys.executable, "-m", "kfusd", "compress", src, "-o", dest, "--no-config", "-q", "--max-error"]
    argv.append(f"{max_error_m!r}m")
    return run(argv, env=env), run(argv, env=env)


FIRST_KERNEL = (
    "import kfusd.cli, kfusd.reduce.kernels, numpy as np; from kfusd.kinematics import world_transforms; "
    "world_transforms(np.array([-1]), np.zeros((1, 1, 3)), np.array([[[0, 0, 0, 1.0]]]), np.ones((1, 1, 3)))"
)
"""Start-up to the first compiled kernel run: numba loads llvmlite and the kernel from its cache (no compile)."""


def import_seconds(repeat: int) -> list[tuple[str, float, float, float]]:
    """Median whole-process wall seconds, CPU seconds and peak MiB of a bare interpreter, of importing what
    ``kfusd compress`` needs and of its first kernel call."""
    out = []
    for label, code in (
        ("python -c pass", "pass"),
        ("import kfusd.cli", "import kfusd.cli"),
        ("import kfusd.cli + kernels", "import kfusd.cli, kfusd.reduce.kernels"),
        ("+ one cached kernel call", FIRST_KERNEL),
    ):
        runs = [run([sys.executable, "-c", code], env=kfusd_env()) for _ in range(repeat)]
        out.append(
            (
                label,
                statistics.median(r.seconds for r in runs),
                statistics.median(r.cpu_seconds for r in runs),
                statistics.median(r.peak_mib for r in runs),
            )
        )
    return out


def keys_of(path: Path) -> int:
    """Keys stored: sum of sampler input counts over every channel."""
    return sum(ch.keys for anim in GltfFile.load(path).animations for ch in anim.channels)


def row(label: str, frames: int, r: Run, keys: int | None, inner: float | None = None) -> str:
    status = "" if r.ok else f"  FAILED {r.failure()}"
    keys_s = "-" if keys is None else f"{keys}"
    inner_s = "-" if inner is None else f"{inner:.2f}"
    return (
        f"  {label:<24} {frames:>7} {r.seconds:>9.2f} {r.cpu_seconds:>8.2f} {inner_s:>8} {r.peak_mib:>9.0f} "
        f"{keys_s:>9} {_load():>6}{status}"
    )


def _load() -> str:
    """The 1-minute load average when a run ends (the machine is shared: wall times depend on it)."""
    try:
        return f"{os.getloadavg()[0]:.1f}"
    except OSError:
        return "-"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="*", default=[1000, 2000, 5000, 10000, 20000])
    parser.add_argument("--repeat", type=int, default=3, help="runs per tool and size, alternating tools")
    parser.add_argument("--max-error", default="1mm", help="kfusd --max-error (default 1mm)")
    parser.add_argument("--clip", nargs="*", choices=["cmu", "smooth", "noisy"], default=["cmu"])
    parser.add_argument("--compile", action="store_true", help="also time kfusd with a cold and a warm numba cache")
    parser.add_argument("--imports", action="store_true", help="also time interpreter start-up and imports")
    parser.add_argument(
        "--threads", type=int, default=None, help="KFUSD_THREADS for kfusd (1: serial; default: every core)"
    )
    args = parser.parse_args(argv)
    if args.threads is not None:
        os.environ["KFUSD_THREADS"] = str(args.threads)  # kfusd_env() passes the environment on
    status = 0
    for which in args.clip:
        status |= measure(which, args)
    if args.imports:
        print("\n  start-up (whole process, median of 5):")
        for label, seconds, cpu_seconds, mib in import_seconds(5):
            print(f"    {label:<28} {seconds:.2f} s wall {cpu_seconds:.2f} s CPU {mib:.0f} MiB (load {_load()})")
    return status


def measure(which: str, args: argparse.Namespace) -> int:
    """The tables for one clip family (see the module docstring)."""
    if not node_tools_present():
        print("node tools missing: run `bash scripts/setup-node.sh`", file=sys.stderr)
        return 1
    if not reducer_present():
        print("kfusd.reduce is not present yet: nothing to time", file=sys.stderr)
        return 1
    max_error_m = parse_length(args.max_error)
    sizes = sorted(set(args.frames))
    folder = tempfile.mkdtemp(prefix="kfusd-speed-")
    work = Path(folder)
    try:
        clip, note = long_clip(max(sizes)) if which == "cmu" else synthetic_clip(max(sizes), which == "noisy")
        animated = len({t.joint for t in clip.tracks})
        print(f"input: {note}; {len(clip.skeleton)} nodes, {animated} animated joints, {len(clip.tracks)} channels")
        print(f"kfusd: compress --max-error {args.max_error}; gltf-transform: resample (tolerance 1e-4)")
        files = {}
        for n in sizes:
            dest = work / f"concat_{n}.glb"
            write_gltf(clip.with_tracks([t.subset(np.arange(n)) for t in clip.tracks]), dest, with_mesh=which == "cmu")
            files[n] = dest
        print(
            f"\n  {'tool':<24} {'frames':>7} {'wall s':>9} {'cpu s':>8} {'inner s':>8} {'peak MiB':>9} {'keys':>9} "
            f"{'load':>6}"
        )
        curve: dict[str, dict[int, list[float]]] = {"kfusd": {}, "gltf-transform": {}}
        cpu: dict[str, dict[int, list[float]]] = {"kfusd": {}, "gltf-transform": {}}
        peak: dict[str, dict[int, list[float]]] = {"kfusd": {}, "gltf-transform": {}}
        largest = sizes[-1]
        errors: dict[str, float] = {}
        for n in sizes:
            src = files[n]
            keys_in = keys_of(src)
            blank = ""
            print(
                f"  {'original':<24} {n:>7} {blank:>9} {blank:>8} {blank:>8} {blank:>9} {keys_in:>9}   "
                f"({src.stat().st_size:,} bytes)"
            )
            runs = args.repeat
            for i in range(runs):
                order = ("kfusd", "gltf-transform") if i % 2 == 0 else ("gltf-transform", "kfusd")
                for tool in order:
                    out = work / f"concat_{n}.{'kf' if tool == 'kfusd' else 'gt'}.glb"
                    r = kfusd_compress(src, out, max_error_m) if tool == "kfusd" else gltf_transform_resample(src, out)
                    keys = keys_of(out) if r.ok and out.exists() else None
                    inner = kfusd_report_seconds(out) if tool == "kfusd" and r.ok else None
                    label = f"{tool} (run {i + 1})" if runs > 1 else tool
                    print(row(label, n, r, keys, inner), flush=True)
                    if r.ok:
                        curve[tool].setdefault(n, []).append(r.seconds)
                        cpu[tool].setdefault(n, []).append(r.cpu_seconds)
                        peak[tool].setdefault(n, []).append(r.peak_mib)
        original = GltfFile.load(files[largest])
        for tool, tag in (("kfusd", "kf"), ("gltf-transform", "gt")):
            out = work / f"concat_{largest}.{tag}.glb"
            if out.exists():
                errors[tool] = compare(original, GltfFile.load(out)).position_max_m * 1e3
        print(f"\n  max world-space error at {largest} frames (joints + virtual points, every original frame):")
        for tool, mm in errors.items():
            print(f"    {tool:<16} {mm:.4f} mm")
        print("\n  time curve (medians; wall and CPU seconds, per 1,000 frames, peak MiB):")
        print(
            f"  {'frames':>7} {'kfusd s':>8} {'cpu':>6} {'per 1k':>7} {'MiB':>5} {'GT s':>6} {'cpu':>6} {'per 1k':>7} "
            f"{'MiB':>5} {'kfusd/GT':>9}"
        )

        def med(table: dict[str, dict[int, list[float]]], tool: str, n: int) -> float:
            return statistics.median(table[tool].get(n, [float("nan")]))

        for n in sizes:
            k, g = med(curve, "kfusd", n), med(curve, "gltf-transform", n)
            print(
                f"  {n:>7} {k:>8.2f} {med(cpu, 'kfusd', n):>6.2f} {k / n * 1e3:>7.3f} {med(peak, 'kfusd', n):>5.0f} "
                f"{g:>6.2f} {med(cpu, 'gltf-transform', n):>6.2f} {g / n * 1e3:>7.3f} "
                f"{med(peak, 'gltf-transform', n):>5.0f} {k / g:>9.2f}"
            )
        for label, table in (("wall", curve), ("CPU", cpu)):
            points = [(n, statistics.median(table["kfusd"][n])) for n in sizes if n in table["kfusd"]]
            if len(points) < 2:
                continue
            (n0, s0), (n1, s1) = points[0], points[-1]
            slope = float(np.polyfit(np.log([n for n, _ in points]), np.log([t for _, t in points]), 1)[0])
            line = f"  kfusd {label}: {s1 / s0:.2f}x the time for {n1 / n0:.0f}x the frames; log-log slope {slope:.2f}"
            if len(points) >= 3:
                big = points[-3:]
                slope_big = float(np.polyfit(np.log([n for n, _ in big]), np.log([t for _, t in big]), 1)[0])
                line += f", {slope_big:.2f} over the {len(big)} largest sizes"
            print(line + " (1.0 = linear; process start-up is a constant part)")
        kf, gt = curve["kfusd"].get(largest), curve["gltf-transform"].get(largest)
        if kf and gt:
            verdict = "met" if statistics.median(kf) <= statistics.median(gt) else "NOT met"
            print(
                f"\n  issue 5 at {largest} frames: kfusd median {statistics.median(kf):.2f} s wall "
                f"({med(cpu, 'kfusd', largest):.2f} s CPU, {med(peak, 'kfusd', largest):.0f} MiB) vs gltf-transform "
                f"{statistics.median(gt):.2f} s wall ({med(cpu, 'gltf-transform', largest):.2f} s CPU, "
                f"{med(peak, 'gltf-transform', largest):.0f} MiB)"
            )
            print(
                f"  wall runs: kfusd {', '.join(f'{s:.2f}' for s in kf)}; gltf-transform "
                f"{', '.join(f'{s:.2f}' for s in gt)}; target kfusd <= gltf-transform: {verdict}"
            )
            wall_ratio = statistics.median(kf) / statistics.median(gt)
            rss_ratio = med(peak, "kfusd", largest) / med(peak, "gltf-transform", largest)
            cpu_ratio = med(cpu, "kfusd", largest) / med(cpu, "gltf-transform", largest)
            print(
                f"  issue 17 ({which}, {largest} frames): CPU ratio {cpu_ratio:.2f}x (fair on a loaded machine); "
                f"wall ratio {wall_ratio:.2f}x (target <= 1.0x: "
                f"{'met' if wall_ratio <= 1.0 else 'NOT met'}), peak RSS ratio {rss_ratio:.2f}x (target <= 1.5x: "
                f"{'met' if rss_ratio <= 1.5 else 'NOT met'})"
            )
        if args.compile:
            cold, warm = kfusd_cold_warm(files[largest], work / "compile.glb", max_error_m, work / "numba-cache")
            print(
                f"\n  numba cache at {largest} frames: cold (empty NUMBA_CACHE_DIR, kernels compile) "
                f"{cold.seconds:.2f} s wall, {cold.cpu_seconds:.2f} s CPU, {cold.peak_mib:.0f} MiB; "
                f"warm {warm.seconds:.2f} s wall, {warm.cpu_seconds:.2f} s CPU, {warm.peak_mib:.0f} MiB; "
                f"compile cost {cold.seconds - warm.seconds:.2f} s wall, "
                f"{cold.cpu_seconds - warm.cpu_seconds:.2f} s CPU"
            )
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
