"""Shared by the USD and glTF writers: rest matrices, unit and up-axis changes, and the bone geometry that makes
a converted rig visible in a viewer.

Matrices here are numpy (4,4) for column vectors (``p' = M @ p``); the USD writer transposes them into Gf's
row-vector layout, the glTF writer flattens them column-major.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from kfusd import quat
from kfusd.kinematics import world_transforms
from kfusd.model import Clip, Joint, Kind, Skeleton, Track

UP_AXES = ("Y", "Z")

Z_UP_TO_Y_UP = quat.axis_angle("X", -np.pi / 2)
"""Rotation taking Z-up coordinates to Y-up ones (-90 degrees about X): +Z becomes +Y, +Y becomes -Z."""
Y_UP_TO_Z_UP = quat.conjugate(Z_UP_TO_Y_UP)
"""The inverse: +90 degrees about X (+Y becomes +Z)."""


def local_matrices(translations: np.ndarray, rotations: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """``T * R * S`` matrices (…,4,4) from translations (…,3), xyzw rotations (…,4) and scales (…,3)."""
    m = np.zeros(translations.shape[:-1] + (4, 4))
    m[..., :3, :3] = quat.to_matrix(rotations) * np.asarray(scales)[..., None, :]
    m[..., :3, 3] = translations
    m[..., 3, 3] = 1.0
    return m


def rest_local_matrices(skeleton: Skeleton) -> np.ndarray:
    """Joint-local rest matrices (J,4,4)."""
    return local_matrices(*skeleton.rest_pose())


def rest_world_matrices(skeleton: Skeleton) -> np.ndarray:
    """Rest matrices (J,4,4) of every joint in skeleton space (the root's parent frame): the bind pose."""
    t, r, s = skeleton.rest_pose()
    wl, wt = world_transforms(skeleton.parents, t[None], r[None], s[None])
    m = np.zeros((len(skeleton), 4, 4))
    m[:, :3, :3] = wl[0]
    m[:, :3, 3] = wt[0]
    m[:, 3, 3] = 1.0
    return m


def skeleton_size(skeleton: Skeleton) -> float:
    """Diagonal of the rest-pose joint bounding box, in scene units (1.0 for a single point or no joints)."""
    pos = rest_world_matrices(skeleton)[:, :3, 3]
    if len(pos) == 0:
        return 1.0
    size = float(np.linalg.norm(pos.max(axis=0) - pos.min(axis=0)))
    return size if size > 0 else 1.0


def scale_units(clip: Clip, factor: float) -> Clip:
    """The clip with every length (rest translations, translation keys and tangents) multiplied by ``factor``.

    ``meters_per_unit`` is divided by ``factor``, so lengths in metres stay the same.
    """
    if factor == 1.0:
        return clip
    joints = [
        replace(j, translation=np.asarray(j.translation, dtype=np.float64) * factor) for j in clip.skeleton.joints
    ]
    skeleton = replace(clip.skeleton, joints=joints, meters_per_unit=clip.skeleton.meters_per_unit / factor)
    tracks = []
    for t in clip.tracks:
        if t.kind == Kind.TRANSLATION:
            t = t.with_keys(
                t.times,
                t.values * factor,
                None if t.in_tangents is None else t.in_tangents * factor,
                None if t.out_tangents is None else t.out_tangents * factor,
            )
        tracks.append(t)
    return replace(clip, skeleton=skeleton, tracks=tracks)


def reorient(clip: Clip, up_axis: str) -> Clip:
    """The clip turned so that ``up_axis`` ("Y" or "Z") is up: a Z-up clip made Y-up is rotated -90 degrees
    about X at its root joints (rest and keys), a Y-up clip made Z-up +90 degrees. World positions rotate with
    it; nothing below the roots changes."""
    up_axis = up_axis.upper()
    if up_axis not in UP_AXES:
        raise ValueError(f"up axis must be 'Y' or 'Z', got {up_axis!r}")
    if clip.skeleton.up_axis.upper() == up_axis:
        return clip
    q = Z_UP_TO_Y_UP if up_axis == "Y" else Y_UP_TO_Z_UP
    roots = {i for i, j in enumerate(clip.skeleton.joints) if j.parent < 0}
    joints = []
    for i, j in enumerate(clip.skeleton.joints):
        if i in roots:
            j = replace(
                j,
                translation=quat.rotate(q, j.translation),
                rotation=quat.normalize(quat.multiply(q, j.rotation)),
            )
        joints.append(j)
    tracks = []
    for t in clip.tracks:
        if t.joint in roots and t.kind in (Kind.ROTATION, Kind.TRANSLATION):
            op = quat.multiply if t.kind == Kind.ROTATION else quat.rotate
            t = t.with_keys(
                t.times,
                op(q, t.values),
                None if t.in_tangents is None else op(q, t.in_tangents),
                None if t.out_tangents is None else op(q, t.out_tangents),
            )
        tracks.append(t)
    skeleton = replace(clip.skeleton, joints=joints, up_axis=up_axis)
    return replace(clip, skeleton=skeleton, tracks=tracks)


def restrict(clip: Clip, keep: list[int] | np.ndarray, *, weights_joint: set[int] | None = None) -> Clip:
    """The clip over the joints ``keep`` plus every ancestor of them (so world transforms are unchanged),
    in the original order. Tracks of other joints are dropped, except weights tracks whose joint is in
    ``weights_joint``: those are kept with joint -1 (weights of the skinned mesh, USD style)."""
    parents = clip.skeleton.parents
    wanted: set[int] = set()
    for j in keep:
        j = int(j)
        while j >= 0 and j not in wanted:
            wanted.add(j)
            j = int(parents[j])
    order = sorted(wanted)
    new_index = {old: new for new, old in enumerate(order)}
    joints = [
        replace(clip.skeleton.joints[old], parent=new_index[int(parents[old])] if parents[old] >= 0 else -1)
        for old in order
    ]
    tracks = []
    for t in clip.tracks:
        if t.kind == Kind.WEIGHTS and (t.joint < 0 or (weights_joint and t.joint in weights_joint)):
            tracks.append(replace(t, joint=-1))
        elif t.joint in new_index:
            tracks.append(replace(t, joint=new_index[t.joint]))
    return replace(clip, skeleton=replace(clip.skeleton, joints=joints), tracks=tracks)


@dataclass
class BoneMesh:
    """Bone geometry in skeleton space at the bind pose: one thin octahedron per parent-child pair."""

    points: np.ndarray
    """(V,3) float64, scene units."""
    triangles: np.ndarray
    """(F,3) int64 vertex indices, counter-clockwise seen from outside."""
    joint_of_point: np.ndarray
    """(V,) int64: the joint each point is rigidly bound to (the bone's parent joint)."""


def bone_mesh(skeleton: Skeleton) -> BoneMesh:
    """Thin octahedral bones from each joint to each of its children, bound to the parent joint.

    The bulge sits at 20% of the bone length with a half-width of 8% of it. Zero-length bones (a child at its
    parent's position) get no geometry. An empty skeleton or one with only zero-length bones gives no points.
    """
    world = rest_world_matrices(skeleton)[:, :3, 3]
    size = skeleton_size(skeleton)
    points: list[np.ndarray] = []
    tris: list[np.ndarray] = []
    owner: list[int] = []
    ring_tris = np.array(
        [[0, 2, 1], [0, 3, 2], [0, 4, 3], [0, 1, 4], [5, 1, 2], [5, 2, 3], [5, 3, 4], [5, 4, 1]], dtype=np.int64
    )
    for child, joint in enumerate(skeleton.joints):
        parent = joint.parent
        if parent < 0:
            continue
        head, tail = world[parent], world[child]
        axis = tail - head
        length = float(np.linalg.norm(axis))
        if length <= 1e-9 * size:
            continue
        d = axis / length
        helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        u = np.cross(d, helper)
        u /= np.linalg.norm(u)
        v = np.cross(d, u)
        centre = head + 0.2 * axis
        r = 0.08 * length
        ring = [centre + r * u, centre + r * v, centre - r * u, centre - r * v]
        base = len(points) * 6
        points.append(np.array([head, *ring, tail]))
        tris.append(ring_tris + base)
        owner.extend([parent] * 6)
    if not points:
        return BoneMesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64))
    return BoneMesh(np.concatenate(points), np.concatenate(tris), np.array(owner, dtype=np.int64))


