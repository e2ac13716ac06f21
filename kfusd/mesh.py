"""What a viewer sees of an animated file: skinned, morphed and rigid meshes, in a neutral form.

Format readers (:mod:`kfusd.io.gltf_mesh`, :mod:`kfusd.io.usd_mesh`) produce a :class:`MeshSet` beside the clips
they animate; this module is pure numpy (no I/O). Conventions:

- Positions, morph deltas and matrices are in the clip skeleton's **scene units**; ``MeshSet.meters_per_unit``
  converts them to metres. Matrices are 4x4, column-vector convention (a point p maps to ``M @ [p, 1]``).
- Joint indices are indices into the clip's :class:`~kfusd.model.Skeleton` (glTF: nodes in the reader's order;
  USD: the Skeleton's joints).
- A joint's world matrix is the product of the local ``T * R * S`` matrices from its root down to it
  (:func:`joint_world_matrices`), times ``MeshSet.to_world`` for USD (the Skeleton prim's local-to-world).

How a vertex is placed (linear blend skinning, exactly as three.js r187 ``SkinnedMesh.applyBoneTransform`` and
UsdSkel do it, morphs applied first as in ``Mesh.getVertexPosition``):

    morphed  = positions + sum_k w_k(t) * deltas_k      (USD inbetweens: piecewise, Morph.inbetweens)
    skinned  = to_world @ sum_i weight_i * (joint_world[joint_i](t) @ inverse_bind_i) @ bind_shape @ morphed
    rigid    = to_world @ joint_world[node](t) @ morphed        (a mesh without skin, under node ``node``)

The error bound's inputs (:func:`joint_point_sets`, :func:`morph_scales`) follow from it. A skinned vertex's
error is ``|sum_i w_i (M'_i - M_i) p|`` with ``sum_i w_i = 1``, so it is at most the largest of the per-joint
errors ``|(M'_i - M_i) p|`` of its influences; ``(M'_i - M_i) p`` is affine in the joint-local point
``inverse_bind_i @ bind_shape @ p``, so its largest norm over a set of points is reached at a vertex of their
convex hull. The hull vertices of each joint's local points are therefore an exact representative set.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kfusd.interpolate import evaluate
from kfusd.kinematics import local_pose, world_transforms
from kfusd.model import Clip, Kind, Skeleton

DEFAULT_MAX_POINTS = 64
"""Most representative points kept per joint by :func:`joint_point_sets` (hull vertices beyond it are thinned by
farthest-point sampling, with the covering radius reported)."""


@dataclass
class Skin:
    """How a mesh's vertices follow joints."""

    joints: np.ndarray
    """(S,) int64: clip joint index of each skin joint (glTF ``skin.joints``, USD ``skel:joints`` mapped)."""
    inverse_bind: np.ndarray
    """(S, 4, 4) float64: bind-space point -> joint-local point (glTF inverseBindMatrices, USD inverse of the
    Skeleton's ``bindTransforms``)."""
    indices: np.ndarray
    """(V, I) int64 into ``joints``: every influence of every vertex (all glTF JOINTS_n sets)."""
    weights: np.ndarray
    """(V, I) float64, as the client plays them: normalized to sum 1 per vertex (three.js
    ``normalizeSkinWeights``: divide by the sum, all-zero -> weight 1 on the first influence)."""
    bind_shape: np.ndarray = field(default_factory=lambda: np.eye(4))
    """(4, 4): mesh space -> bind space (USD ``primvars:skel:geomBindTransform``; identity for glTF)."""


