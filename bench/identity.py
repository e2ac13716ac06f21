"""Identity check of the reduction core: keys, errors and output bytes against figures recorded at a base commit.

For every corpus file (glTF, USD, BVH; ``$KFUSD_CORPUS`` or ``../shared/corpus``) and every file of ``samples/``,
runs kfusd's Python API in this process with EXPLICIT options (so that a changed default does not show up as a
changed result):

- ``bounded``: ``--max-error 1mm --virtual-distance 10cm`` (weights 0.001, no rotation cap, no refit);
- ``keep``: the bounded method with ``--keep 0.3``;
- ``paper``: the paper method at its threshold 0.13;
- ``web``: the bounded method as a user runs it by default, made explicit: the bound on the mesh vertices a viewer
  sees (``--bound mesh``) and quantized glTF storage (``--quantize``), 1 mm / 10 cm;
- ``meshopt``: ``web`` with ``--meshopt`` (glTF outputs only: for USD inputs it writes what ``web`` writes).

The first three runs keep the options abb0e7d had (joint bound, no quantization), so they follow the core; ``web``
and ``meshopt`` follow the default glTF storage and the mesh bound.

glTF and USD files are written in their own format, BVH files to .glb and to .usda. Recorded per file and run:
keys before/after per clip, the max position error (m) and max weight error per clip, and the sha256 of every
file written.

    python bench/identity.py                    # run, print the figures and the wall time
    python bench/identity.py --check            # run and compare with the baseline (RECORD)
    python bench/identity.py --record           # run and (re)write the baseline
    python bench/identity.py --only CesiumMan   # files whose name contains a word
    python bench/identity.py --check --baseline other.json   # compare with another recorded file

The baseline, ``bench/identity_<commit>.json``, holds the figures of one commit of main (:data:`RECORD`); how and
when to re-record it is in ``bench/README.md``.

Keys and bytes must be equal; errors are compared exactly and any difference is printed (a difference below 1e-12
relative is reported as rounding, not as a failure). Exit 1 on any failure.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CORPUS = Path(os.environ.get("KFUSD_CORPUS", ROOT.parent / "shared" / "corpus"))
RECORD = Path(__file__).with_name("identity_c0f059a.json")
"""The baseline: figures recorded at main c0f059a (session 7's merged work) (``python bench/identity.py --record``)."""
SUFFIXES = (".glb", ".gltf", ".usda", ".usdc", ".usdz", ".usd", ".bvh")
ERROR_RTOL = 1e-12
"""Relative difference of an error figure reported as rounding rather than as a failure."""

JOINT_BOUND_RAW: dict[str, Any] = {
    "max_error_share": None,
    "virtual_distance_share": None,
    "bound": "joints",
    "quantize": False,
    "meshopt": False,
}
"""Options added after abb0e7d, set to what abb0e7d did (absolute lengths only, joint bound, float storage): the
``bounded``, ``keep`` and ``paper`` runs keep them so that they compare the reduction core alone."""

WEB_DEFAULT: dict[str, Any] = {
    "method": "bounded",
    "max_error_m": 0.001,
    "max_error_share": None,
    "virtual_distance_m": 0.1,
    "virtual_distance_share": None,
    "max_weight_error": 0.001,
    "max_rotation_deg": None,
    "keep": None,
    "refit": False,
    "bound": "mesh",
    "quantize": True,
    "meshopt": False,
}
"""The default run made explicit (absolute 1 mm / 10 cm instead of the default's share of the skeleton size)."""

RUNS: dict[str, dict[str, Any]] = {
    "bounded": {
        "method": "bounded",
        "max_error_m": 0.001,
        "virtual_distance_m": 0.1,
        "max_weight_error": 0.001,
        "max_rotation_deg": None,
        "keep": None,
        "refit": False,
        **JOINT_BOUND_RAW,
    },
    "keep": {
        "method": "bounded",
        "max_error_m": 0.001,
        "virtual_distance_m": 0.1,
        "max_weight_error": 0.001,
        "max_rotation_deg": None,
        "keep": 0.3,
        "refit": False,
        **JOINT_BOUND_RAW,
    },
    "paper": {
        "method": "paper",
        "threshold": 0.13,
        "max_error_m": 0.001,
        "virtual_distance_m": 0.1,
        "max_weight_error": 0.001,
        "max_rotation_deg": None,
        "keep": None,
        **JOINT_BOUND_RAW,
    },
    "web": WEB_DEFAULT,
    "meshopt": {**WEB_DEFAULT, "meshopt": True},
}
GLTF_ONLY_RUNS = frozenset({"meshopt"})
"""Runs made only for inputs written as glTF (glTF files and BVH, whose first output is .glb)."""


def corpus_files(only: list[str] | None = None) -> list[tuple[str, Path]]:
    """(name, path): every animated corpus file and sample, sorted; ``name`` is relative (corpus/..., samples/...)."""
    found: list[tuple[str, Path]] = []
    for label, base in (("corpus", CORPUS), ("samples", ROOT / "samples")):
        if not base.is_dir():
            continue
        for p in sorted(base.rglob("*")):
            if p.is_file() and p.suffix.lower() in SUFFIXES and ".kf." not in p.name:
                found.append((f"{label}/{p.relative_to(base).as_posix()}", p))
    if only:
        found = [(n, p) for n, p in found if any(w in n for w in only)]
    return found


def _options(run: str) -> Any:
    try:  # the options engineer moves CompressOptions to kfusd.options; both spellings take the same fields
        from kfusd.options import CompressOptions  # type: ignore[attr-defined]
    except ImportError:
        from kfusd.compress import CompressOptions
    fields = {f.name for f in dataclasses.fields(CompressOptions)}
    return CompressOptions(bvh_units="auto", **{k: v for k, v in RUNS[run].items() if k in fields})


def _destinations(path: Path, folder: Path) -> list[Path]:
    stem = path.name.split(".")[0]
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return [folder / f"{stem}.kf.glb", folder / f"{stem}.kf.usda"]
    return [folder / f"{stem}.kf{suffix}"]


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def figures_of(path: Path, run: str) -> dict[str, Any]:
    """The recorded figures of one file under one run (see the module docstring)."""
    from kfusd.compress import compress_file

    out: dict[str, Any] = {"outputs": {}}
    with tempfile.TemporaryDirectory(prefix="kfusd-identity-") as tmp:
        for i, dest in enumerate(_destinations(path, Path(tmp))):
            result = compress_file(path, dest, _options(run))
            if i == 0:
                out["clips"] = [
                    {
                        "clip": c.original.name,
                        "keys_before": int(c.original.keys),
                        "keys_after": int(c.reduced.keys),
                        "position_max_m": float(c.error.position_max_m),
                        "weights_max": float(c.error.weights_max),
                    }
                    for c in result.clips
                ]
            for w in result.written:
                out["outputs"][f"{dest.suffix}:{Path(w).name}"] = _sha(Path(w))
    return out


def run_all(files: list[tuple[str, Path]], runs: list[str], verbose: bool = True) -> dict[str, Any]:
    figures: dict[str, Any] = {}
    for name, path in files:
        figures[name] = {}
        for run in runs:
            if run in GLTF_ONLY_RUNS and path.suffix.lower() not in (".glb", ".gltf", ".bvh"):
                continue
            t0 = time.perf_counter()
            try:
                figures[name][run] = figures_of(path, run)
            except Exception as e:  # noqa: BLE001 - a file kfusd refuses is a recorded figure too
                figures[name][run] = {"refused": f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"}
            if verbose:
                f = figures[name][run]
                keys = (
                    f["refused"]
                    if "refused" in f
                    else " ".join(f"{c['keys_before']}->{c['keys_after']}" for c in f["clips"])[:60]
                )
                print(f"{name:<60} {run:<8} {time.perf_counter() - t0:7.2f}s  {keys}", flush=True)
    return figures


def compare(recorded: dict[str, Any], now: dict[str, Any]) -> tuple[list[str], list[str]]:
    """(failures, notes): keys/bytes/refusals that differ, and errors that differ by rounding only."""
    failures: list[str] = []
    notes: list[str] = []
    for name in sorted(set(recorded) | set(now)):
        if name not in now or name not in recorded:
            failures.append(f"{name}: {'not run now' if name not in now else 'not recorded'}")
            continue
        for run in sorted(set(recorded[name]) | set(now[name])):
            a, b = recorded[name].get(run), now[name].get(run)
            where = f"{name} [{run}]"
            if a is None or b is None:
                failures.append(f"{where}: {'not run now' if b is None else 'not recorded'}")
                continue
            if "refused" in a or "refused" in b:
                if a.get("refused") != b.get("refused"):
                    failures.append(f"{where}: refused {a.get('refused')!r} then, {b.get('refused')!r} now")
                continue
            if a["outputs"] != b["outputs"]:
                for k in sorted(set(a["outputs"]) | set(b["outputs"])):
                    if a["outputs"].get(k) != b["outputs"].get(k):
                        failures.append(f"{where}: output {k} bytes differ")
            if len(a["clips"]) != len(b["clips"]):
                failures.append(f"{where}: {len(a['clips'])} clips then, {len(b['clips'])} now")
                continue
            for ca, cb in zip(a["clips"], b["clips"], strict=True):
                for key in ("clip", "keys_before", "keys_after"):
                    if ca[key] != cb[key]:
                        failures.append(f"{where} {ca['clip']}: {key} {ca[key]} then, {cb[key]} now")
                for key in ("position_max_m", "weights_max"):
                    x, y = ca[key], cb[key]
                    if x == y:
                        continue
                    rel = abs(x - y) / max(abs(x), abs(y))
                    line = f"{where} {ca['clip']}: {key} {x!r} then, {y!r} now (relative {rel:.1e})"
                    (notes if rel <= ERROR_RTOL else failures).append(line)
    return failures, notes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help=f"compare with the baseline ({RECORD.name})")
    ap.add_argument("--record", action="store_true", help=f"write the baseline ({RECORD.name})")
    ap.add_argument("--baseline", type=Path, default=RECORD, help="the recorded file --check and --record use")
    ap.add_argument("--only", nargs="*", help="only files whose name contains one of these words")
    ap.add_argument("--runs", nargs="*", default=list(RUNS), choices=list(RUNS))
    args = ap.parse_args(argv)
    files = corpus_files(args.only)
    if not files:
        print(f"no files found under {CORPUS} or samples/", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    now = run_all(files, args.runs)
    wall = time.perf_counter() - t0
    print(f"wall time: {wall:.1f} s for {len(files)} files x {len(args.runs)} runs (machine shared: noisy)")
    if args.record:
        args.baseline.write_text(json.dumps(now, indent=1, sort_keys=True) + "\n")
        print(f"recorded {args.baseline}")
    if args.check:
        recorded = json.loads(args.baseline.read_text())
        recorded = {n: {r: v for r, v in runs.items() if r in args.runs} for n, runs in recorded.items()}
        if args.only:
            recorded = {n: v for n, v in recorded.items() if n in now}
        failures, notes = compare(recorded, now)
        for line in notes:
            print(f"rounding: {line}")
        for line in failures:
            print(f"DIFFERS: {line}")
        runs = sum(len(v) for v in now.values())
        print(
            f"identity: {len(failures)} differences, {len(notes)} rounding-only, "
            f"over {len(now)} files and {runs} file-runs"
        )
        return 1 if failures else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
