"""Peak memory of a real ``kfusd compress`` per MB of input, for the largest cases of each format (issue 19.4).

Each case runs ``python -m kfusd compress <input> -o <output>`` in its own subprocess; the peak resident set
size is the child's ``ru_maxrss`` from ``os.wait4`` (Linux: KiB). The baseline is the same interpreter running
``kfusd --version`` (imports only), so "above baseline" is what the input costs. Inputs: the largest corpus file
per format and the largest corpus BVH converted by ``kfusd convert`` to every other format (a dense clip: one key
per frame on every joint).

    python bench/hostile_memory.py [--corpus ../shared/corpus] [--work /tmp/kfusd-memory] [--json out.json]

Timings on a shared machine are noisy; memory is not (within a few MB).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--corpus", type=Path, default=ROOT.parent / "shared" / "corpus")
    parser.add_argument("--work", type=Path, default=None)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="kfusd-memory-"))
    work.mkdir(parents=True, exist_ok=True)
    _, baseline = peak_rss(["--version"], work)
    rows = []
    print(f"baseline (kfusd --version): {baseline / 1e6:.0f} MB peak RSS")
    print("| format | input | input MB | peak RSS MB | above baseline MB | peak / input MB | above baseline / MB |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
    for fmt, path in cases(args.corpus, work):
        out_dir = work / "out"
        out_dir.mkdir(exist_ok=True)
        suffix = path.suffix if path.suffix != ".bvh" else ".usdc"
        code, peak = peak_rss(["compress", str(path), "-o", str(out_dir / f"{path.stem}.kf{suffix}")], out_dir)
        size = input_bytes(path)
        mb = size / 1e6
        row = {
            "format": fmt,
            "input": path.name,
            "input_bytes": size,
            "peak_rss_bytes": peak,
            "baseline_bytes": baseline,
            "exit_code": code,
        }
        rows.append(row)
        print(
            f"| {fmt} | {path.name} | {mb:.2f} | {peak / 1e6:.0f} | {(peak - baseline) / 1e6:.0f} | "
            f"{peak / size:.0f} | {(peak - baseline) / size:.0f} |"
        )
    if args.json:
        args.json.write_text(json.dumps({"baseline_bytes": baseline, "cases": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
