"""Write a neutral :class:`~kfusd.model.Clip` as a new UsdSkel file (.usda, .usdc, .usd or .usdz).

Layout (``<clip>`` is the clip name made a valid prim name)::

    /<clip>            SkelRoot, the defaultPrim
    /<clip>/Skeleton   Skeleton: joints (paths such as "Hips/Spine"), restTransforms (joint-local rest),
                       bindTransforms (skeleton-space rest, the bind pose), skel:animationSource
    /<clip>/Animation  SkelAnimation with every sample of every track; the clip's provenance (``Clip.prior``) in
                       ``customData["kfusd"]``, as :mod:`kfusd.io.usd_write` records it
    /<clip>/Bones      a skinned Mesh of thin octahedral bones, each rigidly bound to its parent joint, so that
                       viewers show the motion (omitted with ``with_rig_geometry=False`` or when every bone has
                       zero length)

Animation: the SkelAnimation covers every joint that has a translation, rotation or scale track, in skeleton
order. ``rotations`` (``quatf[]``), ``translations`` (``float3[]``) and ``scales`` (``half3[]``) each carry one
time sample per key of their group (see :func:`kfusd.convert.regroup.regroup`, applied here); joints without
a track in a channel hold their rest value. A channel with no track at all is written as a constant default
value: UsdSkel needs all three channels to pose the skeleton (it ignores an animation without ``scales``).
Weights tracks become ``blendShapeWeights``, their components in track order, named ``shape0``, ``shape1``...
in ``blendShapes`` (no BlendShape prims are made: the bone mesh has no shapes to drive).

Time: ``timeCodesPerSecond`` = ``framesPerSecond`` = the clip's frame rate (a BVH "Frame Time: .0083333" is 120);
a clip without one gets the rate of its key spacing when every key sits on such a frame grid, else 24. When
the key times sit on that frame grid the time codes are frame indices (BVH frame k at code k); otherwise
codes are seconds * timeCodesPerSecond. ``startTimeCode``/``endTimeCode`` span the keys.

Units and orientation: ``metersPerUnit`` defaults to the clip skeleton's own (for BVH the reader's guess:
CMU/cgspeed files come out as 0.0254/0.45 = 0.05644 m per unit, values untouched); ``upAxis`` defaults to the
skeleton's own ("Y" for BVH and glTF). Asking for other units rescales lengths so metres are kept; asking for
the other up axis turns the root joints by 90 degrees about X.

Output is written atomically and is byte-identical for identical input and options.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from kfusd import __version__, limits
from kfusd.convert.regroup import regroup
from kfusd.convert.rig import bone_mesh, reorient, rest_local_matrices, rest_world_matrices, scale_units
from kfusd.errors import UsageError
from kfusd.io.atomic import atomic_path
from kfusd.model import Clip, Kind, Skeleton, Track, checked_prior
from kfusd.provenance import DIGEST_KEY, usd_digest

if TYPE_CHECKING:  # usd-core is imported where a USD file is written or named (start-up time of every command)
    from pxr import Sdf, Usd, UsdSkel

USD_EXTENSIONS = (".usda", ".usdc", ".usd", ".usdz")
DEFAULT_TIME_CODES_PER_SECOND = 24.0
"""USD's own default, used for clips that state no frame rate and whose keys sit on no frame grid."""
BONE_COLOR = (0.85, 0.62, 0.25)
USDZ_ENTRY_DATE = (2000, 1, 1, 0, 0, 0)
"""Date and time (local, as zip stores it) written for the layer inside a .usdz, so that packages are reproducible."""

PRIOR_KEY = "kfusd"
"""The SkelAnimation customData key of the provenance, as :data:`kfusd.io.usd_read.PRIOR_KEY` reads it (equal,
checked by tests/test_suite_imports.py): not imported from there, since kfusd.io.usd_read imports usd-core at its
top and this module is imported by every ``kfusd`` command."""
_NP_TYPE = {Kind.ROTATION: np.float32, Kind.TRANSLATION: np.float32, Kind.SCALE: np.float16}


