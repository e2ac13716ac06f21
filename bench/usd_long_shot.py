"""Issue 3 figures: long CMU shots converted to USD (usda and usdc) and compressed with the default method.

Prints, per clip and format: time samples kept per attribute, file bytes before and after, the verified error,
whole-process wall time, CPU time (user + system) and peak memory of ``kfusd compress`` (getrusage of the child).

``--phases`` instead profiles one whole ``kfusd compress`` process of the issue 17 shot (cmu_01_03, 4,511 frames x
31 joints, usdc): the CPU seconds of the imports and of each phase (USD open and read, mesh read, mesh bound,
reduction, verification, worst vertex, report, USD write), measured in the child by wrapping those functions
(inclusive times), and the floor: a process that only imports pxr, reads every sample and writes the layer with
usd-core, then imports numba, ``scipy.linalg`` (numba's BLAS check, which the first kernel call makes when scipy
is installed: timed apart), calls one cached kfusd kernel (numba's CPU target) and imports ``scipy.spatial`` (the
mesh bound's ConvexHull); "floor in all" sums them (with the read, not the floor's write, which rewrites every
other sample and costs more than kfusd's) and "the rest" is what kfusd's own work adds. In the run, the first
call of each numba kernel (its cache load; the first one also starts numba's CPU target, whose BLAS check imports
``scipy.linalg``) happens inside the phase that makes it: the line "numba: first call of each kernel" sums them
(with their count), and ``import numba`` / ``import scipy.spatial`` (the mesh bound's ConvexHull) are timed where
the run first imports them.

Bytecode: the warm-up run writes kfusd's ``.pyc`` files (it runs without ``PYTHONDONTWRITEBYTECODE``), as an
installed kfusd has them; the timed runs then load them. ``--no-bytecode`` times kfusd compiled from source in
every process instead (``PYTHONPYCACHEPREFIX`` set to an empty folder for kfusd's own modules only is not
possible, so that mode points it at a folder holding the other packages' bytecode, written by a warm-up run, with
kfusd's removed). The first lines say which.

    python bench/usd_long_shot.py [--corpus ../shared/corpus] [--max-error 1mm]
    python bench/usd_long_shot.py --phases [--repeat 3] [--no-bytecode]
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


def _run(
    argv: list[str], stdout: int | None = subprocess.DEVNULL, env: dict[str, str] | None = None
) -> tuple[float, float, float, str]:
    """Wall seconds, CPU seconds (user + system), peak RSS (MiB) and stdout of a child process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=stdout, stderr=subprocess.PIPE, env=env)
    out = proc.stdout.read().decode() if proc.stdout is not None else ""
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if status != 0:
        raise SystemExit(f"{' '.join(argv)} failed: {proc.stderr.read().decode()[-2000:]}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024.0, out


PHASES = [
    ("kfusd.io.usd", "open_stage", "USD open (Usd.Stage.Open, checks)"),
    ("kfusd.io.usd", "read_stage", "USD read (time samples -> tracks)"),
    ("kfusd.io.usd", "UsdDocument.mesh_sets", "mesh read (UsdSkel skinning)"),
    ("kfusd.compress", "mesh_bound", "mesh bound (point set)"),
    ("kfusd.compress", "reduce_clip", "reduce_clip (all below)"),
    ("kfusd.reduce.clip", "skeleton_size_m", "  skeleton size"),
    ("kfusd.reduce.clip", "reduce_bounded", "  reduction + verification"),
    ("kfusd.reduce.verify", "Verifier.__call__", "    verification of each attempt"),
    ("kfusd.reduce.verify", "Verifier.report", "    final error as played"),
    ("kfusd.reduce.clip", "ErrorMeter.measure", "  re-measure (prior)"),
    ("kfusd.reduce.clip", "worst_vertex", "  worst vertex (report)"),
    ("kfusd.batch", "build_report", "report build"),
    ("kfusd.io.usd", "usd_write.samples_for_clips", "USD write: samples"),
    ("kfusd.io.usd", "usd_write.plan", "USD write: plan"),
    ("kfusd.io.usd", "usd_write.write", "USD write: layer + export"),
]
"""(module, attribute, label) of the functions ``--phases`` times in the child (ones that do not exist skipped)."""


def _child_phases(argv: list[str]) -> None:
    """Run ``kfusd <argv>`` in this process with :data:`PHASES` wrapped; print one JSON line of CPU seconds."""
    import importlib
    import importlib.abc
    import importlib.util

    t_start = time.process_time()
    spent: dict[str, float] = {}

    def wrap(module: str, attr: str, label: str) -> None:
        try:
            owner = importlib.import_module(module)
            *path, name = attr.split(".")
            for part in path:
                owner = getattr(owner, part)
            fn = getattr(owner, name)
        except (ImportError, AttributeError):
            return

        def timed(*a, **k):
            t = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                spent[label] = spent.get(label, 0.0) + time.process_time() - t

        setattr(owner, name, timed)

    class _TimeImports(importlib.abc.MetaPathFinder):
        """Times the first import of ``numba`` and ``scipy.spatial`` where the run makes it (inclusive)."""

        watched = {"numba": "  import numba (where first imported)", "scipy.spatial": "  import scipy.spatial"}

        def find_spec(self, name, path=None, target=None):
            label = self.watched.pop(name, None)
            if label is None:
                return None
            spec = importlib.util.find_spec(name)  # the real spec (this finder has let go of the name)
            loader = spec.loader
            real_exec = loader.exec_module

            def exec_module(module):
                t = time.process_time()
                try:
                    real_exec(module)
                finally:
                    spent[label] = time.process_time() - t
                if name == "numba":
                    _time_first_kernel_calls(spent)

            loader.exec_module = exec_module
            return spec

    sys.meta_path.insert(0, _TimeImports())
    t = time.process_time()
    import kfusd.cli

    spent["import kfusd.cli"] = time.process_time() - t
    t = time.process_time()
    import pxr.Sdf
    import pxr.Usd
    import pxr.UsdGeom
    import pxr.UsdSkel  # noqa: F401

    spent["import pxr"] = time.process_time() - t
    for module, attr, label in PHASES:
        wrap(module, attr, label)
    sys.argv = ["kfusd", *argv]
    try:
        kfusd.cli.main()
    except SystemExit as e:
        if e.code:
            raise
    spent["whole process"] = time.process_time() - t_start
    print(json.dumps(spent))


FIRST_CALLS = "  numba: first call of each kernel"
"""Label of the summed first calls of the numba kernels (cache loads; the first starts numba's CPU target)."""


def _time_first_kernel_calls(spent: dict[str, float]) -> None:
    """Sum into ``spent`` the CPU seconds of every numba dispatcher's compile-or-load step (``_compile_for_args``,
    entered only when no compiled version matches the arguments: with a warm cache, the first call of each kernel
    loading it) and count them."""
    from numba.core.dispatcher import Dispatcher

    real = Dispatcher._compile_for_args

    def timed(self, *a, **k):
        t = time.process_time()
        try:
            return real(self, *a, **k)
        finally:
            spent[FIRST_CALLS] = spent.get(FIRST_CALLS, 0.0) + time.process_time() - t
            spent["numba first calls (count)"] = spent.get("numba first calls (count)", 0) + 1

    Dispatcher._compile_for_args = timed


def _floor(src: str, dest: str) -> None:
    """The usd-core floor: import pxr, read every SkelAnimation sample, write the root layer with every other
    sample replaced (Sdf, one ChangeBlock); print one JSON line of CPU seconds."""
    t0 = time.process_time()
    import numpy as np
    from pxr import Sdf, Usd

    t_import = time.process_time() - t0
    stage = Usd.Stage.Open(src)
    data = {}
    for prim in stage.Traverse():
        if prim.GetTypeName() != "SkelAnimation":
            continue
        for name in ("rotations", "translations", "scales"):
            attr = prim.GetAttribute(name)
            codes = attr.GetTimeSamples()
            if codes:
                data[attr.GetPath()] = (codes, np.stack([np.asarray(attr.Get(c)) for c in codes]))
    t_read = time.process_time() - t0
    layer = Sdf.Layer.CreateAnonymous(Path(dest).suffix)
    layer.TransferContent(stage.GetRootLayer())
    with Sdf.ChangeBlock():
        for path, (codes, values) in data.items():
            vt = layer.GetAttributeAtPath(path).typeName.type.pythonClass
            for c in layer.ListTimeSamplesForPath(path):
                layer.EraseTimeSample(path, c)
            for c, v in zip(codes[::2], values[::2], strict=True):
                layer.SetTimeSample(path, c, vt.FromNumpy(np.ascontiguousarray(v)))
    layer.Export(dest)
    t_write = time.process_time() - t0
    # what any kfusd run adds before it reduces: numba and one cached kernel (kfusd's own, as a run first calls it)
    t = time.process_time()
    import numba  # noqa: F401

    t_numba = time.process_time() - t
    t = time.process_time()
    from kfusd.kinematics_kernels import compose_affine

    t_kernels = time.process_time() - t
    # numba's CPU target, started by the first kernel call, imports scipy.linalg (its BLAS check,
    # numba.np.arraymath._check_blas): timed on its own first, so that the call's line is numba's own start
    t = time.process_time()
    import scipy.linalg  # noqa: F401

    t_linalg = time.process_time() - t
    t = time.process_time()
    two_joints = (np.zeros((3, 3, 2, 1)), np.zeros((2, 3, 1)), np.zeros((2, 3, 3, 1)), np.zeros((2, 3, 1)))
    compose_affine(np.array([-1, 0]), *two_joints)
    t_call = time.process_time() - t
    t = time.process_time()
    import scipy.spatial  # noqa: F401  (the mesh bound's ConvexHull)

    t_spatial = time.process_time() - t
    print(
        json.dumps(
            {
                "import numpy + pxr": t_import,
                "+ open + read": t_read,
                "+ write": t_write,
                "import numba": t_numba,
                "import a kfusd kernel module": t_kernels,
                "import scipy.linalg (numba's BLAS check)": t_linalg,
                "first call of a cached kernel (no scipy)": t_call,
                "import scipy.spatial (after linalg)": t_spatial,
            }
        )
    )


def _bytecode_env(tmp: Path, bytecode: bool) -> tuple[dict[str, str], dict[str, str], str]:
    """(environment of the warm-up run, of the timed runs, a line saying which bytecode they load): with
    ``bytecode``, the warm-up writes kfusd's .pyc beside its sources and the timed runs read them; without, every
    run reads the other packages' bytecode from a ``PYTHONPYCACHEPREFIX`` folder that holds none of kfusd's."""
    warm = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    if bytecode:
        return warm, dict(os.environ), "kfusd's bytecode: cached (.pyc written by the warm-up run, as an install has)"
    prefix = tmp / "pycache"
    warm["PYTHONPYCACHEPREFIX"] = str(prefix)
    timed = {**warm, "PYTHONPYCACHEPREFIX": str(prefix), "PYTHONDONTWRITEBYTECODE": "1"}
    return warm, timed, "kfusd's bytecode: none (kfusd compiled from source in every process)"


def _drop_kfusd_bytecode(prefix: Path) -> None:
    """Remove kfusd's own .pyc files from a ``PYTHONPYCACHEPREFIX`` tree (the other packages' stay)."""
    for pyc in (prefix / str(ROOT).lstrip(os.sep) / "kfusd").rglob("*.pyc"):
        pyc.unlink()


def phases(corpus: Path, max_error: str, repeat: int, bytecode: bool = True) -> int:
    """``--phases``: median CPU seconds per phase over ``repeat`` whole-process runs of the shot, and the floor;
    ``bytecode`` False: kfusd compiled from source in every run (see the module docstring)."""
    from statistics import median

    from kfusd.convert import convert

    src = corpus / "bvh" / "cmu_01_03.bvh"
    if not src.exists():
        print(f"{src}: not in the corpus")
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        usd = Path(tmp) / "cmu_01_03.usdc"
        convert(src, usd)
        out, report = Path(tmp) / "cmu_01_03.kf.usdc", Path(tmp) / "report.json"
        argv = ["compress", str(usd), "-o", str(out), "--report", str(report), "--max-error", max_error, "--quiet"]
        me = [sys.executable, str(Path(__file__).resolve())]
        rows: list[dict[str, float]] = []
        floors: list[dict[str, float]] = []
        walls, cpus = [], []
        warm_env, env, bytecode_line = _bytecode_env(Path(tmp), bytecode)
        kfusd = [sys.executable, "-m", "kfusd", *argv]
        _run(kfusd, env=warm_env)  # numba's cache and the bytecode written, the files in the page cache
        _run([*me, "--child-phases", *argv], env=warm_env)
        if not bytecode:
            _drop_kfusd_bytecode(Path(env["PYTHONPYCACHEPREFIX"]))
        for _ in range(repeat):
            wall, cpu, _, _ = _run(kfusd, env=env)
            walls.append(wall)
            cpus.append(cpu)
            rows.append(json.loads(_run([*me, "--child-phases", *argv], subprocess.PIPE, env=env)[3].splitlines()[-1]))
            floor_out = str(Path(tmp) / "floor.usdc")
            floors.append(json.loads(_run([*me, "--child-floor", str(usd), floor_out], subprocess.PIPE, env=env)[3]))
    load = os.getloadavg()[0]
    print(f"kfusd compress cmu_01_03.usdc (4,511 x 31) --max-error {max_error}: median of {repeat}, load {load:.1f}")
    print(f"  {bytecode_line}")
    print(f"  whole process, no profiling: {median(cpus):.2f} s CPU (user + system), {median(walls):.2f} s wall")
    print(f"  {'phase (CPU s, inclusive)':<42}{'median':>8}{'min':>8}")
    labels = ["import kfusd.cli", "import pxr"] + [lb for _, _, lb in PHASES]
    labels += ["  import numba (where first imported)", "  import scipy.spatial", FIRST_CALLS, "whole process"]
    for label in labels:
        got = [r[label] for r in rows if label in r]
        if got:
            print(f"  {label:<42}{median(got):>8.2f}{min(got):>8.2f}")
    counts = [r.get("numba first calls (count)", 0) for r in rows]
    print(f"  ({FIRST_CALLS.strip()}: {median(counts):.0f} calls, inside the phases above)")
    outside = median(cpus) - median(r["whole process"] for r in rows)
    print(f"  outside main (interpreter start, -m kfusd, shutdown): {outside:.2f} s (whole process minus in-process)")
    print("  floor (usd-core alone: import pxr, read every sample, write the layer; then numba's start):")
    for label in floors[0]:
        got = [f[label] for f in floors]
        print(f"  {label:<42}{median(got):>8.2f}{min(got):>8.2f}")
    start = [  # the floor's read, not its write: its Sdf rewrite of every other sample costs more than kfusd's
        f["+ open + read"]
        + f["import numba"]
        + f["import a kfusd kernel module"]
        + f["import scipy.linalg (numba's BLAS check)"]
        + f["first call of a cached kernel (no scipy)"]
        + f["import scipy.spatial (after linalg)"]
        for f in floors
    ]
    print(f"  {'floor in all (usd-core read, numba, scipy)':<42}{median(start):>8.2f}{min(start):>8.2f}")
    print(f"  {'the rest: kfusd (whole process - floor)':<42}{median(cpus) - median(start):>8.2f}")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--corpus", default=os.environ.get("KFUSD_CORPUS", str(ROOT.parent / "shared" / "corpus")))
    ap.add_argument("--max-error", default="1mm")
    ap.add_argument("--phases", action="store_true", help="profile one whole run of the cmu_01_03 shot by phase")
    ap.add_argument("--repeat", type=int, default=3, help="--phases: runs per figure (median)")
    ap.add_argument(
        "--no-bytecode", action="store_true", help="--phases: kfusd compiled from source in every run (no .pyc)"
    )
    if len(sys.argv) > 1 and sys.argv[1] == "--child-phases":
        _child_phases(sys.argv[2:])
        return 0
    if len(sys.argv) > 1 and sys.argv[1] == "--child-floor":
        _floor(sys.argv[2], sys.argv[3])
        return 0
    args = ap.parse_args()
    if args.phases:
        return phases(Path(args.corpus), args.max_error, args.repeat, bytecode=not args.no_bytecode)
    from kfusd.convert import convert

    bvh_dir = Path(args.corpus) / "bvh"
    print(f"kfusd compress --max-error {args.max_error} on CMU clips converted to USD by kfusd convert")
    head = (
        f"{'clip':<18}{'fmt':<6}{'frames':>7}{'joints':>7}  {'samples R/T/S before':>20} {'after':>14}"
        f"{'bytes before':>14}{'bytes after':>13}{'ratio':>7}{'max mm':>8}{'wall s':>8}{'CPU s':>7}{'peak MiB':>9}"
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
                wall, cpu, peak, _ = _run(cmd + ["--max-error", args.max_error, "--quiet"])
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
                    f"{fa / fb:>7.3f}{err:>8.3f}{wall:>8.2f}{cpu:>7.2f}{peak:>9.0f}"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
