"""Read what UsdSkel deforms into :class:`kfusd.mesh.MeshSet`, one per SkelAnimation (clip).

Read-only, through the composed stage and ``UsdSkel.Cache`` / ``SkinningQuery`` (so ``skel:joints`` mappings,
``geomBindTransform``, constant (rigid) and vertex interpolation of the influences, and blend shapes resolve
as UsdSkel resolves them). For the clip of a SkelAnimation, the meshes are the skinning targets of the first
Skeleton (traversal order) bound to it, the Skeleton whose joints :mod:`kfusd.io.usd_read` measures.

UsdSkel's skinning (classic linear), which :func:`kfusd.mesh.skinned_world_positions` reproduces:
``world = skelLocalToWorld @ sum_i w_i * jointSkel_i @ inverse(bindTransform_i) @ geomBindTransform @ (p +
sum_k w_k offset_k)``. ``MeshSet.to_world`` is the Skeleton prim's local-to-world at the default time (xform
scales above it included); ``meters_per_unit`` is the stage's ``metersPerUnit``.

Noted and left out (``complete`` False where a deformed prim is not covered): implicit prims (Sphere, Cube...) are
bounded by their ``extent`` box corners; dual-quaternion skinning is modelled as linear blend (noted). Blend
shape inbetweens are read into ``Morph.inbetweens`` (UsdSkel's piecewise-linear sub-shape curve; normal offsets
are not positions and are not read).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kfusd.mesh import Mesh, MeshSet, Morph, Skin

try:
    from pxr import Usd, UsdGeom, UsdSkel
except ImportError as exc:  # pragma: no cover - usd-core is a hard dependency
    raise ImportError("kfusd's USD support needs usd-core (pip install usd-core)") from exc


def _column(m: object) -> np.ndarray:
    """A Gf matrix (row-vector convention, translation in row 3) as a column-vector 4x4 float64 array."""
    return np.array(m, dtype=np.float64).reshape(4, 4).T


def _points(prim: Usd.Prim, notes: list[str]) -> np.ndarray | None:
    """Rest points (V, 3) of a PointBased prim, or the 8 corners of an implicit prim's extent; None if neither."""
    if prim.IsA(UsdGeom.PointBased):
        pts = UsdGeom.PointBased(prim).GetPointsAttr().Get(Usd.TimeCode.Default())
        return np.asarray(pts, dtype=np.float64).reshape(-1, 3) if pts is not None else None
    if prim.IsA(UsdGeom.Boundable):
        extent = UsdGeom.Boundable(prim).GetExtentAttr().Get(Usd.TimeCode.Default())
        if extent is None:
            extent = UsdGeom.Boundable.ComputeExtentFromPlugins(UsdGeom.Boundable(prim), Usd.TimeCode.Default())
        if extent is not None and len(extent) == 2:
            lo, hi = np.asarray(extent, dtype=np.float64)
            notes.append(f"{prim.GetPath()}: implicit {prim.GetTypeName()}, bounded by its extent box")
            return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return None


def _dense_offsets(values: object, indices: object, n_points: int) -> np.ndarray:
    """(V, 3) offsets (scene units) of one blend shape or inbetween, scattered through the shape's
    ``pointIndices`` (None or empty: one offset per point, else none)."""
    offsets = np.asarray(values or [], dtype=np.float64).reshape(-1, 3)
    out = np.zeros((n_points, 3))
    if indices is not None and len(indices):
        idx = np.asarray(indices, dtype=np.int64)
        ok = (idx >= 0) & (idx < n_points)
        out[idx[ok][: len(offsets)]] = offsets[: int(ok.sum())]
    elif len(offsets) == n_points:
        out[:] = offsets
    return out


def _blend_shapes(
    prim: Usd.Prim, n_points: int, anim_shapes: list[str], channel: str, notes: list[str]
) -> Morph | None:
    binding = UsdSkel.BindingAPI(prim)
    names = [str(s) for s in (binding.GetBlendShapesAttr().Get() or [])]
    targets = binding.GetBlendShapeTargetsRel().GetForwardedTargets()
    if not names:
        return None
    deltas = np.zeros((len(names), n_points, 3))
    inbetweens: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    stage = prim.GetStage()
    for k, path in enumerate(targets[: len(names)]):
        shape = UsdSkel.BlendShape(stage.GetPrimAtPath(path))
        if not shape:
            notes.append(f"{prim.GetPath()}: blend shape target {path} is not a BlendShape; not bounded")
            continue
        indices = shape.GetPointIndicesAttr().Get()
        deltas[k] = _dense_offsets(shape.GetOffsetsAttr().Get(), indices, n_points)
        # inbetweens (UsdSkel's sub-shapes): weights strictly between knots 0 and 1 or outside them, one per weight
        found = {}
        for inbetween in shape.GetInbetweens():
            weight = inbetween.GetWeight()
            if weight is not None and float(weight) not in (0.0, 1.0) and float(weight) not in found:
                found[float(weight)] = _dense_offsets(inbetween.GetOffsets(), indices, n_points)
        if found:
            weights = np.array(sorted(found))
            inbetweens[k] = (weights, np.stack([found[w] for w in weights]))
    lookup = {name: i for i, name in enumerate(anim_shapes)}
    components = np.array([lookup.get(name, -1) for name in names], dtype=np.int64)
    return Morph(deltas, channel, components, np.zeros(len(names)), inbetweens)


