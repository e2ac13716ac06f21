"""Peak memory of a real ``kfusd compress`` per MB of input, for the largest cases of each format (issue 19.4).

Each case runs ``python -m kfusd compress <input> -o <output>`` in its own subprocess; the peak resident set
size is the child's ``ru_maxrss`` from ``os.wait4`` (Linux: KiB). The baseline is the same interpreter running
``kfusd --version`` (imports only), so "above baseline" is what the input costs. Inputs: the largest corpus file
per format and the largest corpus BVH converted by ``kfusd convert`` to every other format (a dense clip: one key
per frame on every joint). ``--hostile`` adds crafted shapes (issue 19): a deep node chain (glb and BVH), a
wide BVH (10,000 sibling joints), many sibling nodes in a glb, many channels on one sampler; sizes by
``--scale`` (1: the sizes of the issue's cases; 0.2 for a quick look).

    python bench/hostile_memory.py [--corpus ../shared/corpus] [--work /tmp/kfusd-memory] [--json out.json]
        [--hostile [--scale 1]]

Timings on a shared machine are noisy; memory is not (within a few MB).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def peak_rss(args: list[str], cwd: Path) -> tuple[int, int]:
    """(exit code, peak RSS in bytes) of ``python -m kfusd <args>`` run in ``cwd``."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "kfusd", *args], cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
        print(f"  {' '.join(args)}: exit {proc.returncode}: {err.strip()[:300]}", file=sys.stderr)
    if proc.stderr:
        proc.stderr.close()
    return proc.returncode, usage.ru_maxrss * 1024


def input_bytes(path: Path) -> int:
    """The input's real data: the file, plus a .gltf's .bin files beside it."""
    total = path.stat().st_size
    if path.suffix == ".gltf":
        total += sum(p.stat().st_size for p in path.parent.glob("*.bin"))
    return total


def cases(corpus: Path, work: Path) -> list[tuple[str, Path]]:
    """(format, input) pairs: the largest corpus file of each format and the largest BVH converted to each."""
    out: list[tuple[str, Path]] = []
    by_format: dict[str, list[Path]] = {}
    for p in corpus.rglob("*"):
        if p.is_file() and p.suffix.lower() in (".glb", ".gltf", ".usda", ".usdc", ".usdz", ".bvh"):
            by_format.setdefault(p.suffix.lower().lstrip("."), []).append(p)
    for fmt, files in sorted(by_format.items()):
        out.append((fmt, max(files, key=input_bytes)))
    bvh = max(by_format.get("bvh", []), key=lambda p: p.stat().st_size, default=None)
    if bvh is not None:
        for suffix in ("glb", "gltf", "usda", "usdc", "usdz"):
            folder = work / f"converted-{suffix}"
            folder.mkdir(parents=True, exist_ok=True)
            dest = folder / f"{bvh.stem}.{suffix}"
            if not dest.exists():
                code, _ = peak_rss(["convert", str(bvh), str(dest)], folder)
                if code != 0:
                    continue
            out.append((f"{suffix} (from {bvh.name})", dest))
    return out


def _glb(doc: dict, blob: bytes) -> bytes:
    import struct

    data = bytes(blob) + b"\0" * (-len(blob) % 4)
    doc["buffers"] = [{"byteLength": len(blob)}]
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(data), 0x004E4942) + data
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def _node_glb(n: int, frames: int, *, chain: bool, shared_sampler: bool = False) -> bytes:
    """n animated nodes under one root (siblings) or in one chain; each its own rotation sampler, or all
    channels on one sampler."""
    import numpy as np

    t = (np.arange(frames) / 24.0).astype("<f4")
    blob = bytearray(t.tobytes())
    views = [{"buffer": 0, "byteOffset": 0, "byteLength": t.nbytes}]
    accessors = [{"bufferView": 0, "componentType": 5126, "count": frames, "type": "SCALAR"}]
    accessors[0] |= {"min": [float(t[0])], "max": [float(t[-1])]}
    samplers, channels = [], []
    for i in range(1 if shared_sampler else n):
        a = 0.02 * np.sin(np.arange(frames) * 0.7 + i)
        q = np.zeros((frames, 4), "<f4")
        q[:, 0], q[:, 3] = np.sin(a / 2), np.cos(a / 2)
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": q.nbytes})
        blob.extend(q.tobytes())
        accessors.append({"bufferView": len(views) - 1, "componentType": 5126, "count": frames, "type": "VEC4"})
        samplers.append({"input": 0, "output": len(accessors) - 1})
    channels = [
        {"sampler": 0 if shared_sampler else i, "target": {"node": i + 1, "path": "rotation"}} for i in range(n)
    ]
    nodes = [{"name": "root", "children": [1] if chain else list(range(1, n + 1))}]
    nodes += [{"name": f"j{i}", "translation": [0.0, 0.02, 0.0]} for i in range(n)]
    if chain:
        for i in range(1, n):
            nodes[i]["children"] = [i + 1]
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": nodes,
        "accessors": accessors,
        "bufferViews": views,
        "animations": [{"name": "crafted", "samplers": samplers, "channels": channels}],
    }
    return _glb(doc, blob)