def union_times(times: list[np.ndarray], tolerance: float = 1e-9) -> np.ndarray:
    """Sorted union of time arrays (seconds), merging times closer than ``tolerance`` seconds."""
    t = np.unique(np.concatenate([np.asarray(a, dtype=np.float64).reshape(-1) for a in times]))
    if len(t) < 2:
        return t
    keep = np.concatenate([[True], np.diff(t) > tolerance])
    return t[keep]


def decompose(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Translation (3,), rotation xyzw (4,), scale (3,) of a (4,4) column-vector matrix, and whether the linear
    part is a rotation times a uniform positive scale. A mirror goes into a negative scale component; shear,
    which T * R * S cannot hold, is dropped."""
    m = np.asarray(matrix, dtype=np.float64)
    linear = m[:3, :3]
    u, sigma, vt = np.linalg.svd(linear)
    rotation = u @ vt
    uniform = bool(np.linalg.det(rotation) > 0 and float(np.ptp(sigma)) <= 1e-9 * float(sigma.max()))
    if np.linalg.det(rotation) < 0:
        u[:, -1] *= -1.0
        rotation = u @ vt
    scale = np.diag(rotation.T @ linear).copy()
    return m[:3, 3].copy(), quat.from_matrix(rotation), scale, uniform


def apply_parent_transform(clip: Clip, matrix: np.ndarray, name: str = "parent") -> Clip:
    """The clip with a fixed parent transform ``matrix`` (4,4, column vectors) put above its root joints, so that
    skeleton-space positions of the result equal ``matrix`` applied to the original's.

    A rotation with uniform positive scale (the usual Xform above a USD Skeleton) is folded into the root joints'
    rest values and keys. Anything else (non-uniform scale, a mirror) becomes a new root joint named ``name``
    (see :func:`add_parent_joint`).
    """
    m = np.asarray(matrix, dtype=np.float64)
    if np.allclose(m, np.eye(4), rtol=0.0, atol=1e-12):
        return clip
    offset, q, scale, uniform = decompose(m)
    if not uniform:
        return add_parent_joint(clip, name, np.zeros(1), m[None])
    s = float(scale.mean())
    roots = {i for i, j in enumerate(clip.skeleton.joints) if j.parent < 0}
    joints = []
    for i, j in enumerate(clip.skeleton.joints):
        if i in roots:
            j = replace(
                j,
                translation=offset + s * quat.rotate(q, j.translation),
                rotation=quat.normalize(quat.multiply(q, j.rotation)),
                scale=s * np.asarray(j.scale, dtype=np.float64),
            )
        joints.append(j)

    def turn(kind: Kind, v: np.ndarray | None, tangent: bool) -> np.ndarray | None:
        if v is None:
            return None
        if kind == Kind.ROTATION:
            return quat.multiply(q, v)
        if kind == Kind.TRANSLATION:
            return s * quat.rotate(q, v) + (0.0 if tangent else offset)
        return s * v

    tracks = []
    for t in clip.tracks:
        if t.joint in roots and t.kind != Kind.WEIGHTS:
            a, b = turn(t.kind, t.in_tangents, True), turn(t.kind, t.out_tangents, True)
            t = t.with_keys(t.times, turn(t.kind, t.values, False), a, b)
        tracks.append(t)
    return replace(clip, skeleton=replace(clip.skeleton, joints=joints), tracks=tracks)


def add_parent_joint(clip: Clip, name: str, times: np.ndarray, matrices: np.ndarray) -> Clip:
    """The clip with a new root joint ``name`` above every old root, posed by ``matrices`` (T,4,4) at ``times``
    (seconds): its rest is the first matrix; with more than one matrix it gets translation, rotation and scale
    tracks (LINEAR, ids ``"<name>/translation"``...), each only if that part changes. Old joint indices shift by 1.
    """
    parts = [decompose(m) for m in np.asarray(matrices, dtype=np.float64)]
    t = np.array([p[0] for p in parts])
    r = quat.make_continuous(np.array([p[1] for p in parts]))
    s = np.array([p[2] for p in parts])
    top = Joint(name, -1, t[0], r[0], s[0])
    joints = [top] + [replace(j, parent=j.parent + 1 if j.parent >= 0 else 0) for j in clip.skeleton.joints]
    tracks = [replace(tr, joint=tr.joint + 1) if tr.joint >= 0 else tr for tr in clip.tracks]
    ids = {tr.id for tr in tracks}
    if len(parts) > 1:
        for kind, values in ((Kind.TRANSLATION, t), (Kind.ROTATION, r), (Kind.SCALE, s)):
            if np.ptp(values, axis=0).max() > 0:
                track_id = f"{name}/{kind.value}"
                while track_id in ids:
                    track_id += "_"
                tracks.insert(0, Track(track_id, 0, kind, times, values))
    return replace(clip, skeleton=replace(clip.skeleton, joints=joints), tracks=tracks)
