"""Beyond subsets, measured: does refitting key values, or a cubic (Hermite) output, give fewer keys or bytes
than keeping a subset of the original samples, at the same verified world-space error?

Variants, each searched by reduce_bounded until the result verifies within the bound (every original sample
time, joints and virtual points, format-true playback after float32 storage):

- ``subset``: LINEAR, a subset of the original samples (kfusd's default).
- ``subset+refit``: the same key times search with key values refit to the samples (``refit=True``).
- ``cubic``: the clip turned into CUBICSPLINE with finite-difference tangents (exact at every sample), then a
  subset with its stored tangents (Hermite over the longer segments). glTF only: USD cannot store cubic arrays.
- ``cubic+refit``: as ``cubic``, with values and in/out tangents refit to the samples.

Bytes are what a glTF file stores per track: float32 times (4 B a key, one input accessor per sampler) plus
float32 outputs (C values a key for LINEAR, 3 C for CUBICSPLINE: in-tangent, value, out-tangent).

    python bench/core_refit.py [--max-error 1mm] [--clips cmu_131_03 ...]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kfusd.io.bvh import read_bvh  # noqa: E402
from kfusd.metric import measure  # noqa: E402
from kfusd.model import Clip, Interpolation  # noqa: E402
from kfusd.reduce import reduce_bounded  # noqa: E402
from kfusd.reduce.refit import to_cubic  # noqa: E402
from kfusd.units import parse_length_m as parse_length  # noqa: E402

CORPUS = Path(os.environ.get("KFUSD_CORPUS", ROOT.parent / "shared" / "corpus"))
CMU = ["cmu_01_01", "cmu_01_03", "cmu_131_01", "cmu_131_03", "cmu_60_12_scaled"]


def gltf_bytes(c: Clip) -> int:
    total = 0
    for t in c.tracks:
        per_key = t.components * (3 if t.interpolation == Interpolation.CUBICSPLINE else 1)
        total += t.keys * 4 * (1 + per_key)
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-error", default="1mm")
    ap.add_argument("--clips", nargs="+", default=CMU)
    args = ap.parse_args()
    bound = parse_length(args.max_error)
    print(f"bound {bound * 1e3:g} mm; errors re-measured against the original LINEAR clip\n")
    print("| clip | variant | keys | glTF bytes | vs subset keys | vs subset bytes | max error mm | s |")
    print("|---|---|---|---|---|---|---|---|")
    totals: dict[str, list[int]] = {}
    for stem in args.clips:
        original = read_bvh(CORPUS / "bvh" / f"{stem}.bvh").clips[0]
        cubic = original.with_tracks([to_cubic(t) for t in original.tracks])
        base = None
        for name, src, refit in (
            ("subset", original, False),
            ("subset+refit", original, True),
            ("cubic", cubic, False),
            ("cubic+refit", cubic, True),
        ):
            t0 = time.perf_counter()
            result = reduce_bounded(src, max_error_m=bound, refit=refit)
            seconds = time.perf_counter() - t0
            err = measure(original, result.clip).position_max_m
            keys, size = result.clip.keys, gltf_bytes(result.clip)
            if base is None:
                base = (keys, size)
            totals.setdefault(name, [0, 0])
            totals[name][0] += keys
            totals[name][1] += size
            print(
                f"| {stem} | {name} | {keys} | {size} | {keys / base[0]:.3f} | {size / base[1]:.3f} | "
                f"{err * 1e3:.3f} | {seconds:.1f} |"
            )
    k0, b0 = totals["subset"]
    for name, (k, b) in totals.items():
        print(f"| all | {name} | {k} | {b} | {k / k0:.3f} | {b / b0:.3f} | | |")


if __name__ == "__main__":
    main()