def _influences(query: UsdSkel.SkinningQuery, n_points: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(indices (V, I), weights (V, I)) per point, constant (rigid) influences repeated for every point."""
    result = query.ComputeJointInfluences(Usd.TimeCode.Default())
    if not result:
        return None
    indices, weights = result
    per = query.GetNumInfluencesPerComponent()
    idx = np.asarray(indices, dtype=np.int64).reshape(-1, per)
    wts = np.asarray(weights, dtype=np.float64).reshape(-1, per)
    if query.IsRigidlyDeformed() or len(idx) == 1:
        idx = np.repeat(idx[:1], n_points, axis=0)
        wts = np.repeat(wts[:1], n_points, axis=0)
    if len(idx) != n_points:
        return None
    total = wts.sum(axis=1)
    ok = total > 0
    wts[ok] /= total[ok, None]  # UsdSkel normalizes influences when it reads them; kept for safety
    return idx, wts


def read_stage_meshes(stage: Usd.Stage) -> tuple[dict[str, MeshSet], list[str]]:
    """Per SkelAnimation prim path (the clip names of :mod:`kfusd.io.usd_read`): the meshes its Skeleton deforms.
    Also returns notes that concern no clip."""
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    cache = UsdSkel.Cache()
    out: dict[str, MeshSet] = {}
    general: list[str] = []
    predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    for prim in stage.Traverse(predicate):
        if not prim.IsA(UsdSkel.Root):
            continue
        root = UsdSkel.Root(prim)
        cache.Populate(root, predicate)
        for binding in cache.ComputeSkelBindings(root, predicate):
            skel = binding.GetSkeleton()
            skel_query = cache.GetSkelQuery(skel)
            anim_query = skel_query.GetAnimQuery()
            if not anim_query or not anim_query.GetPrim():
                continue
            clip = str(anim_query.GetPrim().GetPath())
            if clip in out:
                out[clip].notes.append(f"{skel.GetPrim().GetPath()} also plays {clip}; its meshes are not bounded")
                out[clip].complete = False
                continue
            out[clip] = _skeleton_meshes(stage, skel, skel_query, binding, clip, mpu)
    return out, general


def _skeleton_meshes(
    stage: Usd.Stage,
    skel: UsdSkel.Skeleton,
    skel_query: UsdSkel.SkeletonQuery,
    binding: UsdSkel.Binding,
    clip: str,
    mpu: float,
) -> MeshSet:
    joints = [str(j) for j in (skel.GetJointsAttr().Get() or [])]
    index = {name: i for i, name in enumerate(joints)}
    xf = UsdGeom.XformCache(Usd.TimeCode.Default())
    result = MeshSet(meshes=[], meters_per_unit=mpu, to_world=_column(xf.GetLocalToWorldTransform(skel.GetPrim())))
    notes = result.notes
    binds = skel.GetBindTransformsAttr().Get()
    skinnable = binds is not None and len(binds) == len(joints) and len(joints) > 0
    if len(joints) and not skinnable:
        notes.append(f"{skel.GetPrim().GetPath()}: bindTransforms missing or of the wrong length; skinning not bounded")
    inverse_bind_all = np.linalg.inv(np.array([_column(m) for m in binds])) if skinnable else np.zeros((0, 4, 4))
    to_skel = np.linalg.inv(result.to_world)
    anim = UsdSkel.Animation(skel_query.GetAnimQuery().GetPrim())
    anim_shapes = [str(s) for s in (anim.GetBlendShapesAttr().Get() or [])] if anim else []
    channel = f"{clip}.blendShapeWeights"
    for query in binding.GetSkinningTargets():
        prim = query.GetPrim()
        path = str(prim.GetPath())
        pts = _points(prim, notes)
        if pts is None or not len(pts):
            notes.append(f"{path}: no points or extent; not bounded")
            result.complete = False
            continue
        if query.GetSkinningMethod() != UsdSkel.Tokens.classicLinear:
            notes.append(f"{path}: {query.GetSkinningMethod()} skinning is modelled as linear blend skinning")
        mesh_joints = query.GetJointOrder()
        if mesh_joints:
            names = [str(j) for j in mesh_joints]
            if any(n not in index for n in names):
                notes.append(f"{path}: skel:joints names joints the Skeleton lacks; not bounded")
                result.complete = False
                continue
            skin_joints = np.array([index[n] for n in names], dtype=np.int64)
        else:
            skin_joints = np.arange(len(joints), dtype=np.int64)
        infl = _influences(query, len(pts)) if query.HasJointInfluences() and skinnable else None
        morph = _blend_shapes(prim, len(pts), anim_shapes, channel, notes) if query.HasBlendShapes() else None
        if infl is None and morph is not None and not (skinnable and query.HasJointInfluences()):
            # blend shapes only: the prim stays where its own transform puts it
            static = to_skel @ _column(xf.GetLocalToWorldTransform(prim))
            result.meshes.append(Mesh(name=path, positions=pts, morph=morph, static=static, key=path))
            continue
        if infl is None:
            notes.append(f"{path}: joint influences missing or of the wrong size; not bounded")
            result.complete = False
            continue
        indices, weights = infl
        if indices.size and (indices.min() < 0 or indices.max() >= len(skin_joints)):
            notes.append(f"{path}: a joint index is out of range; not bounded")
            result.complete = False
            continue
        skin = Skin(
            joints=skin_joints,
            inverse_bind=inverse_bind_all[skin_joints],
            indices=indices,
            weights=weights,
            bind_shape=_column(query.GetGeomBindTransform(Usd.TimeCode.Default())),
        )
        result.meshes.append(Mesh(name=path, positions=pts, skin=skin, morph=morph, key=path))
    return result


def read_usd_meshes(path: str | Path) -> tuple[dict[str, MeshSet], list[str]]:
    """:func:`read_stage_meshes` of the USD file at ``path`` (opened with every payload loaded)."""
    from kfusd.io.usd_read import open_stage

    stage, notes = open_stage(Path(path))
    sets, general = read_stage_meshes(stage)
    return sets, notes + general
