"""The cost of measuring three.js playback on long clips (issue 17): :class:`kfusd.io.three_playback.ThreeMeter`
per call kind, while the real ``kfusd compress`` plans the web storage in-process.

For each clip, ``kfusd compress`` runs once in this process (``--no-config -q``, default ``--max-error``, with
``--meshopt`` if asked) with the meter's methods wrapped: per call kind (``init``, ``world``, ``deviation``,
``played_and_read``; ``update``, the re-playing of changed tracks, and ``pass``, the compiled composition and
measurement, where the meter has them) and meter size (its probe times; the storage plan's meter at the clip's
sample times and midpoints, the refinement's trial meter at every k-th of them), the calls, CPU seconds (process
time), wall seconds, joints recomposed (``world`` of the numpy meter) or re-played (``update``), the bytes the
meter holds after the call (its arrays, views counted once) and, with ``--trace``, the largest extra memory the
call allocated (tracemalloc peak over its start; numpy reports its buffers to tracemalloc; tracing slows the
run). Times are inclusive: ``deviation`` contains its ``world`` (or ``update`` and ``pass``),
``played_and_read`` its two ``deviation`` calls. Then the whole run: CPU seconds, peak RSS of this process and the
output's sha256 (outputs must not change with the meter's implementation). Figures are printed, never asserted.

Clips: ``smooth`` and ``noisy`` (:func:`peer_speed.synthetic_clip`, 27 joints, bones only: the bound covers the
joints and their virtual points), ``mesh`` (:func:`smooth_clip.build`: CesiumMan's walk baked and tiled, the mesh
bound's vertex point set), or ``.glb`` paths.

    python bench/three_meter.py                                   # smooth, noisy, mesh at 20,000 frames
    python bench/three_meter.py --clip smooth --frames 5000 --trace
    python bench/three_meter.py path/to/file.glb --meshopt
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import smooth_clip  # noqa: E402
from common import CORPUS  # noqa: E402
from peer_speed import synthetic_clip  # noqa: E402

from kfusd.cli import main as kfusd_main  # noqa: E402
from kfusd.convert import write_gltf  # noqa: E402
from kfusd.io import gltf_quantize, three_playback  # noqa: E402


@dataclass
class Kind:
    """What one call kind of one meter size cost, summed over its calls."""

    calls: int = 0
    cpu: float = 0.0
    wall: float = 0.0
    joints: int = 0
    held: int = 0
    peak: int = 0


@dataclass
class Recorder:
    """Call kinds by (name, probe times), and the open calls' tracemalloc peaks (see :meth:`wrap`)."""

    trace: bool
    kinds: dict[tuple[str, int], Kind] = field(default_factory=dict)
    stack: list[list[int]] = field(default_factory=list)
    rss_before: float | None = None
    """Peak RSS of the process (MiB) when the first meter started: what the run needed before measuring."""

    def wrap(self, name: str, fn, meter_of):
        """``fn`` timed as call kind ``name``; ``meter_of(args)`` is the meter the call belongs to."""

        @functools.wraps(fn)
        def wrapped(*args, **kwargs):
            if self.trace:
                if self.stack:  # the outer call's peak so far, before the reset below loses it
                    self.stack[-1][1] = max(self.stack[-1][1], tracemalloc.get_traced_memory()[1])
                tracemalloc.reset_peak()
                self.stack.append([tracemalloc.get_traced_memory()[0], 0])
            if self.rss_before is None and name == "init":
                self.rss_before = peak_rss_mib()
            cpu, wall = time.process_time(), time.perf_counter()
            try:
                out = fn(*args, **kwargs)
            finally:
                cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
                peak = 0
                if self.trace:
                    start, seen = self.stack.pop()
                    top = max(seen, tracemalloc.get_traced_memory()[1])
                    peak = top - start
                    if self.stack:
                        self.stack[-1][1] = max(self.stack[-1][1], top)
            meter = meter_of(args)
            k = self.kinds.setdefault((name, len(meter.times)), Kind())
            k.calls += 1
            k.cpu += cpu
            k.wall += wall
            k.peak = max(k.peak, peak)
            k.held = max(k.held, held_bytes(meter))
            if isinstance(out, np.ndarray) and out.dtype == bool:  # the joints a call recomposed or re-played
                k.joints += int(out.sum())
            return out

        return wrapped


