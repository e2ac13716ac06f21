"""Issue 3 figures: long CMU shots converted to USD (usda and usdc) and compressed with the default method.

Prints, per clip and format: time samples kept per attribute, file bytes before and after, the verified error,
whole-process wall time and peak memory of ``kfusd compress`` (GNU time when present, else getrusage).

    python bench/usd_long_shot.py [--corpus ../shared/corpus] [--max-error 1mm]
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
sys.path.insert(0, str(ROOT))  # run from a checkout without installing
CLIPS = ["cmu_01_03", "cmu_01_01", "cmu_60_12_scaled"]


def _samples(path: Path) -> dict[str, int]:
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(path))
    out = {}
    for prim in stage.Traverse():
        if prim.IsA(UsdSkel.Animation):
            anim = UsdSkel.Animation(prim)
            for name, attr in (
                ("rotations", anim.GetRotationsAttr()),
                ("translations", anim.GetTranslationsAttr()),
                ("scales", anim.GetScalesAttr()),
            ):
                out[name] = attr.GetNumTimeSamples()
    return out


def _run(argv: list[str]) -> tuple[float, float]:
    """Wall seconds and peak RSS (MiB) of a child process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if status != 0:
        raise SystemExit(f"{' '.join(argv)} failed: {proc.stderr.read().decode()[-2000:]}")
    return wall, usage.ru_maxrss / 1024.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--corpus", default=os.environ.get("KFUSD_CORPUS", str(ROOT.parent / "shared" / "corpus")))
    ap.add_argument("--max-error", default="1mm")
    args = ap.parse_args()
    from kfusd.convert import convert

    bvh_dir = Path(args.corpus) / "bvh"
    print(f"kfusd compress --max-error {args.max_error} on CMU clips converted to USD by kfusd convert")
    head = (
        f"{'clip':<18}{'fmt':<6}{'frames':>7}{'joints':>7}  {'samples R/T/S before':>20} {'after':>14}"
        f"{'bytes before':>14}{'bytes after':>13}{'ratio':>7}{'max mm':>8}{'wall s':>8}{'peak MiB':>9}"
    )
    print(head)
    with tempfile.TemporaryDirectory() as tmp:
        for name in CLIPS:
            src = bvh_dir / f"{name}.bvh"
            if not src.exists():
                print(f"{name}: not in the corpus, skipped")
                continue
            for fmt in (".usdc", ".usda"):
                usd = Path(tmp) / f"{name}{fmt}"
                convert(src, usd)
                out = Path(tmp) / f"{name}.kf{fmt}"
                report = Path(tmp) / f"{name}{fmt}.report.json"
                cmd = [sys.executable, "-m", "kfusd", "compress", str(usd), "-o", str(out), "--report", str(report)]
                wall, peak = _run(cmd + ["--max-error", args.max_error, "--quiet"])
                rep = json.loads(report.read_text())
                b, a = _samples(usd), _samples(out)
                anim = rep["animations"][0]
                frames = b["rotations"]
                err = rep["summary"]["max_position_error_mm"]
                fb, fa = usd.stat().st_size, out.stat().st_size
                sb = f"{b['rotations']}/{b['translations']}/{b['scales']}"
                sa = f"{a['rotations']}/{a['translations']}/{a['scales']}"
                print(
                    f"{name:<18}{fmt:<6}{frames:>7}{anim['joints']:>7}  {sb:>20} {sa:>14}{fb:>14,}{fa:>13,}"
                    f"{fa / fb:>7.3f}{err:>8.3f}{wall:>8.2f}{peak:>9.0f}"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