def write_usd(
    clip: Clip,
    dest: str | Path,
    *,
    meters_per_unit: float | None = None,
    up_axis: str | None = None,
    with_rig_geometry: bool = True,
) -> None:
    """Write ``clip`` to ``dest`` as a new UsdSkel stage; the format follows the extension (see the module).

    ``meters_per_unit``: the file's unit in metres (default: the skeleton's). ``up_axis``: "Y" or "Z"
    (default: the skeleton's). ``with_rig_geometry``: add the skinned bone mesh. Raises UsageError for an
    extension that is not .usda, .usdc, .usd or .usdz or for a bad option.
    """
    dest = Path(dest)
    ext = dest.suffix.lower()
    if ext not in USD_EXTENSIONS:
        raise UsageError(dest, f"not a USD file name: expected one of {', '.join(USD_EXTENSIONS)}")
    mpu = clip.skeleton.meters_per_unit if meters_per_unit is None else float(meters_per_unit)
    if not (np.isfinite(mpu) and mpu > 0):
        raise UsageError(dest, f"meters per unit must be a positive number, got {meters_per_unit!r}")
    up = (up_axis or clip.skeleton.up_axis or "Y").upper()
    if up not in ("Y", "Z"):
        raise UsageError(dest, f"up axis must be Y or Z, got {up_axis!r}")
    clip = scale_units(clip, clip.skeleton.meters_per_unit / mpu)
    clip = reorient(clip, up)
    clip = regroup(clip, "usd")
    layer = build_layer(clip, with_rig_geometry=with_rig_geometry)
    _save(layer, dest)


def joint_paths(skeleton: Skeleton) -> list[str]:
    """UsdSkel joint tokens: each joint's name made a valid identifier (the part after any "/"), prefixed by
    its parent's path; siblings with equal identifiers get "_2", "_3"..."""
    from pxr import Tf

    paths: list[str] = []
    used: set[str] = set()
    for joint in skeleton.joints:
        leaf = Tf.MakeValidIdentifier(joint.name.rsplit("/", 1)[-1] or "joint")
        prefix = paths[joint.parent] + "/" if joint.parent >= 0 else ""
        path = prefix + leaf
        n = 2
        while path in used:
            path = f"{prefix}{leaf}_{n}"
            n += 1
        used.add(path)
        paths.append(path)
    return paths


def check_joint_paths(skeleton: Skeleton, source: str | os.PathLike[str], source_bytes: int) -> None:
    """InputError naming ``source`` (the file the skeleton was read from, ``source_bytes`` long with its buffers)
    when the UsdSkel joint paths of ``skeleton`` (:func:`joint_paths`, written twice: the Skeleton's and the
    SkelAnimation's ``joints``) add up to more than :data:`kfusd.limits.JOINT_PATH_CHARS_PER_BYTE` characters per
    byte of ``source`` plus :data:`~kfusd.limits.JOINT_PATH_CHARS_FREE`: the limit the BVH reader applies
    (:mod:`kfusd.io.bvh`). The sum grows with the square of a chain's depth, so a small glTF holding a deep node
    chain would make a huge USD file (a 10,000-deep chain: 3.2 GB). Linear in the joints; nothing is written."""
    limits.check_joint_paths(
        source,
        [len(j.name.rsplit("/", 1)[-1] or "joint") for j in skeleton.joints],
        [j.parent for j in skeleton.joints],
        source_bytes,
        "the joints' full paths of this skeleton",
        prefix="cannot write it as USD: ",
    )


def time_codes(times: np.ndarray, frame_rate: float | None) -> tuple[float, np.ndarray]:
    """``(timeCodesPerSecond, codes)`` for key times in seconds (see the module docstring)."""
    times = np.asarray(times, dtype=np.float64)
    rate = float(frame_rate) if frame_rate and frame_rate > 0 else None
    if rate is None:
        d = np.diff(np.unique(times))
        guess = round(1.0 / float(d.min())) if len(d) and d.min() > 0 else 0
        if 1 <= guess <= 1000 and _grid_frames(times, float(guess)) is not None:
            rate = float(guess)
        else:
            return DEFAULT_TIME_CODES_PER_SECOND, times * DEFAULT_TIME_CODES_PER_SECOND
    frames = _grid_frames(times, rate)
    return rate, (frames if frames is not None else times * rate)


