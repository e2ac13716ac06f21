"""The speed branch's kernels equal what they replaced (issue 17), on real rigs from the corpus:

- :func:`kfusd.mesh_kernels.blend_skin` (linear blend skinning) against the numpy influence loop with ``einsum``
  that :func:`kfusd.mesh.skinned_world_positions` ran before, kept here as the reference;
- :func:`kfusd.kinematics.evaluate_window` (a chunk of times played from the keys around it) against
  :func:`kfusd.interpolate.evaluate` of the whole track, for every interpolation the corpus has.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kfusd.interpolate import evaluate
from kfusd.io.gltf import GltfDocument
from kfusd.io.gltf_mesh import read_gltf_meshes
from kfusd.kinematics import evaluate_window
from kfusd.mesh import joint_world_matrices, morph_weights, morphed_positions, skinned_world_positions

CORPUS = Path(__file__).resolve().parents[1] / ".." / "shared" / "corpus" / "gltf"
SKINNED = ["CesiumMan.glb", "Fox.glb", "RiggedFigure.glb", "RiggedSimple.glb", "SimpleSkin.gltf"]


def _einsum_skin(mesh, mats: np.ndarray, weights: np.ndarray | None) -> np.ndarray:
    """The numpy loop the kernel replaced (skinned meshes, before ``to_world``)."""
    skin = mesh.skin
    p = morphed_positions(mesh, weights)
    p = np.einsum("...ij,...vj->...vi", skin.bind_shape[..., :3, :3], p) + skin.bind_shape[..., None, :3, 3]
    skin_mats = mats[:, skin.joints] @ skin.inverse_bind[None]
    n_times = mats.shape[0]
    out = np.zeros((n_times, p.shape[1], 3))
    for i in range(skin.indices.shape[1]):
        w = skin.weights[:, i]
        used = w != 0
        if not np.any(used):
            continue
        m = skin_mats[:, skin.indices[used, i]]
        pu = np.broadcast_to(p[:, used], (n_times, int(used.sum()), 3))
        moved = np.einsum("tvij,tvj->tvi", m[..., :3, :3], pu) + m[..., :3, 3]
        out[:, used] += w[used, None] * moved
    return out


@pytest.mark.parametrize("name", SKINNED)
def test_blend_skin_equals_the_einsum_loop(name: str) -> None:
    path = CORPUS / name
    clip = GltfDocument.open(path).animations.clips[0]
    meshes = read_gltf_meshes(path)
    times = np.linspace(clip.sample_times()[0], clip.sample_times()[-1], 37)
    mats = joint_world_matrices(clip, times)
    skinned = [m for m in meshes.meshes if m.skin is not None]
    assert skinned
    for mesh in skinned:
        weights = morph_weights(mesh, clip, times)
        ours = skinned_world_positions(mesh, mats, weights, meshes.to_world)
        ref = _einsum_skin(mesh, mats, weights)
        ref = np.einsum("...ij,...vj->...vi", meshes.to_world[:3, :3], ref) + meshes.to_world[None, :3, 3]
        assert ours.shape == ref.shape
        # the same products and sums in einsum's order, no fused multiply-add: bit-equal on numpy 2.4; a few
        # units in the last place where another numpy sums in another order
        scale = max(1.0, float(np.abs(ref).max()))
        assert float(np.abs(ours - ref).max()) <= 1e-14 * scale


@pytest.mark.parametrize("name", ["InterpolationTest.glb", "CesiumMan.glb", "Fox.glb", "AnimatedMorphCube.glb"])
def test_evaluate_window_equals_the_whole_track(name: str) -> None:
    clip = GltfDocument.open(CORPUS / name).animations.clips[0]
    times = clip.sample_times()
    t = np.sort(np.concatenate([times, (times[1:] + times[:-1]) / 2, [times[0] - 1.0, times[-1] + 1.0]]))
    for track in clip.tracks:
        whole = evaluate(track, t)
        for a, b in ((0, 5), (3, 11), (len(t) // 2, len(t) // 2 + 7), (len(t) - 6, len(t)), (0, len(t))):
            chunk = t[a:b]
            got = evaluate_window(track, chunk)
            assert np.array_equal(got, whole[a:b]), (track.id, a, b)


def _numpy_point_distances(parents, T, R, X0, A0, points, mpu, S=None):
    """The numpy point loop :func:`kfusd.kinematics_kernels.worst_point_sq` replaced (one chunk)."""
    from kfusd.kinematics import world_frames

    pts, wts = points
    used = [(p, [k for k in range(3) if np.any(pts[:, p, k] != 0.0)]) for p in range(pts.shape[1])]
    used = [(p, ks) for p, ks in used if np.any(wts[:, p] > 0)]
    unit = bool(np.all(wts[wts > 0] == 1.0))
    X1, A1 = world_frames(parents, T, R, S)
    dx, dy, dz = X1[:, 0] - X0[:, 0], X1[:, 1] - X0[:, 1], X1[:, 2] - X0[:, 2]
    o2 = dx * dx + dy * dy + dz * dz
    w2 = o2 if unit else o2 * (wts.max(axis=1, initial=0.0) ** 2)[:, None]
    for p, ks in used:
        if not ks:
            continue
        vx, vy, vz = dx, dy, dz
        for k in ks:
            o = pts[:, p, k, None]
            vx = vx + o * (A1[k, :, 0] - A0[k, :, 0])
            vy = vy + o * (A1[k, :, 1] - A0[k, :, 1])
            vz = vz + o * (A1[k, :, 2] - A0[k, :, 2])
        d2 = vx * vx + vy * vy + vz * vz
        w2 = np.maximum(w2, d2 if unit else d2 * (wts[:, p] ** 2)[:, None])
    return np.sqrt(w2) * mpu, np.sqrt(o2) * mpu


@pytest.mark.parametrize("name", ["CesiumMan.glb", "RiggedFigure.glb"])
@pytest.mark.parametrize("weighted", [False, True])
def test_point_kernel_equals_the_numpy_loop(name: str, weighted: bool) -> None:
    """The metric's point distances (mesh bound point sets, unit and non-unit weights, with and without scale)
    are bit-equal to the numpy loop."""
    from kfusd.mesh import mesh_point_set
    from kfusd.metric import ErrorMeter, _local_arrays, _point_distances
    from kfusd.points import PointSet

    path = CORPUS / name
    clip = GltfDocument.open(path).animations.clips[0]
    points = mesh_point_set(read_gltf_meshes(path), clip)
    if weighted:
        rng = np.random.default_rng(3)
        points = PointSet(points.local, [rng.uniform(0.2, 1.0, len(w)) for w in points.weight], points.morph_scale_m)
    meter = ErrorMeter(clip, points=points)
    reduced = clip.with_tracks([t.subset(np.arange(0, len(t.times), 3)) for t in clip.tracks])
    values = meter.values(reduced)
    m = len(meter.times)
    for rigid in (False, True) if meter.rigid else (False,):
        T, R, S = _local_arrays(reduced, values, m, rigid)
        X0, A0 = meter._world[0]
        n = X0.shape[2]
        args = (meter.parents, T[:, :, :n], R[:, :, :n], X0, A0, meter._padded, meter.meters_per_unit)
        S0 = None if S is None else S[:, :, :n]
        ours = _point_distances(*args, S0)
        ref = _numpy_point_distances(*args, S0)
        assert np.array_equal(ours[0], ref[0]) and np.array_equal(ours[1], ref[1])
        assert float(ours[0].max()) > 0