def peak_rss_mib() -> float:
    """Peak resident memory of this process so far, MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def held_bytes(obj: object) -> int:
    """Bytes of the numpy arrays an object's attributes hold (through dicts, lists and tuples), each buffer once."""
    seen: dict[int, int] = {}

    def visit(x: object, depth: int) -> None:
        if isinstance(x, np.ndarray):
            root = x
            while isinstance(root.base, np.ndarray):
                root = root.base
            seen[id(root)] = root.nbytes
        elif depth < 4 and isinstance(x, dict):
            for v in x.values():
                visit(v, depth + 1)
        elif depth < 4 and isinstance(x, (list, tuple)):
            for v in x:
                visit(v, depth + 1)

    visit(vars(obj), 0)
    return sum(seen.values())


def instrument(recorder: Recorder) -> None:
    """Wrap the meter's entry points (the class's methods, and ``played_and_read`` where it is imported)."""
    meter_cls = three_playback.ThreeMeter
    meter_cls.__init__ = recorder.wrap("init", meter_cls.__init__, lambda a: a[0])
    for name in ("world", "deviation", "_update", "_pass"):  # the last two: the meter's parts (since fa3610e)
        if hasattr(meter_cls, name):
            setattr(meter_cls, name, recorder.wrap(name.strip("_"), getattr(meter_cls, name), lambda a: a[0]))
    played = recorder.wrap("played_and_read", three_playback.played_and_read, lambda a: a[0])
    three_playback.played_and_read = played
    gltf_quantize.played_and_read = played


def build(which: str, frames: int, folder: Path) -> Path:
    """The .glb of a named clip (module docstring) in ``folder``."""
    dest = folder / f"{which}_{frames}.glb"
    if which == "mesh":
        return smooth_clip.build(CORPUS / "gltf" / "CesiumMan.glb", dest, frames)
    clip, _ = synthetic_clip(frames, which == "noisy")
    write_gltf(clip, dest, with_mesh=False)
    return dest


def measure(src: Path, label: str, meshopt: bool, trace: bool, folder: Path) -> None:
    recorder = Recorder(trace)
    instrument(recorder)
    out = folder / f"{src.stem}.out.glb"
    argv = ["compress", str(src), "-o", str(out), "--no-config", "-q"] + (["--meshopt"] if meshopt else [])
    if trace:
        tracemalloc.start()
    cpu, wall = time.process_time(), time.perf_counter()
    code = kfusd_main(argv)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    if trace:
        tracemalloc.stop()
    digest = hashlib.sha256(out.read_bytes()).hexdigest()[:16] if out.exists() else "-"
    print(f"\n{label}{' --meshopt' if meshopt else ''}: exit {code}, sha256 {digest}")
    print(f"  {'call':<16} {'times':>7} {'calls':>6} {'cpu s':>8} {'wall s':>8} {'joints':>7} {'held MiB':>9}", end="")
    print(f" {'peak MiB':>9}" if trace else "")
    for (name, m), k in sorted(recorder.kinds.items(), key=lambda kv: (-kv[0][1], kv[0][0])):
        joints = str(k.joints) if k.joints else "-"
        line = f"  {name:<16} {m:>7} {k.calls:>6} {k.cpu:>8.2f} {k.wall:>8.2f} {joints:>7} {k.held / 2**20:>9.1f}"
        print(line + (f" {k.peak / 2**20:>9.1f}" if trace else ""))
    print(f"  whole compress: {cpu:.2f} s CPU, {wall:.2f} s wall (in-process, numba start-up included)")
    if recorder.rss_before is not None:
        before, after = recorder.rss_before, peak_rss_mib()
        print(f"  peak RSS when the first meter started: {before:.0f} MiB; at the end {after:.0f} MiB")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*", type=Path, help=".glb files (default: the --clip clips)")
    parser.add_argument("--clip", nargs="*", choices=["smooth", "noisy", "mesh"], default=["smooth", "noisy", "mesh"])
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--meshopt", action="store_true", help="compress with --meshopt")
    parser.add_argument("--trace", action="store_true", help="also the extra memory each call allocates (slower)")
    parser.add_argument("--label", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.label is not None:  # one file in this process: its peak RSS is the compress's own
        with tempfile.TemporaryDirectory(prefix="kfusd-three-meter-") as tmp:
            measure(args.files[0], args.label, args.meshopt, args.trace, Path(tmp))
        print(f"  peak RSS of the process: {peak_rss_mib():.0f} MiB")
        return 0
    flags = ["--meshopt"] if args.meshopt else []
    flags += ["--trace"] if args.trace else []
    status = 0
    with tempfile.TemporaryDirectory(prefix="kfusd-three-meter-") as tmp:
        items = [(f, f.name) for f in args.files]
        items = items or [(build(c, args.frames, Path(tmp)), f"{c} {args.frames} frames") for c in args.clip]
        for src, label in items:
            cmd = [sys.executable, __file__, str(src), "--label", label, *flags]
            status |= subprocess.run(cmd, check=False).returncode
    return status


if __name__ == "__main__":
    sys.exit(main())