def _grid_frames(times: np.ndarray, rate: float) -> np.ndarray | None:
    """Frame indices (float) when every time is k * dt for one dt within 0.1% of 1/rate, to 1e-3 frame."""
    k = np.round(times * rate)
    kk = float(np.dot(k, k))
    if kk == 0.0:
        return k if np.all(np.abs(times) * rate < 1e-3) else None
    dt = float(np.dot(times, k)) / kk
    if abs(dt * rate - 1.0) > 1e-3 or np.max(np.abs(times - k * dt)) * rate > 1e-3:
        return None
    return k


def _prim_name(name: str, fallback: str) -> str:
    """``name`` made a valid prim name; of a path such as "/Root/Anim" (a USD clip name) its first element."""
    from pxr import Tf

    name = next((part for part in name.split("/") if part), "")
    ident = Tf.MakeValidIdentifier(name) if name else ""
    return ident if ident and ident != "_" else fallback


def _gf_rows(m: np.ndarray) -> np.ndarray:
    """Column-vector (…,4,4) matrices in Gf's row-vector layout."""
    return np.ascontiguousarray(np.swapaxes(m, -1, -2))


def build_layer(clip: Clip, *, with_rig_geometry: bool = True) -> Sdf.Layer:
    """An anonymous layer holding the UsdSkel scene of an already regrouped (``regroup(clip, "usd")``) clip."""
    from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

    vt_array = {Kind.ROTATION: Vt.QuatfArray, Kind.TRANSLATION: Vt.Vec3fArray, Kind.SCALE: Vt.Vec3hArray}
    skeleton = clip.skeleton
    layer = Sdf.Layer.CreateAnonymous(".usda")
    stage = Usd.Stage.Open(layer)
    root_path = Sdf.Path("/" + _prim_name(clip.name, "Clip"))  # "<clip>" or the first element of "/Root/Anim"
    root = UsdSkel.Root.Define(stage, root_path)
    stage.SetDefaultPrim(root.GetPrim())
    UsdGeom.SetStageMetersPerUnit(stage, skeleton.meters_per_unit)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if skeleton.up_axis.upper() == "Z" else UsdGeom.Tokens.y)
    layer.documentation = f"Written by kfusd {__version__} from clip {clip.name!r}"

    all_times = np.unique(np.concatenate([t.times for t in clip.tracks])) if clip.tracks else np.zeros(1)
    tcps, codes = time_codes(all_times, clip.frame_rate)
    code_of = dict(zip(all_times.tolist(), codes.tolist(), strict=True))
    stage.SetTimeCodesPerSecond(tcps)
    stage.SetFramesPerSecond(tcps)
    stage.SetStartTimeCode(float(codes.min()))
    stage.SetEndTimeCode(float(codes.max()))

    paths = joint_paths(skeleton)
    skel = UsdSkel.Skeleton.Define(stage, root_path.AppendChild("Skeleton"))
    skel.CreateJointsAttr(Vt.TokenArray(paths))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(_gf_rows(rest_local_matrices(skeleton))))
    bind = rest_world_matrices(skeleton)
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(_gf_rows(bind)))

    anim = UsdSkel.Animation.Define(stage, root_path.AppendChild("Animation"))
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    joint_tracks = [t for t in clip.tracks if t.kind != Kind.WEIGHTS and t.joint >= 0]
    animated = sorted({t.joint for t in joint_tracks})
    column = {j: c for c, j in enumerate(animated)}
    anim.CreateJointsAttr(Vt.TokenArray([paths[j] for j in animated]))
    rest_t, rest_r, rest_s = skeleton.rest_pose()
    rest = {Kind.TRANSLATION: rest_t, Kind.ROTATION: rest_r, Kind.SCALE: rest_s}
    creators = {
        Kind.TRANSLATION: anim.CreateTranslationsAttr,
        Kind.ROTATION: anim.CreateRotationsAttr,
        Kind.SCALE: anim.CreateScalesAttr,
    }
    samples: list[tuple[Sdf.Path, np.ndarray, np.ndarray, type]] = []
    for kind in (Kind.TRANSLATION, Kind.ROTATION, Kind.SCALE):
        tracks = [t for t in joint_tracks if t.kind == kind]
        base = rest[kind][animated]
        if kind == Kind.ROTATION:
            base = base / np.linalg.norm(base, axis=-1, keepdims=True)
        if not tracks:
            creators[kind](vt_array[kind].FromNumpy(np.ascontiguousarray(base, dtype=_NP_TYPE[kind])))
            continue
        times = _shared_times(tracks)
        values = np.broadcast_to(base, (len(times),) + base.shape).copy()
        for t in tracks:
            v = t.values
            if kind == Kind.ROTATION:
                v = v / np.linalg.norm(v, axis=-1, keepdims=True)
            values[:, column[t.joint]] = v
        attr = creators[kind]()
        samples.append((attr.GetPath(), times, values.astype(_NP_TYPE[kind]), vt_array[kind]))

    weights = [t for t in clip.tracks if t.kind == Kind.WEIGHTS]
    if weights:
        count = sum(t.components for t in weights)
        anim.CreateBlendShapesAttr(Vt.TokenArray([f"shape{k}" for k in range(count)]))
        times = _shared_times(weights)
        values = np.concatenate([t.values for t in weights], axis=1).astype(np.float32)
        samples.append((anim.CreateBlendShapeWeightsAttr().GetPath(), times, values, Vt.FloatArray))

    with Sdf.ChangeBlock():
        for path, times, values, vt_type in samples:
            for t, v in zip(times.tolist(), values, strict=True):
                layer.SetTimeSample(path, code_of[t], vt_type.FromNumpy(v))
    if clip.prior is not None:  # provenance, as the USD adapter records it (kfusd.io.usd_write; no None in USD)
        keys = [  # the samples as written, shaped as the reader hashes them: (time codes, elements, components)
            (path.name, np.array([code_of[t] for t in times.tolist()]), v[..., None] if v.ndim == 2 else v)
            for path, times, v, _ in samples
        ]
        prior = {k: v for k, v in checked_prior(clip.prior).items() if v is not None}
        anim.GetPrim().SetCustomDataByKey(PRIOR_KEY, {**prior, DIGEST_KEY: usd_digest(keys)})

    if with_rig_geometry:
        _add_bones(stage, root_path.AppendChild("Bones"), skel, skeleton)
    return layer


