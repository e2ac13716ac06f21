"""Build a long smooth baked clip for the web benchmark (issue 18): CesiumMan's walk, baked at 120 fps, tiled.

CesiumMan.glb (Khronos sample, CC-BY 4.0, in the corpus) walks in place: 48 LINEAR keys at 24 fps whose last key
repeats the first, so keys 0..46 are one cycle of 47/24 s. Every channel is fitted with a periodic cubic spline
through those keys (rotations: components on one hemisphere, normalized after evaluation; translations and scales:
components), sampled at 120 fps for ``--frames`` frames (default 20,000: 166.7 s, about 85 cycles) and written
into a copy of CesiumMan (mesh, skin, materials unchanged) with kfusd's glTF writer, all 57 channels baked at
every frame as a DCC exporter bakes them (one shared time accessor). The result is smooth (C2 between frames), so
no tool can recover the 24 fps keys: it is a stand-in for a long baked mocap or simulation take.

The file is generated at run time (never committed): ``bench/peers.py`` calls :func:`build`.

    python bench/smooth_clip.py OUT.glb [--frames 20000] [--fps 120]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from kfusd.io.gltf import GltfDocument  # noqa: E402
from kfusd.model import Interpolation, Kind  # noqa: E402


def build(source: Path, dest: Path, frames: int = 20_000, fps: float = 120.0) -> Path:
    """Write the tiled, baked walk of ``source`` (CesiumMan.glb) to ``dest``; returns ``dest``."""
    doc = GltfDocument.open(source)
    clip = doc.animations.clips[0]
    times = np.arange(frames, dtype=np.float64) / fps
    tracks = []
    for t in clip.tracks:
        keys, values = t.times[:-1], np.array(t.values[:-1], dtype=np.float64)  # the last key repeats the first
        period = (t.times[-1] - t.times[0]) * len(keys) / (len(keys) - 1) if len(keys) > 1 else 1.0
        if t.kind == Kind.ROTATION:
            for k in range(1, len(values)):  # one hemisphere, so that the spline of components is smooth
                if np.dot(values[k], values[k - 1]) < 0:
                    values[k] = -values[k]
            if np.dot(values[0], values[-1]) < 0:
                raise ValueError(f"{t.id}: the cycle ends on the other hemisphere")
        if len(keys) < 2 or np.ptp(values, axis=0).max() == 0:
            baked = np.repeat(values[:1], frames, axis=0)
        else:
            x = np.append(keys, keys[0] + period)
            y = np.vstack([values, values[:1]])
            spline = CubicSpline(x, y, bc_type="periodic", axis=0)
            baked = spline(keys[0] + np.mod(times, period))
        if t.kind == Kind.ROTATION:
            baked = baked / np.linalg.norm(baked, axis=1, keepdims=True)
        tracks.append(replace(t, times=times, values=baked, interpolation=Interpolation.LINEAR))
    doc.save([clip.with_tracks(tracks)], dest)
    return dest


def main(argv: list[str] | None = None) -> int:
    from common import CORPUS

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dest", type=Path)
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--fps", type=float, default=120.0)
    args = parser.parse_args(argv)
    build(CORPUS / "gltf" / "CesiumMan.glb", args.dest, args.frames, args.fps)
    print(f"{args.dest}: {args.frames} frames at {args.fps:g} fps, {args.dest.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    sys.exit(main())
