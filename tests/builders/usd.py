"""Real USD stages built with usd-core for the USD adapter tests, and a composed-stage comparison."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

JOINTS = ["hip", "hip/spine", "hip/spine/head", "hip/leg"]
ANIM_ATTRS = ("rotations", "translations", "scales", "blendShapeWeights")


def rest_matrices(n: int) -> Vt.Matrix4dArray:
    """Rest transforms: joint i sits 1 unit up its parent, rotated 10*i degrees about Z, scale 1."""
    out = []
    for i in range(n):
        m = Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(0, 0, 1), 10.0 * i))
        m.SetTranslateOnly(Gf.Vec3d(0, 1 if i else 0, 0))
        out.append(m)
    return Vt.Matrix4dArray(out)


def curves(n_joints: int, n_times: int, phase: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smooth rotations (T,J,4 xyzw), translations (T,J,3) and scales (T,J,3)."""
    t = np.linspace(0.0, 1.0, n_times)[:, None]
    j = np.arange(n_joints)[None, :]
    half = 0.5 * (0.8 * np.sin(2 * np.pi * t + j + phase))
    axis = np.stack([np.ones_like(half) * 0.3, np.ones_like(half) * 0.5, np.ones_like(half)], -1)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    rot = np.concatenate([axis * np.sin(half)[..., None], np.cos(half)[..., None]], -1)
    tr = np.stack([0.1 * np.sin(3 * t + j), 1.0 + 0.05 * np.cos(2 * t + j), 0.02 * t + 0 * j], -1)
    sc = 1.0 + 0.25 * np.stack([np.sin(t + j), np.cos(t + j), 0 * t + 0 * j], -1)
    return rot, tr, sc


def author_animation(
    stage: Usd.Stage,
    path: str,
    joints: list[str],
    codes: Iterable[float],
    channels: Iterable[str] = ("rotations", "translations", "scales"),
    phase: float = 0.0,
) -> UsdSkel.Animation:
    """A SkelAnimation at ``path`` with time samples at ``codes`` on the given channels."""
    codes = list(codes)
    anim = UsdSkel.Animation.Define(stage, path)
    anim.CreateJointsAttr(joints)
    rot, tr, sc = curves(len(joints), len(codes), phase)
    channels = set(channels)
    attrs = {
        "rotations": (anim.CreateRotationsAttr(), Vt.QuatfArray, rot, np.float32),
        "translations": (anim.CreateTranslationsAttr(), Vt.Vec3fArray, tr, np.float32),
        "scales": (anim.CreateScalesAttr(), Vt.Vec3hArray, sc, np.float16),
    }
    for name, (attr, vt, data, dt) in attrs.items():
        if name in channels:
            for i, c in enumerate(codes):
                attr.Set(vt.FromNumpy(np.ascontiguousarray(data[i], dtype=dt)), float(c))
        else:
            attr.Set(vt.FromNumpy(np.ascontiguousarray(data[0], dtype=dt)))
    return anim


def author_skeleton(stage: Usd.Stage, path: str, joints: list[str], anim_path: str | None) -> UsdSkel.Skeleton:
    skel = UsdSkel.Skeleton.Define(stage, path)
    skel.CreateJointsAttr(joints)
    skel.CreateRestTransformsAttr(rest_matrices(len(joints)))
    skel.CreateBindTransformsAttr(rest_matrices(len(joints)))
    binding = UsdSkel.BindingAPI.Apply(skel.GetPrim())
    if anim_path:
        binding.CreateAnimationSourceRel().SetTargets([Sdf.Path(anim_path)])
    return skel


def new_stage(path: Path, tcps: float = 24.0, up: str = "Y", meters: float = 0.01) -> Usd.Stage:
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(tcps)
    stage.SetFramesPerSecond(tcps)
    UsdGeom.SetStageUpAxis(stage, up)
    UsdGeom.SetStageMetersPerUnit(stage, meters)
    return stage


def character(path: Path, n_times: int = 21, tcps: float = 24.0, start: float = 1.0) -> Path:
    """A one-file character: SkelRoot /Char, Skeleton /Char/Skel bound to /Char/Skel/Anim, plus a mesh."""
    stage = new_stage(path, tcps)
    root = UsdSkel.Root.Define(stage, "/Char")
    stage.SetDefaultPrim(root.GetPrim())
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(start + n_times - 1)
    stage.GetRootLayer().customLayerData = {"pipeline": "test", "version": 3}
    author_skeleton(stage, "/Char/Skel", JOINTS, "/Char/Skel/Anim")
    author_animation(stage, "/Char/Skel/Anim", JOINTS, [start + i for i in range(n_times)])
    mesh = UsdGeom.Mesh.Define(stage, "/Char/Body")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    stage.GetRootLayer().Save()
    return path


# --------------------------------------------------------------------------------------------- comparison


def _plain(v: object) -> object:
    """Comparable Python value; asset paths by their authored path (not the resolved one)."""
    if isinstance(v, Sdf.AssetPath):
        return ("asset", v.path)
    if isinstance(v, Sdf.AssetPathArray):
        return ("assets", tuple(a.path for a in v))
    if hasattr(v, "__len__") and not isinstance(v, str) and type(v).__module__.startswith("pxr"):
        try:
            return ("array", type(v).__name__, np.asarray(v).tobytes(), len(v))
        except (TypeError, ValueError):
            return ("seq", tuple(_plain(x) for x in v))
    return v