@dataclass
class Morph:
    """Morph targets (glTF) / blend shapes (USD) of one mesh and the weights channel that drives them."""

    deltas: np.ndarray
    """(K, V, 3) float64 position offsets of each target, mesh space, scene units."""
    channel: int | str
    """The weights channel: an ``int`` is the clip joint (glTF node) whose ``weights`` tracks drive it; a ``str``
    is the id of the weights track (USD ``blendShapeWeights``)."""
    components: np.ndarray
    """(K,) int64: which component of the channel's values drives target k (-1: none, weight 0)."""
    defaults: np.ndarray
    """(K,) float64: the weights when no track animates the channel (glTF node/mesh ``weights``, else 0)."""
    inbetweens: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    """USD blend-shape inbetweens by target k: (weights (N,), offsets (N, V, 3)), scene units. The target's
    offset is then UsdSkel's piecewise-linear curve through (0, 0), each (weight, offset) and (1, ``deltas[k]``),
    extended linearly past its first and last knot (``UsdSkelBlendShapeQuery::ComputeSubShapeWeights``)."""


def _knots(morph: Morph, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(weights (N,), offsets (N, V, 3)) of target ``k``'s piecewise-linear curve, sorted by weight."""
    iw, io = morph.inbetweens[k]
    ws = np.concatenate([[0.0, 1.0], np.asarray(iw, dtype=np.float64)])
    offs = np.concatenate([np.zeros_like(morph.deltas[k : k + 1]), morph.deltas[k : k + 1], io])
    order = np.argsort(ws, kind="stable")
    return ws[order], offs[order]


def target_offsets(morph: Morph, weights: np.ndarray) -> np.ndarray:
    """(T, V, 3) summed offset of every target at weights (T, K): ``weights @ deltas``, with inbetween targets
    on their piecewise-linear curve (:attr:`Morph.inbetweens`)."""
    w = np.asarray(weights, dtype=np.float64)
    plain = w.copy()
    plain[:, list(morph.inbetweens)] = 0.0
    out = np.einsum("tk,kvc->tvc", plain, morph.deltas)
    for k in morph.inbetweens:
        ws, offs = _knots(morph, k)
        seg = np.clip(np.searchsorted(ws, w[:, k], side="right"), 1, len(ws) - 1)
        a = (w[:, k] - ws[seg - 1]) / (ws[seg] - ws[seg - 1])
        out += (1.0 - a)[:, None, None] * offs[seg - 1] + a[:, None, None] * offs[seg]
    return out


def unit_weight_lengths(morph: Morph) -> np.ndarray:
    """(K, V) the largest distance a vertex moves per unit of each target's weight: ``|deltas|``, or with
    inbetweens the steepest segment of the target's curve."""
    lengths = np.linalg.norm(morph.deltas, axis=2)
    for k in morph.inbetweens:
        ws, offs = _knots(morph, k)
        slopes = np.diff(offs, axis=0) / np.diff(ws)[:, None, None]
        lengths[k] = np.linalg.norm(slopes, axis=2).max(axis=0)
    return lengths


@dataclass
class Mesh:
    """One drawable set of vertices (a glTF primitive, a USD Mesh or PointBased prim)."""

    name: str
    """Readable and unique within its :class:`MeshSet` (``"<node or prim>/<primitive>"``)."""
    positions: np.ndarray
    """(V, 3) float64 rest (bind-pose) vertex positions, mesh space, scene units (dequantized)."""
    node: int = -1
    """Clip joint whose world matrix places an unskinned mesh (its glTF node; -1: none, static)."""
    skin: Skin | None = None
    morph: Morph | None = None
    static: np.ndarray = field(default_factory=lambda: np.eye(4))
    """(4, 4) mesh space -> ``node`` space (or world when ``node`` is -1) for an unskinned mesh (USD: the mesh
    prim's transform below its joint; identity for glTF)."""
    key: str = ""
    """The mesh's address in its file: glTF ``"<node>/<mesh>/<primitive>"`` (indices, as three.js's
    ``parser.associations`` name it), USD the prim path."""


@dataclass
class MeshSet:
    """Every mesh a clip's skeleton moves, and what could not be read."""

    meshes: list[Mesh]
    meters_per_unit: float = 1.0
    """Scene units to metres (USD ``metersPerUnit``, 1 for glTF)."""
    to_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    """(4, 4) skeleton space -> world (USD: the Skeleton prim's local-to-world; identity for glTF, whose joint
    matrices are world matrices already)."""
    notes: list[str] = field(default_factory=list)
    """What the reader could not read (Draco- or meshopt-compressed primitives, ...) and what it assumed."""
    complete: bool = True
    """False when a mesh could not be read: a bound built from this set does not cover it."""


@dataclass
class PointSet:
    """Representative points of what one joint's motion moves (see :func:`joint_point_sets`)."""

    points: np.ndarray
    """(N, 3) float64 in the joint's local frame, **world metres**: the world offset of point n from the joint
    at rest is ``R_rest @ points[n]`` with ``R_rest`` the rotation part of the joint's rest world matrix
    (polar decomposition), so node scales, ``metersPerUnit`` and the Skeleton prim's xform are included."""
    weights: np.ndarray
    """(N,) float64 in (0, 1]: the largest skin weight with which the vertex behind each point follows the joint
    (1 for rigid meshes). A vertex's error is at most ``sum_i w_i e_i <= max_i e_i`` over its influences i,
    so a test of every point's error against the bound, weights ignored, bounds the mesh."""
    radius_m: float = 0.0
    """Every local point of the joint not in ``points`` lies within this distance (metres) of a kept one, so its
    error exceeds the worst kept point's by at most ``radius_m`` times the joint's world rotation chord
    ``2 sin(theta/2)`` (0: the kept points are all hull vertices, exact)."""
    vertices: int = 0
    """How many (mesh, vertex) influences the set represents."""


# --------------------------------------------------------------------------------------------- playback


def _matrices(WL: np.ndarray, WT: np.ndarray) -> np.ndarray:
    """(..., 4, 4) homogeneous matrices from linear parts (..., 3, 3) and translations (..., 3)."""
    out = np.zeros(WL.shape[:-2] + (4, 4))
    out[..., :3, :3] = WL
    out[..., :3, 3] = WT
    out[..., 3, 3] = 1.0
    return out


def joint_world_matrices(clip: Clip, times: np.ndarray) -> np.ndarray:
    """(T, J, 4, 4) world (skeleton-space) matrices of every joint of ``clip`` at ``times`` (seconds), scene units,
    evaluated with the format's interpolation (untouched channels at rest)."""
    T, R, S = local_pose(clip, np.asarray(times, dtype=np.float64))
    return _matrices(*world_transforms(clip.skeleton.parents, T, R, S))


def rest_world_matrices(skeleton: Skeleton) -> np.ndarray:
    """(J, 4, 4) world (skeleton-space) matrices of every joint in the rest pose, scene units."""
    t, r, s = skeleton.rest_pose()
    return _matrices(*world_transforms(skeleton.parents, t[None], r[None], s[None]))[0]


def _apply(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Points p (..., V, 3) through matrices m (..., 4, 4) (broadcast over leading axes)."""
    return np.einsum("...ij,...vj->...vi", m[..., :3, :3], p) + m[..., None, :3, 3]


def morph_weights(mesh: Mesh, clip: Clip, times: np.ndarray) -> np.ndarray | None:
    """(T, K) weights of ``mesh``'s morph targets at ``times`` as ``clip`` plays them (defaults where no track
    animates the channel); None without morph targets."""
    morph = mesh.morph
    if morph is None:
        return None
    times = np.asarray(times, dtype=np.float64)
    values = None
    for track in clip.tracks:
        if track.kind != Kind.WEIGHTS:
            continue
        if (isinstance(morph.channel, str) and track.id == morph.channel) or (
            not isinstance(morph.channel, str) and track.joint == morph.channel
        ):
            values = evaluate(track, times)  # the last track wins, as a player applies channels in order
    out = np.broadcast_to(morph.defaults, (len(times), len(morph.defaults))).copy()
    if values is not None:
        ok = (morph.components >= 0) & (morph.components < values.shape[1])
        out[:, ok] = values[:, morph.components[ok]]
        out[:, morph.components < 0] = 0.0
    return out


def morphed_positions(mesh: Mesh, weights: np.ndarray | None) -> np.ndarray:
    """(T, V, 3) mesh-space positions with morph targets applied (``weights`` (T, K)); (1, V, 3) without."""
    if mesh.morph is None or weights is None:
        return mesh.positions[None]
    return mesh.positions[None] + target_offsets(mesh.morph, weights)


def skinned_world_positions(
    mesh: Mesh,
    joint_world_matrices: np.ndarray,
    morph_weights: np.ndarray | None = None,
    to_world: np.ndarray | None = None,
) -> np.ndarray:
    """(T, V, 3) world positions of every vertex of ``mesh``, scene units, for joint world matrices (T, J, 4, 4)
    (:func:`joint_world_matrices`) and morph weights (T, K) (:func:`morph_weights`; None: rest positions).

    Skinned meshes: linear blend skinning as three.js and UsdSkel do it (module docstring), morphs first.
    Unskinned meshes follow their node rigidly (a static mesh, ``node`` -1, stays put). ``to_world``: the
    skeleton-to-world matrix (``MeshSet.to_world``; default identity)."""
    J = joint_world_matrices
    n_times = J.shape[0]
    if mesh.skin is not None:
        p, skin_mats, indices, weights = _skin_inputs(mesh, J, morph_weights)
        out = np.zeros((n_times, p.shape[1], 3))
        from kfusd.mesh_kernels import blend_skin  # numba: imported when used, not at start-up

        blend_skin(p, skin_mats, indices, weights, out)
    else:
        p = morphed_positions(mesh, morph_weights)  # (T or 1, V, 3)
        base = _apply(mesh.static, p)
        if mesh.node >= 0:
            out = _apply(J[:, mesh.node], np.broadcast_to(base, (n_times,) + base.shape[1:]))
        else:
            out = np.broadcast_to(base, (n_times,) + base.shape[1:]).copy()
    if to_world is not None and not np.array_equal(to_world, _IDENTITY):  # the identity: the same values, skipped
        out = _apply(to_world, out)
    return out


_IDENTITY = np.eye(4)


def _skin_inputs(
    mesh: Mesh, joint_world_matrices: np.ndarray, morph_weights: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What the skinning kernels take for a skinned ``mesh``: its points with morphs and bind shape applied
    (T or 1, V, 3), the skinning matrices ``joint world @ inverse bind`` (T, S, 4, 4), influence indices and
    weights (V, I); contiguous, float64 (indices int64)."""
    skin = mesh.skin
    p = _apply(skin.bind_shape, morphed_positions(mesh, morph_weights))
    skin_mats = joint_world_matrices[:, skin.joints] @ skin.inverse_bind[None]
    return (
        np.ascontiguousarray(p, dtype=np.float64),
        np.ascontiguousarray(skin_mats, dtype=np.float64),
        np.ascontiguousarray(skin.indices, dtype=np.int64),
        np.ascontiguousarray(skin.weights, dtype=np.float64),
    )


def mesh_world_positions(mesh_set: MeshSet, clip: Clip, times: np.ndarray) -> dict[str, np.ndarray]:
    """World positions (T, V, 3) in **metres** of every mesh of ``mesh_set`` as ``clip`` plays it at ``times``,
    by mesh name."""
    mats = joint_world_matrices(clip, times)
    out = {}
    for mesh in mesh_set.meshes:
        world = skinned_world_positions(mesh, mats, morph_weights(mesh, clip, times), mesh_set.to_world)
        out[mesh.name] = world * mesh_set.meters_per_unit
    return out


# --------------------------------------------------------------------------------------------- the bound's inputs


def _polar(linear: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, P) with linear = R @ P, R a rotation (or a reflection for mirrored frames), P symmetric positive."""
    u, s, vt = np.linalg.svd(linear)
    return u @ vt, vt.T @ np.diag(s) @ vt


def hull_points(points: np.ndarray) -> np.ndarray:
    """Indices of the vertices of the convex hull of ``points`` (N, 3) (all of them when the hull is flat or
    there are at most 4 points)."""
    n = len(points)
    if n <= 4:
        return np.arange(n)
    try:
        from scipy.spatial import ConvexHull, QhullError

        try:
            return np.sort(ConvexHull(points).vertices)
        except QhullError:  # flat or degenerate: keep the extreme points along the principal axes
            centred = points - points.mean(axis=0)
            _, _, vt = np.linalg.svd(centred, full_matrices=False)
            proj = centred @ vt.T
            if proj.shape[1] >= 2 and np.ptp(proj[:, 1]) > 1e-12 * max(1.0, np.ptp(proj[:, 0])):
                try:
                    return np.sort(ConvexHull(proj[:, :2]).vertices)
                except QhullError:
                    pass
            return np.unique([int(np.argmin(proj[:, 0])), int(np.argmax(proj[:, 0]))])
    except ImportError:  # pragma: no cover - scipy is a dependency
        return np.arange(n)


def farthest_points(points: np.ndarray, k: int) -> tuple[np.ndarray, float]:
    """``k`` indices of ``points`` (N, 3) chosen by farthest-point sampling (starting from the point farthest
    from the centroid), and the covering radius: every point lies within it of a chosen one."""
    n = len(points)
    if n <= k:
        return np.arange(n), 0.0
    first = int(np.argmax(np.sum((points - points.mean(axis=0)) ** 2, axis=1)))
    chosen = [first]
    dist = np.sqrt(np.sum((points - points[first]) ** 2, axis=1))
    for _ in range(k - 1):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.sqrt(np.sum((points - points[nxt]) ** 2, axis=1)))
    return np.sort(np.array(chosen)), float(dist.max())


def _local_point_lists(mesh_set: MeshSet, skeleton: Skeleton) -> dict[int, list[tuple[np.ndarray, np.ndarray]]]:
    """Per joint: lists of (points (N, 3) in the joint's local frame in world metres, weights (N,))."""
    rest = rest_world_matrices(skeleton)
    to_world = mesh_set.to_world
    mpu = mesh_set.meters_per_unit
    frames = {}

    def frame(j: int) -> np.ndarray:
        """P_j * metres: joint-local units -> local frame in world metres."""
        if j not in frames:
            world = to_world[:3, :3] @ (rest[j, :3, :3] if j >= 0 else np.eye(3))
            frames[j] = _polar(world)[1] * mpu
        return frames[j]

    out: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    for mesh in mesh_set.meshes:
        shapes = [mesh.positions]
        if mesh.morph is not None:  # each target fully on, alone (see joint_point_sets)
            lo = np.minimum(mesh.morph.defaults, 0.0)
            hi = np.maximum(mesh.morph.defaults, 1.0)
            for k in range(len(mesh.morph.deltas)):
                for w in {float(lo[k]), float(hi[k])} - {0.0}:
                    shapes.append(mesh.positions + w * mesh.morph.deltas[k])
                if k in mesh.morph.inbetweens:  # and at each inbetween
                    shapes.extend(mesh.positions + o for o in mesh.morph.inbetweens[k][1])
        if mesh.skin is not None:
            skin = mesh.skin
            bound = [_apply(skin.bind_shape, s) for s in shapes]
            for s_index in range(len(skin.joints)):
                j = int(skin.joints[s_index])
                mask = (skin.indices == s_index) & (skin.weights > 0)
                verts = np.flatnonzero(mask.any(axis=1))
                if not len(verts):
                    continue
                w = np.max(np.where(mask[verts], skin.weights[verts], 0.0), axis=1)
                local = np.concatenate([_apply(skin.inverse_bind[s_index], b[verts]) for b in bound])
                out.setdefault(j, []).append((local @ frame(j).T, np.tile(w, len(bound))))
        else:
            local = np.concatenate([_apply(mesh.static, s) for s in shapes])
            out.setdefault(mesh.node, []).append((local @ frame(mesh.node).T, np.ones(len(local))))
    return out


def joint_point_sets(
    mesh_set: MeshSet, skeleton: Skeleton, max_points: int = DEFAULT_MAX_POINTS
) -> dict[int, PointSet]:
    """Per joint that moves a mesh: the representative points of everything it moves (:class:`PointSet`).

    A skinned vertex gives a point to every joint that influences it (weight > 0): the vertex in that joint's
    local frame (``inverse_bind @ bind_shape @ p``), in world metres (node scales above the joint, the skeleton's
    ``to_world`` and ``meters_per_unit`` applied through the polar decomposition of the rest world matrix; a
    scale animated later is not seen). A rigid mesh gives its vertices to its node. Morphed meshes add each
    target's vertices at its extreme weights (0 and 1, or the default), one target at a time: exact for one
    active target, and for several the extra motion of a joint's points is at most the joint's rotation chord
    times the sum of the other targets' displacements.

    Only the convex hull's vertices are kept (exact: see the module docstring); above ``max_points`` they are
    thinned by farthest-point sampling and ``radius_m`` says how far the dropped ones lie from a kept one.
    Joints that move no mesh are absent (the metric keeps its virtual points for them). Key -1 holds the
    vertices of meshes under no joint (never animated).
    """
    out = {}
    for j, parts in _local_point_lists(mesh_set, skeleton).items():
        pts = np.concatenate([p for p, _ in parts])
        wts = np.concatenate([w for _, w in parts])
        keep = hull_points(pts)
        radius = 0.0
        if len(keep) > max_points:
            sub, radius = farthest_points(pts[keep], max_points)
            keep = keep[sub]
        out[j] = PointSet(pts[keep], wts[keep], radius, len(pts))
    return out


def morph_scales(mesh_set: MeshSet, skeleton: Skeleton) -> dict[int | str, np.ndarray]:
    """Per weights channel (``Morph.channel``): (C,) the largest world displacement in **metres** that a unit
    weight of each component causes, over every mesh it drives, through every scale above the mesh (node scales,
    skin matrices at rest, ``to_world``, ``meters_per_unit``). A weight error ``dw`` moves a vertex by at most
    ``sum_c |dw_c| * scale_c`` (``max |dw| * sum(scale)`` when all components share one bound); C is one more
    than the largest component used."""
    rest = rest_world_matrices(skeleton)
    mpu = mesh_set.meters_per_unit
    out: dict[int | str, np.ndarray] = {}
    for mesh in mesh_set.meshes:
        morph = mesh.morph
        if morph is None or not len(morph.deltas):
            continue
        if mesh.skin is not None:
            skin = mesh.skin
            # linear map of each influence at rest: to_world * joint rest world * inverse bind * bind shape
            lin = (
                mesh_set.to_world[:3, :3]
                @ rest[skin.joints, :3, :3]
                @ skin.inverse_bind[:, :3, :3]
                @ skin.bind_shape[:3, :3]
            )
            gain = np.linalg.norm(lin, ord=2, axis=(1, 2))  # (S,) largest stretch of each influence
            used = np.where(skin.weights > 0, gain[skin.indices], 0.0)
            per_vertex_gain = used.max(axis=1)  # the convex combination stretches no more than its largest
            disp = unit_weight_lengths(morph) * per_vertex_gain[None]
        else:
            node = rest[mesh.node, :3, :3] if mesh.node >= 0 else np.eye(3)
            lin = mesh_set.to_world[:3, :3] @ node @ mesh.static[:3, :3]
            disp = unit_weight_lengths(morph) * np.linalg.norm(lin, ord=2)
        per_target = disp.max(axis=1) * mpu  # (K,)
        size = int(morph.components.max(initial=-1)) + 1
        scale = np.zeros(size)
        for k, c in enumerate(morph.components):
            if c >= 0:
                scale[c] = max(scale[c], per_target[k])
        prev = out.get(morph.channel)
        if prev is not None:
            n = max(len(prev), size)
            scale = np.maximum(np.pad(prev, (0, n - len(prev))), np.pad(scale, (0, n - size)))
        out[morph.channel] = scale
    return out


@dataclass
class VertexError:
    """The worst vertex distance between two playbacks of the same meshes."""

    max_m: float
    """Metres (0 when there are no meshes or times)."""
    mesh: str | None
    """``Mesh.name`` of the worst vertex."""
    vertex: int | None
    """Its index in the mesh."""
    time: float | None
    """Seconds."""


def vertex_error(
    mesh_set: MeshSet, original: Clip, reduced: Clip, times: np.ndarray, reduced_matrices: np.ndarray | None = None
) -> VertexError:
    """The largest world distance (metres) of any vertex of ``mesh_set`` between ``original`` and ``reduced``
    played at ``times`` (seconds), with the format's interpolation and no storage rounding (pass the stored clip
    to measure what a player decodes). Meshes are played one at a time (memory: one mesh x times).
    ``reduced_matrices``: (T, J, 4, 4) joint world matrices to skin ``reduced``'s side with instead of kfusd's
    playback of its joints (e.g. three.js's, from unnormalized stored rotations); its weights come from ``reduced``."""
    times = np.asarray(times, dtype=np.float64)
    worst = VertexError(0.0, None, None, None)
    if not len(times):
        return worst
    ma = joint_world_matrices(original, times)
    mb = joint_world_matrices(reduced, times) if reduced_matrices is None else reduced_matrices
    to_world = mesh_set.to_world
    for mesh in mesh_set.meshes:
        wa, wb = morph_weights(mesh, original, times), morph_weights(mesh, reduced, times)
        if mesh.skin is not None:  # a running maximum over both skinnings: no (T, V, 3) positions kept
            from kfusd.mesh_kernels import skin_distance_max

            pa, sa, indices, weights = _skin_inputs(mesh, ma, wa)
            pb, sb, _, _ = _skin_inputs(mesh, mb, wb)
            transform = to_world is not None and not np.array_equal(to_world, _IDENTITY)
            world = np.ascontiguousarray(_IDENTITY if to_world is None else to_world, dtype=np.float64)
            found, t, v = skin_distance_max(
                pa, sa, pb, sb, indices, weights, world, transform, float(mesh_set.meters_per_unit)
            )
        else:
            d = np.linalg.norm(
                skinned_world_positions(mesh, ma, wa, to_world) - skinned_world_positions(mesh, mb, wb, to_world),
                axis=2,
            )
            d *= mesh_set.meters_per_unit
            found, (t, v) = (float(d.max()), np.unravel_index(int(np.argmax(d)), d.shape)) if d.size else (-1.0, (0, 0))
        if found > worst.max_m:
            worst = VertexError(float(found), mesh.name, int(v), float(times[t]))
    return worst


def point_arrays(
    mesh_set: MeshSet, clip: Clip, max_points: int = DEFAULT_MAX_POINTS
) -> tuple[list[np.ndarray], list[np.ndarray], dict[str, np.ndarray]]:
    """The mesh bound for one clip in the shape of the metric's point-set seam (``kfusd.points.PointSet(local,
    weight, morph_scale_m)``): per joint of ``clip.skeleton`` the points (N_j, 3) in the joint's local frame in
    **joint-local units** (``world = L_j @ p + t_j`` in scene units), their weights (N_j,), and per weights-track
    id of ``clip`` the metres per unit weight of each component (:func:`morph_scales`).

    Every joint gets its origin; a joint that moves a mesh gets its :func:`joint_point_sets` points too (the hull,
    converted back from world metres through the rest stretch). Weights are all 1: a skinned vertex's error is
    ``|sum_i w_i dM_i p| <= max_i |dM_i p|`` (the skin weights sum to 1), so the bound is the unweighted largest
    point error. Multiplying each point's error by its skin weight would bound only ``max_i w_i |dM_i p|``, which
    can be up to (influences per vertex) times smaller than the vertex's error."""
    skeleton = clip.skeleton
    sets = joint_point_sets(mesh_set, skeleton, max_points)
    rest = rest_world_matrices(skeleton)
    local: list[np.ndarray] = []
    for j in range(len(skeleton)):
        pts = [np.zeros((1, 3))]
        ps = sets.get(j)
        if ps is not None:
            stretch = _polar(mesh_set.to_world[:3, :3] @ rest[j, :3, :3])[1] * mesh_set.meters_per_unit
            pts.append(np.linalg.solve(stretch, ps.points.T).T)
        local.append(np.concatenate(pts))
    weight = [np.ones(len(p)) for p in local]
    scales = morph_scales(mesh_set, skeleton)
    morph: dict[str, np.ndarray] = {}
    for track in clip.tracks:
        if track.kind != Kind.WEIGHTS:
            continue
        scale = scales.get(track.id) if track.id in scales else scales.get(track.joint)
        if scale is None:
            continue
        out = np.zeros(track.components)
        n = min(len(scale), track.components)
        out[:n] = scale[:n]
        morph[track.id] = out
    return local, weight, morph


def morph_uniform_scales(mesh_set: MeshSet, skeleton: Skeleton) -> dict[int | str, float]:
    """Per weights channel: the metres a vertex moves at most when every component's weight is off by at most 1,
    ``max_v sum_k |delta_k(v)|`` through the same scales as :func:`morph_scales`. A uniform weight error bound
    ``eps`` then keeps every vertex within ``eps`` times this; it is at most ``sum(morph_scales(...))`` and much
    smaller where targets move different vertices (MorphStressTest: 1.0 m against 8.0 m)."""
    rest = rest_world_matrices(skeleton)
    out: dict[int | str, float] = {}
    for mesh in mesh_set.meshes:
        morph = mesh.morph
        if morph is None or not len(morph.deltas):
            continue
        lengths = unit_weight_lengths(morph)  # (K, V)
        if mesh.skin is not None:
            skin = mesh.skin
            lin = (
                mesh_set.to_world[:3, :3]
                @ rest[skin.joints, :3, :3]
                @ skin.inverse_bind[:, :3, :3]
                @ skin.bind_shape[:3, :3]
            )
            gain = np.linalg.norm(lin, ord=2, axis=(1, 2))
            per_vertex = np.where(skin.weights > 0, gain[skin.indices], 0.0).max(axis=1)
        else:
            node = rest[mesh.node, :3, :3] if mesh.node >= 0 else np.eye(3)
            per_vertex = np.full(
                lengths.shape[1], np.linalg.norm(mesh_set.to_world[:3, :3] @ node @ mesh.static[:3, :3], ord=2)
            )
        driven = morph.components >= 0
        total = float((lengths[driven].sum(axis=0) * per_vertex).max(initial=0.0)) * mesh_set.meters_per_unit
        out[morph.channel] = max(out.get(morph.channel, 0.0), total)
    return out


def mesh_point_set(mesh_set: MeshSet, clip: Clip, max_points: int = DEFAULT_MAX_POINTS):
    """The mesh bound of one clip as the metric's seam takes it (:class:`kfusd.points.PointSet`, label "mesh"):
    :func:`point_arrays` (joint origins and hull points in joint-local units, weights 1, morph metres per unit
    weight by weights-track id). Pass it as ``points`` to :func:`kfusd.reduce.bounded.reduce_bounded` or
    :class:`kfusd.metric.ErrorMeter`; keep their default where ``mesh_set`` has no meshes or is incomplete."""
    from kfusd.points import PointSet

    local, weight, morph = point_arrays(mesh_set, clip, max_points)
    return PointSet(local, weight, morph, label="mesh")


def mesh_weight_bound(mesh_set: MeshSet, clip: Clip, max_error_m: float) -> float | None:
    """The weight error that keeps every morphed vertex of ``clip`` within ``max_error_m`` metres when every
    component of every weights track errs by at most it: ``max_error_m`` over the largest
    :func:`morph_uniform_scales` of the channels the clip animates. None when the clip animates no morph."""
    uniform = morph_uniform_scales(mesh_set, clip.skeleton)
    scales = [
        uniform[key]
        for track in clip.tracks
        if track.kind == Kind.WEIGHTS
        for key in ((track.id,) if track.id in uniform else (track.joint,))
        if key in uniform and uniform[key] > 0
    ]
    return max_error_m / max(scales) if scales else None