def _shared_times(tracks: list[Track]) -> np.ndarray:
    times = tracks[0].times
    for t in tracks[1:]:
        if not np.array_equal(t.times, times):
            raise ValueError(f"track {t.id} does not share the key times of group {t.group}: regroup the clip first")
    return times


def _add_bones(stage: Usd.Stage, path: Sdf.Path, skel: UsdSkel.Skeleton, skeleton: Skeleton) -> None:
    from pxr import Gf, UsdGeom, UsdSkel, Vt

    bones = bone_mesh(skeleton)
    if len(bones.points) == 0:
        return
    mesh = UsdGeom.Mesh.Define(stage, path)
    points = bones.points.astype(np.float32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(bones.triangles), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(bones.triangles.reshape(-1).astype(np.int32)))
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([points.min(axis=0), points.max(axis=0)])))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([Gf.Vec3f(*BONE_COLOR)]))
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointIndicesPrimvar(False, 1).Set(Vt.IntArray.FromNumpy(bones.joint_of_point.astype(np.int32)))
    binding.CreateJointWeightsPrimvar(False, 1).Set(Vt.FloatArray.FromNumpy(np.ones(len(points), dtype=np.float32)))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))


def _save(layer: Sdf.Layer, dest: Path) -> None:
    """Export ``layer`` to ``dest`` atomically; a .usdz packages a .usdc of the same stem."""
    if dest.suffix.lower() != ".usdz":
        with atomic_path(dest) as tmp:
            if not layer.Export(str(tmp)):
                raise OSError(f"{dest}: usd-core could not write the layer")
        return
    from pxr import Sdf

    inner_name = _prim_name(dest.stem, "scene") + ".usdc"
    with tempfile.TemporaryDirectory(prefix="kfusd-usdz-") as folder:
        inner = Path(folder) / inner_name
        if not layer.Export(str(inner)):
            raise OSError(f"{dest}: usd-core could not write the layer")
        # the zip entry's date is the file's mtime in local time: pin it so the package bytes never change
        stamp = time.mktime(USDZ_ENTRY_DATE + (0, 0, -1))
        os.utime(inner, (stamp, stamp))
        with atomic_path(dest) as tmp:
            writer = Sdf.ZipFileWriter.CreateNew(str(tmp))
            writer.AddFile(str(inner), inner_name)
            if not writer.Save():
                raise OSError(f"{dest}: usd-core could not write the package")