def composed_snapshot(stage: Usd.Stage, mask: set[str] = frozenset()) -> dict[str, object]:
    """Everything a consumer sees: every prim (type, schemas, specifier, active), every attribute (type,
    variability, default, every time sample), relationship targets, and the root layer's metadata. Attributes
    whose path is in ``mask`` are reduced to their type."""
    out: dict[str, object] = {}
    root = stage.GetRootLayer()
    skip = ("subLayers", "subLayerOffsets")  # paths may be retargeted; offsets compared on their own
    out["layer"] = {k: _plain(root.pseudoRoot.GetInfo(k)) for k in root.pseudoRoot.ListInfoKeys() if k not in skip}
    out["layer.subLayerOffsets"] = [(o.offset, o.scale) for o in root.subLayerOffsets]
    for key in ("timeCodesPerSecond", "framesPerSecond", "startTimeCode", "endTimeCode"):
        out[f"stage.{key}"] = getattr(stage, f"Get{key[0].upper()}{key[1:]}")()
    out["stage.metersPerUnit"] = UsdGeom.GetStageMetersPerUnit(stage)
    out["stage.upAxis"] = UsdGeom.GetStageUpAxis(stage)
    out["stage.defaultPrim"] = str(stage.GetDefaultPrim().GetPath()) if stage.GetDefaultPrim() else None
    for prim in stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate)):
        p = str(prim.GetPath())
        out[p] = (str(prim.GetTypeName()), tuple(prim.GetAppliedSchemas()), prim.GetSpecifier(), prim.IsActive())
        for attr in prim.GetAttributes():
            a = str(attr.GetPath())
            if a in mask:
                out[a] = ("masked", str(attr.GetTypeName()))
                continue
            times = tuple(attr.GetTimeSamples())
            q = Usd.AttributeQuery(attr)
            out[a] = (
                str(attr.GetTypeName()),
                attr.GetVariability(),
                _plain(attr.Get(Usd.TimeCode.Default())),
                times,
                tuple(_plain(q.Get(Usd.TimeCode(t))) for t in times),
            )
        for rel in prim.GetRelationships():
            out[str(rel.GetPath())] = tuple(str(t) for t in rel.GetTargets())
    return out


def animation_attr_paths(stage: Usd.Stage) -> set[str]:
    out = set()
    for prim in stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate)):
        if prim.IsA(UsdSkel.Animation):
            out.update(str(prim.GetPath().AppendProperty(n)) for n in ANIM_ATTRS)
    return out


def diff_snapshots(a: dict[str, object], b: dict[str, object], limit: int = 5) -> list[str]:
    """Keys whose values differ (for readable assertion messages)."""
    keys = sorted(set(a) | set(b))
    bad = [k for k in keys if a.get(k, "<absent>") != b.get(k, "<absent>")]
    return [f"{k}: {str(a.get(k, '<absent>'))[:150]} != {str(b.get(k, '<absent>'))[:150]}" for k in bad[:limit]]


def half_scale_chain(path: Path, joints: list[str], half_angles: np.ndarray, scales: np.ndarray) -> Path:
    """A chain of 0.4 m bones (metres, 60 fps) whose joints turn about z by ``2 * half_angles`` (frames, joints)
    and scale by ``scales`` (frames, joints, 3) stored as ``half3[]`` at every frame; translations one default value
    (the bones' offsets). Saved as ``path`` (a USD layer), returned."""
    frames = len(half_angles)
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(60)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(frames - 1)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdSkel.Root.Define(stage, "/Rig")
    stage.SetDefaultPrim(root.GetPrim())
    skel = UsdSkel.Skeleton.Define(stage, "/Rig/Skel")
    skel.CreateJointsAttr(joints)
    rest = []
    for i in range(len(joints)):
        m = Gf.Matrix4d(1.0)
        m.SetTranslateOnly(Gf.Vec3d(0, 0.4 if i else 0.0, 0))
        rest.append(m)
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray(rest))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray(rest))
    anim = UsdSkel.Animation.Define(stage, "/Rig/Skel/Anim")
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    anim.CreateJointsAttr(joints)
    rot = np.zeros((frames, len(joints), 4))
    rot[..., 2], rot[..., 3] = np.sin(half_angles), np.cos(half_angles)
    translations = np.zeros((len(joints), 3), np.float32)
    translations[1:, 1] = 0.4
    anim.CreateTranslationsAttr().Set(Vt.Vec3fArray.FromNumpy(translations))
    ra, sa = anim.CreateRotationsAttr(), anim.CreateScalesAttr()
    with Sdf.ChangeBlock():
        for f in range(frames):
            ra.Set(Vt.QuatfArray.FromNumpy(rot[f].astype(np.float32)), float(f))
            sa.Set(Vt.Vec3hArray.FromNumpy(scales[f].astype(np.float16)), float(f))
    stage.GetRootLayer().Save()
    return path