def _bvh(n: int, frames: int, *, chain: bool) -> str:
    """n joints with three rotation channels in one chain or as siblings of the root."""
    import numpy as np

    lines = [
        "HIERARCHY",
        "ROOT root",
        "{",
        "OFFSET 0 0 0",
        "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ]
    for i in range(n):
        lines += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
        if not chain:
            lines += ["End Site", "{", "OFFSET 0 1 0", "}", "}"]
    if chain:
        lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * n
    lines += ["}", "MOTION", f"Frames: {frames}", "Frame Time: 0.0333333"]
    channels = 6 + 3 * n
    lines += [" ".join(f"{v:.3f}" for v in 5 * np.sin(np.arange(channels) + 0.3 * f)) for f in range(frames)]
    return "\n".join(lines) + "\n"


def hostile_cases(work: Path, scale: float) -> list[tuple[str, Path]]:
    """Crafted inputs (issue 19's shapes), written into ``work/hostile``; sizes times ``scale``."""
    folder = work / "hostile"
    folder.mkdir(parents=True, exist_ok=True)

    def n(count: int) -> int:
        return max(2, int(count * scale))

    made = {
        "glb (deep chain)": ("chain.glb", lambda: _node_glb(n(5000), 4, chain=True)),
        "glb (sibling nodes)": ("siblings.glb", lambda: _node_glb(n(12000), 4, chain=False)),
        "glb (channels on one sampler)": (
            "channels.glb",
            lambda: _node_glb(n(20000), 30, chain=False, shared_sampler=True),
        ),
        "bvh (deep chain)": ("chain.bvh", lambda: _bvh(n(5000), 4, chain=True).encode()),
        "bvh (wide)": ("wide.bvh", lambda: _bvh(n(10000), 5, chain=False).encode()),
    }
    out = []
    for label, (name, build) in made.items():
        path = folder / name
        if not path.exists():
            path.write_bytes(build())
        out.append((label, path))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--corpus", type=Path, default=ROOT.parent / "shared" / "corpus")
    parser.add_argument("--work", type=Path, default=None)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--hostile", action="store_true", help="add the crafted shapes of issue 19")
    parser.add_argument("--scale", type=float, default=1.0, help="size of the crafted shapes (1: the issue's)")
    parser.add_argument("--only-hostile", action="store_true", help="the crafted shapes alone")
    args = parser.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="kfusd-memory-"))
    work.mkdir(parents=True, exist_ok=True)
    _, baseline = peak_rss(["--version"], work)
    rows = []
    print(f"baseline (kfusd --version): {baseline / 1e6:.0f} MB peak RSS")
    columns = "input MB | peak RSS MB | above baseline MB | peak / input MB | above baseline / MB | s | exit"
    print(f"| format | input | {columns} |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    todo = [] if args.only_hostile else cases(args.corpus, work)
    if args.hostile or args.only_hostile:
        todo += hostile_cases(work, args.scale)
    for fmt, path in todo:
        out_dir = work / "out"
        out_dir.mkdir(exist_ok=True)
        suffix = path.suffix if path.suffix != ".bvh" else ".usdc"
        started = time.monotonic()
        code, peak = peak_rss(["compress", str(path), "-o", str(out_dir / f"{path.stem}.kf{suffix}")], out_dir)
        seconds = time.monotonic() - started
        size = input_bytes(path)
        mb = size / 1e6
        row = {
            "format": fmt,
            "input": path.name,
            "input_bytes": size,
            "peak_rss_bytes": peak,
            "baseline_bytes": baseline,
            "exit_code": code,
            "seconds": round(seconds, 1),
        }
        rows.append(row)
        print(
            f"| {fmt} | {path.name} | {mb:.2f} | {peak / 1e6:.0f} | {(peak - baseline) / 1e6:.0f} | "
            f"{peak / size:.0f} | {(peak - baseline) / size:.0f} | {seconds:.0f} | {code} |",
            flush=True,
        )
    if args.json:
        args.json.write_text(json.dumps({"baseline_bytes": baseline, "cases": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
