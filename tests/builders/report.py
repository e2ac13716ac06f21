"""Small real inputs for the report, inspect and plot tests: a generated BVH, a shortened CMU clip, a hand-built
GLB whose animation bytes are known, and a USD shot whose animation lives in a referenced layer."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from builders.gltf import Builder

BVH_FPS = 30.0


def write_bvh(path: Path, frames: int = 60) -> Path:
    """A 3-joint BVH (root with position + ZYX rotation, two children with rotations, an end site), smooth
    motion, ``frames`` frames at 30 fps; offsets in centimetres (a 1 m tall figure)."""
    t = np.arange(frames) / BVH_FPS
    rows = []
    for s in t:
        root = [10 * np.sin(s), 90 + 2 * np.cos(2 * s), 20 * s, 15 * np.sin(s), 5 * np.cos(s), 3 * np.sin(2 * s)]
        spine = [20 * np.sin(1.5 * s), 10 * np.cos(s), 5 * np.sin(3 * s)]
        head = [30 * np.sin(2 * s + 0.5), 0.0, 10 * np.cos(2 * s)]
        rows.append(" ".join(f"{v:.5f}" for v in root + spine + head))
    text = (
        f"""HIERARCHY
ROOT Hips
{{
\tOFFSET 0.0 0.0 0.0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
\tJOINT Spine
\t{{
\t\tOFFSET 0.0 30.0 0.0
\t\tCHANNELS 3 Zrotation Yrotation Xrotation
\t\tJOINT Head
\t\t{{
\t\t\tOFFSET 0.0 40.0 0.0
\t\t\tCHANNELS 3 Zrotation Yrotation Xrotation
\t\t\tEnd Site
\t\t\t{{
\t\t\t\tOFFSET 0.0 20.0 0.0
\t\t\t}}
\t\t}}
\t}}
}}
MOTION
Frames: {frames}
Frame Time: {1 / BVH_FPS:.7f}
"""
        + "\n".join(rows)
        + "\n"
    )
    path.write_text(text)
    return path


def short_bvh(source: Path, dest: Path, frames: int) -> Path:
    """The first ``frames`` frames of a real BVH file (header unchanged but the frame count)."""
    lines = source.read_text().splitlines()
    motion = next(i for i, line in enumerate(lines) if line.strip() == "MOTION")
    head = lines[: motion + 1] + [f"Frames: {frames}", lines[motion + 2]]
    dest.write_text("\n".join(head + lines[motion + 3 : motion + 3 + frames]) + "\n")
    return dest


def write_glb(path: Path, keys: int = 40) -> tuple[Path, int]:
    """A GLB with two nodes, a triangle mesh and one animation of two samplers (rotation of node 0, translation
    of node 1) that share one input accessor. Returns the path and the animation data size in bytes:
    times 4*keys (once) + rotations 16*keys + translations 12*keys."""
    t = np.arange(keys, dtype=np.float32) / 24.0
    angle = 0.8 * np.sin(2 * np.pi * t)
    rot = np.stack([np.zeros(keys), np.sin(angle / 2), np.zeros(keys), np.cos(angle / 2)], -1).astype(np.float32)
    tra = np.stack([0.1 * np.sin(t), np.ones(keys), np.zeros(keys)], -1).astype(np.float32)
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float32)
    b = Builder(extras=None)
    times, rotations, translations = (
        b.accessor(t, bounds=True),
        b.accessor(rot, type="VEC4"),
        b.accessor(tra, type="VEC3"),
    )
    b.doc |= {
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "root", "children": [1], "mesh": 0}, {"name": "tip", "translation": [0, 1, 0]}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": b.accessor(pos, type="VEC3", bounds=True)}}]}],
        "animations": [
            {
                "name": "wave",
                "samplers": [{"input": times, "output": rotations}, {"input": times, "output": translations}],
                "channels": [
                    {"sampler": 0, "target": {"node": 0, "path": "rotation"}},
                    {"sampler": 1, "target": {"node": 1, "path": "translation"}},
                ],
            }
        ],
    }
    return b.write(path), keys * (4 + 16 + 12)


def referenced_shot(folder: Path, n_times: int = 30) -> Path:
    """``shot.usda`` referencing ``anim.usda``, whose SkelAnimation holds the time samples (so a compress writes
    ``shot.kf.usda`` and a thinned copy ``anim.kf.usda``)."""
    from pxr import Sdf, UsdSkel

    from builders.usd import JOINTS, author_animation, author_skeleton, new_stage

    anim_stage = new_stage(folder / "anim.usda")
    author_animation(anim_stage, "/Anim", JOINTS, range(1, n_times + 1))
    anim_stage.SetDefaultPrim(anim_stage.GetPrimAtPath("/Anim"))
    anim_stage.GetRootLayer().Save()
    shot = new_stage(folder / "shot.usda")
    root = UsdSkel.Root.Define(shot, "/Char")
    shot.SetDefaultPrim(root.GetPrim())
    author_skeleton(shot, "/Char/Skel", JOINTS, "/Char/Anim")
    shot.DefinePrim("/Char/Anim").GetReferences().AddReference(Sdf.Reference("anim.usda"))
    shot.GetRootLayer().Save()
    return folder / "shot.usda"
