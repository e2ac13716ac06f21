"""Convert every corpus BVH clip to .usdc, .usda and .glb in a temporary folder; print joints, frames, output bytes
and conversion seconds per file: ``convert`` (read BVH + write) and the write alone, each the best of ``--repeat``.

Joints count End Sites (which BVH makes joints without channels); "animated" counts joints with tracks.

    python bench/convert_corpus.py [--corpus ../shared/corpus] [--repeat 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kfusd.convert import convert, write_gltf, write_usd  # noqa: E402
from kfusd.io.bvh import read_bvh  # noqa: E402

FORMATS = (".usdc", ".usda", ".glb")


def _best(repeat: int, run) -> float:
    best = float("inf")
    for _ in range(max(1, repeat)):
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    return best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--corpus", type=Path, default=ROOT.parent / "shared" / "corpus")
    parser.add_argument("--repeat", type=int, default=3, help="runs per conversion; the best time is shown")
    args = parser.parse_args(argv)
    clips = sorted((args.corpus / "bvh").glob("*.bvh"))
    if not clips:
        print(f"no BVH files in {args.corpus / 'bvh'}", file=sys.stderr)
        return 1
    header = f"{'clip':<18} {'joints':>6} {'animated':>8} {'frames':>6}  {'format':<6} {'bytes':>11}"
    print(f"{header} {'convert s':>9} {'write s':>8}")
    with tempfile.TemporaryDirectory(prefix="kfusd-bench-") as folder:
        for src in clips:
            clip = read_bvh(src).clips[0]
            frames = len(clip.sample_times())
            animated = len({t.joint for t in clip.tracks})
            for ext in FORMATS:
                dest = Path(folder) / f"{src.stem}{ext}"
                write = write_gltf if ext == ".glb" else write_usd
                whole = _best(args.repeat, lambda src=src, dest=dest: convert(src, dest))
                alone = _best(args.repeat, lambda write=write, clip=clip, dest=dest: write(clip, dest))
                size = dest.stat().st_size
                row = f"{src.stem:<18} {len(clip.skeleton):>6} {animated:>8} {frames:>6}  {ext:<6} {size:>11,}"
                print(f"{row} {whole:>9.3f} {alone:>8.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
