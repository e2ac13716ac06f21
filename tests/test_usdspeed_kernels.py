""":func:`kfusd.mesh_kernels.skin_distance_max` (the worst skinned vertex between two playbacks, a running maximum)
equals what :func:`kfusd.mesh.vertex_error` computes with numpy for a skinned mesh: both playbacks skinned by
:func:`kfusd.mesh.skinned_world_positions` (morphs, bind shape, :func:`~kfusd.mesh_kernels.blend_skin`,
``to_world``), ``np.linalg.norm(pa - pb, axis=2) * meters_per_unit``, its ``max`` and ``argmax``: the same
distance bit for bit, at the same time and vertex, on real skinned rigs (glTF and USD), with their own
``to_world`` and with a rotated, scaled and moved one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kfusd.io import open_document
from kfusd.mesh import _apply, joint_world_matrices, morph_weights, morphed_positions, skinned_world_positions
from kfusd.mesh_kernels import skin_distance_max

CORPUS = Path(__file__).resolve().parents[1] / ".." / "shared" / "corpus"
RIGS = ["gltf/CesiumMan.glb", "gltf/RiggedFigure.glb", "usd/openusd_skinnedArm.usda", "usd/RiggedSimple.usdz"]

_TURN = np.array(
    [[0.0, -2.0, 0.0, 0.3], [2.0, 0.0, 0.0, -1.25], [0.0, 0.0, 2.0, 7.5], [0.0, 0.0, 0.0, 1.0]]
)  # 90 degrees about z, scale 2, moved: a to_world that is not the identity


def _mesh_sets(doc, clip):
    sets = doc.mesh_set() if hasattr(doc, "mesh_set") else doc.mesh_sets()[clip.name]
    return sets


def _numpy_worst(mesh, ma, mb, wa, wb, to_world, mpu) -> tuple[float, int, int]:
    pa = skinned_world_positions(mesh, ma, wa, to_world)
    pb = skinned_world_positions(mesh, mb, wb, to_world)
    d = np.linalg.norm(pa - pb, axis=2) * mpu
    t, v = np.unravel_index(int(np.argmax(d)), d.shape)
    return float(d.max()), int(t), int(v)


def _kernel_worst(mesh, ma, mb, wa, wb, to_world, mpu) -> tuple[float, int, int]:
    skin = mesh.skin
    inputs = []
    for mats, weights in ((ma, wa), (mb, wb)):
        p = _apply(skin.bind_shape, morphed_positions(mesh, weights))
        inputs += [
            np.ascontiguousarray(p, dtype=np.float64),
            np.ascontiguousarray(mats[:, skin.joints] @ skin.inverse_bind[None]),
        ]
    transform = to_world is not None and not np.array_equal(to_world, np.eye(4))
    world = np.ascontiguousarray(np.eye(4) if to_world is None else to_world, dtype=np.float64)
    index = np.ascontiguousarray(skin.indices, dtype=np.int64)
    weight = np.ascontiguousarray(skin.weights, dtype=np.float64)
    best, t, v = skin_distance_max(*inputs, index, weight, world, transform, float(mpu))
    return float(best), int(t), int(v)


@pytest.mark.parametrize("name", RIGS)
def test_skin_distance_max_equals_the_numpy_measurement(name: str) -> None:
    path = CORPUS / name
    doc = open_document(path)
    clip = doc.animations.clips[0]
    mesh_set = _mesh_sets(doc, clip)
    skinned = [m for m in mesh_set.meshes if m.skin is not None]
    assert skinned, f"{name}: no skinned mesh"
    span = clip.sample_times()
    times = np.linspace(span[0], span[-1], 23)
    shifted = np.clip(times + 0.37 * (span[-1] - span[0] + 1.0) / 23, span[0], span[-1])
    ma, mb = joint_world_matrices(clip, times), joint_world_matrices(clip, shifted)
    for to_world in (mesh_set.to_world, _TURN @ mesh_set.to_world):
        for mesh in skinned:
            wa, wb = morph_weights(mesh, clip, times), morph_weights(mesh, clip, shifted)
            ref = _numpy_worst(mesh, ma, mb, wa, wb, to_world, mesh_set.meters_per_unit)
            got = _kernel_worst(mesh, ma, mb, wa, wb, to_world, mesh_set.meters_per_unit)
            assert ref[0] > 0.0
            assert got == ref, f"{name} {mesh.name}: kernel {got} != numpy {ref}"


def test_skin_distance_max_ties_keep_the_first_and_nan_wins() -> None:
    """Equal distances everywhere: the first (t, v), as argmax; a NaN position: returned as the maximum, as
    ``max`` propagates it; no vertices: (-inf, -1, -1)."""
    n_t, n_v = 3, 4
    p = np.zeros((1, n_v, 3))
    a = np.tile(np.eye(4), (n_t, 1, 1, 1))
    b = a.copy()
    b[..., 0, 3] = 0.5  # every vertex moved 0.5 along x at every time
    idx, w = np.zeros((n_v, 1), dtype=np.int64), np.ones((n_v, 1))
    assert skin_distance_max(p, a, p, b, idx, w, np.eye(4), False, 2.0) == (1.0, 0, 0)
    b[2, 0, 1, 3] = np.nan
    best, t, v = skin_distance_max(p, a, p, b, idx, w, np.eye(4), False, 2.0)
    assert np.isnan(best) and (t, v) == (2, 0)
    empty = np.zeros((1, 0, 3))
    none = skin_distance_max(
        empty, a, empty, b, np.zeros((0, 1), dtype=np.int64), np.zeros((0, 1)), np.eye(4), False, 1.0
    )
    assert none == (-np.inf, -1, -1)
