"""QA (session 7): USD stages a studio pipeline writes, built with usd-core, and UsdSkel as the judge.

    python bench/qa2_usd.py build OUT_DIR [VARIANT ...]     # write the stages (all variants when none is named)
    python bench/qa2_usd.py compare SRC.usda OUT.usda        # UsdSkel: worst joint and skinned-point distance, m

Every stage: SkelRoot /Rig holding Skeleton /Rig/Skel (a 6-joint chain, 0.3 m bones in metres through
metersPerUnit) bound to SkelAnimation /Rig/Anim (smooth rotations with a little noise, 61 samples), and a ribbon
mesh /Rig/Body skinned to it (4 points per joint, each weighted to its joint and its parent). Variants:

- partial_reordered: the SkelAnimation animates 4 of the 6 joints, listed in another order than the Skeleton's
  (UsdSkel maps them by name; the other joints stay at their rest transforms);
- xform_nonuniform: /World Xform scaled (1, 0.02, 3) above the SkelRoot;
- tcps_fps: timeCodesPerSecond 24 with framesPerSecond 30, samples every 0.8 codes;
- blendshapes: 3 blend shapes on the mesh and blendShapeWeights animated (with a little noise);
- blendshapes_reordered: 0.5 m, 5 mm and 50 um shapes, listed by the SkelAnimation in the reverse order;
- blendshapes_big, inbetweens_big: the same with 0.5 m offsets and smooth weights (the weights' error then matters);
- inbetweens: the same with an inbetween shape at weight 0.2 moving the points 5 times the full shape;
- root_binding: skel:animationSource authored on the SkelRoot (inherited), not on the Skeleton;
- zup_cm: Z-up, metersPerUnit 0.01 (lengths x100);
- rigid_constant: the mesh bound rigidly to one joint (constant jointIndices, one influence);
- joint_subset: the mesh lists its own joint order (skel:joints, the chain reversed);
- geom_bind: the mesh's primvars:skel:geomBindTransform is a 90 degree turn and a 2x scale.

The compare mode plays both files with UsdSkel.Cache (SkeletonQuery.ComputeJointWorldTransforms,
SkinningQuery.ComputeSkinnedPoints, then the skeleton's local-to-world) at every authored time code of the
source and every midpoint, in metres. Every stage is CC0 (made here).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

NAMES = ["a", "b", "c", "d", "e", "f"]


def _joint_paths() -> list[str]:
    return ["/".join(NAMES[: i + 1]) for i in range(len(NAMES))]


def build(path: Path, variant: str, frames: int = 61, seed: int = 0) -> Path:
    """Write the stage of ``variant`` (module docstring) to ``path``."""
    rng = np.random.default_rng(seed)
    stage = Usd.Stage.CreateNew(str(path))
    unit = 100.0 if variant == "zup_cm" else 1.0
    tcps, fps, step = (24.0, 30.0, 0.8) if variant == "tcps_fps" else (30.0, 30.0, 1.0)
    stage.SetTimeCodesPerSecond(tcps)
    stage.SetFramesPerSecond(fps)
    UsdGeom.SetStageUpAxis(stage, "Z" if variant == "zup_cm" else "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 0.01 if variant == "zup_cm" else 1.0)
    parent = "/World" if variant == "xform_nonuniform" else ""
    if parent:
        world = UsdGeom.Xform.Define(stage, parent)
        world.AddScaleOp().Set(Gf.Vec3f(1.0, 0.02, 3.0))
    root = UsdSkel.Root.Define(stage, parent + "/Rig")
    stage.SetDefaultPrim(stage.GetPrimAtPath(parent or "/Rig"))
    codes = [i * step for i in range(frames)]
    stage.SetStartTimeCode(codes[0])
    stage.SetEndTimeCode(codes[-1])
    joints = _joint_paths()
    bone = 0.3 * unit
    rest = []
    for i in range(len(joints)):
        m = Gf.Matrix4d(1.0)
        m.SetTranslateOnly(
            Gf.Vec3d(0, bone if i else 1.0 * unit, 0) if variant != "zup_cm" else Gf.Vec3d(0, 0, bone if i else unit)
        )
        rest.append(m)
    world_rest = []
    acc = Gf.Matrix4d(1.0)
    for m in rest:
        acc = m * acc
        world_rest.append(Gf.Matrix4d(acc))
    skel_path = root.GetPath().AppendChild("Skel")
    anim_path = root.GetPath().AppendChild("Anim")
    skel = UsdSkel.Skeleton.Define(stage, skel_path)
    skel.CreateJointsAttr(joints)
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray(rest))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray(world_rest))
    binding_prim = root.GetPrim() if variant == "root_binding" else skel.GetPrim()
    UsdSkel.BindingAPI.Apply(binding_prim).CreateAnimationSourceRel().SetTargets([anim_path])
    if variant == "root_binding":
        UsdSkel.BindingAPI.Apply(skel.GetPrim())

    anim = UsdSkel.Animation.Define(stage, anim_path)
    animated = [joints[i] for i in (3, 0, 5, 1)] if variant == "partial_reordered" else joints
    anim.CreateJointsAttr(animated)
    index = [joints.index(j) for j in animated]
    t = np.array(codes) / tcps
    rot = np.zeros((frames, len(animated), 4))
    for k in range(len(animated)):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = 0.5 * np.sin(t * rng.uniform(2, 5) + rng.uniform(0, 6)) + 0.004 * rng.normal(size=frames)
        rot[:, k, :3] = axis * np.sin(angle / 2)[:, None]
        rot[:, k, 3] = np.cos(angle / 2)
    rot_attr = anim.CreateRotationsAttr()
    tr_attr = anim.CreateTranslationsAttr()
    anim.CreateScalesAttr().Set(Vt.Vec3hArray.FromNumpy(np.ones((len(animated), 3), np.float16)))
    for f, c in enumerate(codes):
        quats = [Gf.Quatf(float(q[3]), float(q[0]), float(q[1]), float(q[2])) for q in rot[f]]
        rot_attr.Set(Vt.QuatfArray(quats), c)
        trs = [Gf.Vec3f(*np.asarray(rest[i].ExtractTranslation(), float)) for i in index]
        if index[0] == 0 or 0 in index:
            k0 = index.index(0)
            trs[k0] = Gf.Vec3f(
                *(np.asarray(rest[0].ExtractTranslation()) + unit * 0.1 * np.array([np.sin(t[f]), 0, 0]))
            )
        tr_attr.Set(Vt.Vec3fArray(trs), c)

    mesh = UsdGeom.Mesh.Define(stage, root.GetPath().AppendChild("Body"))
    pts, ji, jw = [], [], []
    w_half = 0.05 * unit
    for i, m in enumerate(world_rest):
        o = np.asarray(m.ExtractTranslation(), float)
        for dx, dz in ((-w_half, -w_half), (w_half, -w_half), (w_half, w_half), (-w_half, w_half)):
            off = np.array([dx, 0, dz]) if variant != "zup_cm" else np.array([dx, dz, 0])
            pts.append(o + off)
            ji += [i, max(i - 1, 0)]
            jw += [0.7, 0.3] if i else [1.0, 0.0]
    counts, idx = [], []
    for i in range(len(joints) - 1):
        for a in range(4):
            p0, p1 = 4 * i + a, 4 * i + (a + 1) % 4
            counts.append(4)
            idx += [p0, p1, p1 + 4, p0 + 4]
    mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*p) for p in pts]))
    mesh.CreateFaceVertexCountsAttr(counts)
    mesh.CreateFaceVertexIndicesAttr(idx)
    mb = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    mb.CreateSkeletonRel().SetTargets([skel_path])
    if variant == "rigid_constant":
        # rigid deformation: one joint for the whole mesh (constant interpolation), the 4th joint
        mb.CreateJointIndicesPrimvar(True, 1).Set([3])
        mb.CreateJointWeightsPrimvar(True, 1).Set([1.0])
    elif variant == "joint_subset":
        # the mesh names its own joint order (skel:joints): the chain reversed; indices refer to that list
        order = list(reversed(joints))
        mb.CreateJointsAttr(order)
        mb.CreateJointIndicesPrimvar(False, 2).Set([order.index(joints[i]) for i in ji])
        mb.CreateJointWeightsPrimvar(False, 2).Set(jw)
    else:
        mb.CreateJointIndicesPrimvar(False, 2).Set(ji)
        mb.CreateJointWeightsPrimvar(False, 2).Set(jw)
    if variant == "geom_bind":
        g = Gf.Matrix4d(1.0).SetScale(Gf.Vec3d(2, 2, 2)) * Gf.Matrix4d(1.0).SetRotate(
            Gf.Rotation(Gf.Vec3d(0, 1, 0), 90)
        )
        mb.CreateGeomBindTransformAttr(g)
    if variant in ("blendshapes", "inbetweens", "blendshapes_big", "inbetweens_big", "blendshapes_reordered"):
        size = 0.5 if variant.endswith(("_big", "_reordered")) else 0.02
        noise = 0.0 if variant.endswith(("_big", "_reordered")) else 0.003
        names = ["s0", "s1", "s2"]
        targets = []
        for k_shape, n in enumerate(names):
            bs = UsdSkel.BlendShape.Define(stage, mesh.GetPath().AppendChild(n))
            v = np.sort(rng.choice(len(pts), size=3, replace=False))
            scale = size * unit * (0.01**k_shape if variant == "blendshapes_reordered" else 1.0)
            bs.CreateOffsetsAttr(Vt.Vec3fArray([Gf.Vec3f(*(rng.normal(size=3) * scale)) for _ in v]))
            bs.CreatePointIndicesAttr(Vt.IntArray([int(x) for x in v]))
            if variant.startswith("inbetweens"):
                # an inbetween at weight 0.2 that moves the points 5 times further than the full shape: the
                # offset per unit weight is 25 times the full shape's between 0 and 0.2
                mid = bs.CreateInbetween("mid")
                mid.SetWeight(0.2)
                full = np.asarray(bs.GetOffsetsAttr().Get(), float)
                mid.SetOffsets(Vt.Vec3fArray([Gf.Vec3f(*(5 * o)) for o in full]))
            targets.append(bs.GetPath())
        mb.CreateBlendShapesAttr(names)
        mb.CreateBlendShapeTargetsRel().SetTargets(targets)
        # reordered: the SkelAnimation lists the shapes in another order than the mesh (UsdSkel maps by name)
        anim_names = list(reversed(names)) if variant == "blendshapes_reordered" else names
        anim.CreateBlendShapesAttr(anim_names)
        wa = anim.CreateBlendShapeWeightsAttr()
        for f, c in enumerate(codes):
            wa.Set(
                Vt.FloatArray([float(0.5 + 0.5 * np.sin(t[f] * (k + 1)) + noise * rng.normal()) for k in range(3)]), c
            )
    stage.GetRootLayer().Save()
    return path


VARIANTS = [
    "rigid_constant",
    "joint_subset",
    "inbetweens",
    "inbetweens_big",
    "blendshapes_big",
    "blendshapes_reordered",
    "plain",
    "partial_reordered",
    "xform_nonuniform",
    "tcps_fps",
    "blendshapes",
    "root_binding",
    "zup_cm",
    "geom_bind",
]


def play(path: Path, codes: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """(joint world positions (T, J, 3), skinned points (T, P, 3)), metres, as UsdSkel plays ``path``."""
    stage = Usd.Stage.Open(str(path))
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    cache = UsdSkel.Cache()
    roots = [p for p in stage.Traverse() if p.IsA(UsdSkel.Root)]
    joints_out, points_out = [], []
    for root_prim in roots:
        root = UsdSkel.Root(root_prim)
        cache.Populate(root, Usd.PrimDefaultPredicate)
        bindings = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
        for binding in bindings:
            skel_query = cache.GetSkelQuery(binding.GetSkeleton())
            for c in codes:
                xf = UsdGeom.XformCache(c)
                l2w = np.asarray(xf.GetLocalToWorldTransform(binding.GetSkeleton().GetPrim()), float)
                jw = np.asarray(skel_query.ComputeJointWorldTransforms(xf), float)
                joints_out.append(jw[:, 3, :3] * mpu)
                skin = skel_query.ComputeSkinningTransforms(c)
                pts_all = []
                for sq in binding.GetSkinningTargets():
                    prim = sq.GetPrim()
                    pts = UsdGeom.Mesh(prim).GetPointsAttr().Get(c)
                    if sq.HasBlendShapes():
                        weights = skel_query.GetAnimQuery().ComputeBlendShapeWeights(c)
                        mapper = sq.GetBlendShapeMapper()
                        if mapper and not mapper.IsIdentity():
                            weights = mapper.Remap(weights)
                        bsq = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(prim))
                        sub_w, bs_i, sub_i = bsq.ComputeSubShapeWeights(weights)
                        point_indices = bsq.ComputeBlendShapePointIndices()
                        offsets = bsq.ComputeSubShapePointOffsets()
                        bsq.ComputeDeformedPoints(sub_w, bs_i, sub_i, point_indices, offsets, pts)
                    sq.ComputeSkinnedPoints(skin, pts, c)
                    arr = np.asarray(pts, float)
                    arr = np.c_[arr, np.ones(len(arr))] @ l2w
                    pts_all.append(arr[:, :3] * mpu)
                points_out.append(np.concatenate(pts_all) if pts_all else np.zeros((0, 3)))
    n = len(codes)
    return np.array(joints_out).reshape(n, -1, 3), np.array(points_out).reshape(n, -1, 3)


def source_codes(path: Path) -> list[float]:
    """The SkelAnimations' authored time codes of ``path``, sorted."""
    stage = Usd.Stage.Open(str(path))
    codes: set[float] = set()
    for prim in stage.Traverse():
        if prim.IsA(UsdSkel.Animation):
            for attr in prim.GetAttributes():
                codes.update(attr.GetTimeSamples())
    return sorted(codes)


