"""Small real animation files for the CLI and integration tests: a dense USD character and a dense glTF node
chain, both baked at 60 fps from slow smooth curves, so that kfusd can shed most of their keys at 1 mm."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

FPS = 60.0
FRAMES = 120
JOINTS = 4
USD_KEYS = FRAMES * JOINTS * 2
"""Keys of :func:`dense_usd` with the defaults: rotations and translations of every joint on every frame."""
GLTF_KEYS = FRAMES * (JOINTS + 1)
"""Keys of :func:`dense_gltf` with the defaults: a rotation per node plus the root translation, every frame."""


def _curves(n_joints: int, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Slow local rotations (F,J,4 xyzw, about Z, up to 20 degrees at 0.25 Hz) and root translations (F,3) m."""
    t = np.arange(n_frames) / FPS
    j = np.arange(n_joints)
    angle = 0.35 * np.sin(2.0 * np.pi * 0.25 * t[:, None] + 0.7 * j[None, :])
    half = 0.5 * angle
    rot = np.zeros((n_frames, n_joints, 4))
    rot[..., 2] = np.sin(half)
    rot[..., 3] = np.cos(half)
    root = np.stack([0.2 * np.sin(0.5 * np.pi * t), 1.0 + 0.03 * np.cos(np.pi * t), 0.5 * t], axis=-1)
    return rot, root


def dense_usd(path: Path, n_frames: int = FRAMES, n_joints: int = JOINTS, meters_per_unit: float = 0.01) -> Path:
    """A one-file USD character (SkelRoot /Char, Skeleton /Char/Skel, SkelAnimation /Char/Skel/Anim) with a key
    on every frame; bones 30 cm long (in centimetre units by default). Saved to ``path`` (.usda or .usdc)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(FPS)
    stage.SetFramesPerSecond(FPS)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(n_frames - 1)
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    root = UsdSkel.Root.Define(stage, "/Char")
    stage.SetDefaultPrim(root.GetPrim())
    joints = ["/".join(["j0"] + [f"j{k}" for k in range(1, i + 1)]) for i in range(n_joints)]
    bone = 0.3 / meters_per_unit
    rest = []
    for i in range(n_joints):
        m = Gf.Matrix4d(1.0)
        m.SetTranslateOnly(Gf.Vec3d(0, bone if i else 0, 0))
        rest.append(m)
    skel = UsdSkel.Skeleton.Define(stage, "/Char/Skel")
    skel.CreateJointsAttr(joints)
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray(rest))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray(rest))
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([Sdf.Path("/Char/Skel/Anim")])
    anim = UsdSkel.Animation.Define(stage, "/Char/Skel/Anim")
    anim.CreateJointsAttr(joints)
    rot, root_t = _curves(n_joints, n_frames)
    rotations, translations = anim.CreateRotationsAttr(), anim.CreateTranslationsAttr()
    anim.CreateScalesAttr().Set(Vt.Vec3hArray.FromNumpy(np.ones((n_joints, 3), dtype=np.float16)))
    for f in range(n_frames):
        rotations.Set(Vt.QuatfArray.FromNumpy(np.ascontiguousarray(rot[f], dtype=np.float32)), float(f))
        tr = np.zeros((n_joints, 3))
        tr[1:, 1] = bone
        tr[0] = root_t[f] / meters_per_unit
        translations.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(tr, dtype=np.float32)), float(f))
    stage.GetRootLayer().Save()
    return path


def dense_gltf(path: Path, n_frames: int = FRAMES, n_joints: int = JOINTS) -> Path:
    """A glTF node chain (bones 30 cm) with one animation: a rotation sampler per node and a root translation,
    a key on every frame. Written as .glb, or as .gltf plus ``<stem>.bin``, by ``path``'s suffix."""
    import pygltflib as G

    rot, root_t = _curves(n_joints, n_frames)
    times = (np.arange(n_frames) / FPS).astype(np.float32)
    blob = bytearray()
    views: list[G.BufferView] = []
    accessors: list[G.Accessor] = []

    def add(data: np.ndarray, kind: str, with_bounds: bool = False) -> int:
        raw = np.ascontiguousarray(data, dtype=np.float32).tobytes()
        while len(blob) % 4:
            blob.append(0)
        views.append(G.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(raw)))
        blob.extend(raw)
        acc = G.Accessor(bufferView=len(views) - 1, componentType=G.FLOAT, count=len(data), type=kind)
        if with_bounds:
            acc.min, acc.max = [float(data.min())], [float(data.max())]
        accessors.append(acc)
        return len(accessors) - 1

    t_acc = add(times, "SCALAR", with_bounds=True)
    samplers, channels = [], []
    for i in range(n_joints):
        samplers.append(G.AnimationSampler(input=t_acc, output=add(rot[:, i], "VEC4")))
        channels.append(G.AnimationChannel(sampler=i, target=G.AnimationChannelTarget(node=i, path="rotation")))
    samplers.append(G.AnimationSampler(input=t_acc, output=add(root_t, "VEC3")))
    channels.append(G.AnimationChannel(sampler=n_joints, target=G.AnimationChannelTarget(node=0, path="translation")))
    nodes = [
        G.Node(name=f"j{i}", translation=[0.0, 0.3 if i else 0.0, 0.0], children=[i + 1] if i + 1 < n_joints else [])
        for i in range(n_joints)
    ]
    doc = G.GLTF2(
        asset=G.Asset(version="2.0", generator="kfusd tests"),
        scene=0,
        scenes=[G.Scene(nodes=[0])],
        nodes=nodes,
        animations=[G.Animation(name="wave", samplers=samplers, channels=channels)],
        accessors=accessors,
        bufferViews=views,
        buffers=[G.Buffer(byteLength=len(blob))],
    )
    doc.set_binary_blob(bytes(blob))
    if path.suffix.lower() == ".glb":
        doc.save_binary(str(path))
    else:
        bin_path = path.with_suffix(".bin")
        bin_path.write_bytes(bytes(blob))
        doc.buffers[0].uri = bin_path.name
        doc._glb_data = None
        path.write_text(doc.to_json(), encoding="utf-8")
    return path


def glb_json(path: Path) -> dict:
    """The JSON chunk of a .glb file."""
    import json

    data = path.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    return json.loads(data[20 : 20 + length])