def compare(src: Path, out: Path) -> dict:
    """Worst joint and skinned-point distance (m) between ``src`` and ``out`` as UsdSkel plays them, at the
    source's time codes and at their midpoints."""
    keys = source_codes(src)
    result: dict = {"codes": len(keys)}
    for label, codes in (("samples", keys), ("midpoints", [(a + b) / 2 for a, b in zip(keys, keys[1:], strict=False)])):
        ja, pa = play(src, codes)
        jb, pb = play(out, codes)
        dj = np.linalg.norm(ja - jb, axis=-1)
        dp = np.linalg.norm(pa - pb, axis=-1) if pa.size else np.zeros((len(codes), 1))
        result[label] = {
            "joint_max_mm": float(dj.max()) * 1e3,
            "joint_at_code": codes[int(dj.max(1).argmax())],
            "point_max_mm": float(dp.max()) * 1e3,
            "point_at_code": codes[int(dp.max(1).argmax())],
        }
    return result


def main(argv: list[str]) -> int:
    if len(argv) >= 2 and argv[0] == "build":
        out = Path(argv[1])
        out.mkdir(parents=True, exist_ok=True)
        for v in argv[2:] or VARIANTS:
            print(build(out / f"{v}.usda", v))
        return 0
    if len(argv) == 3 and argv[0] == "compare":
        print(json.dumps(compare(Path(argv[1]), Path(argv[2]))))
        return 0
    print(__doc__)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
