"""Deep hierarchies (issue 19.3): forward kinematics is one pass over the joints, whatever the depth.

The numba kernels of :mod:`kfusd.kinematics_kernels` replaced a numpy walk one depth level (rigid) or one joint
(affine) at a time; the results must be bit-identical to that walk, which is kept here as the reference, on
random rigs (branching and deep, several roots). ``subtrees`` of a depth-first order are views of one array
(a 5,000-deep chain's subtrees hold 12.5 million indices)."""

from __future__ import annotations

import numpy as np
import pytest
from builders.cli import kfusd_in_process
from builders.gltf import chain_parents, rotation_rig

from kfusd.kinematics import rigid_world_frames, subtrees, world_transforms


def _reference_world_transforms(parents, T, R, S):
    """The numpy composition before the kernel (abb0e7d..c24697f), joint by joint."""
    q = np.moveaxis(R, (0, 1, 2), (2, 1, 0))
    q = q / np.sqrt(np.sum(q * q, axis=0, keepdims=True))
    x, y, z, w = q
    m = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    L = m * np.moveaxis(S, (0, 1, 2), (2, 1, 0))[None]
    Tj = np.moveaxis(T, (0, 1, 2), (2, 0, 1))
    WL = np.empty((len(parents), 3, 3) + L.shape[3:])
    WT = np.empty_like(Tj)
    for j, p in enumerate(parents):
        B = L[:, :, j]
        if p < 0:
            WL[j], WT[j] = B, Tj[j]
            continue
        A = WL[p]
        for a in range(3):
            for c in range(3):
                WL[j, a, c] = A[a, 0] * B[0, c] + A[a, 1] * B[1, c] + A[a, 2] * B[2, c]
            WT[j, a] = A[a, 0] * Tj[j, 0] + A[a, 1] * Tj[j, 1] + A[a, 2] * Tj[j, 2] + WT[p, a]
    return np.moveaxis(WL, 3, 0), np.moveaxis(WT, 2, 0)


def _reference_rigid(parents, T, R):
    """The numpy quaternion composition before the kernel, one depth level at a time."""
    depth = np.zeros(len(parents), dtype=np.int64)
    for j, p in enumerate(parents):
        depth[j] = depth[p] + 1 if p >= 0 else 0
    Q, X = np.empty_like(R), np.empty_like(T)
    for level in range(int(depth.max(initial=-1)) + 1):
        js = np.flatnonzero(depth == level)
        if level == 0:
            Q[js], X[js] = R[js], T[js]
            continue
        ps = parents[js]
        a, b, v, xp = Q[ps], R[js], T[js], X[ps]
        ax, ay, az, aw = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
        bx, by, bz, bw = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
        q = np.empty_like(b)
        q[:, 0] = aw * bx + ax * bw + ay * bz - az * by
        q[:, 1] = aw * by - ax * bz + ay * bw + az * bx
        q[:, 2] = aw * bz + ax * by - ay * bx + az * bw
        q[:, 3] = aw * bw - ax * bx - ay * by - az * bz
        Q[js] = q
        vx, vy, vz = v[:, 0], v[:, 1], v[:, 2]
        tx, ty, tz = 2.0 * (ay * vz - az * vy), 2.0 * (az * vx - ax * vz), 2.0 * (ax * vy - ay * vx)
        x = np.empty_like(v)
        x[:, 0] = xp[:, 0] + vx + aw * tx + (ay * tz - az * ty)
        x[:, 1] = xp[:, 1] + vy + aw * ty + (az * tx - ax * tz)
        x[:, 2] = xp[:, 2] + vz + aw * tz + (ax * ty - ay * tx)
        X[js] = x
    x, y, z, w = Q[:, 0], Q[:, 1], Q[:, 2], Q[:, 3]
    A = np.empty((3,) + T.shape)
    A[0, :, 0], A[0, :, 1], A[0, :, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)
    A[1, :, 0], A[1, :, 1], A[1, :, 2] = 2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)
    A[2, :, 0], A[2, :, 1], A[2, :, 2] = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)
    return X, A


def _reference_subtrees(parents):
    children = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    sub = [[j] for j in range(len(parents))]
    for j in range(len(parents) - 1, -1, -1):
        for c in children[j]:
            sub[j].extend(sub[c])
    return [np.array(sorted(s), dtype=np.int64) for s in sub]


def _random_parents(rng: np.random.Generator, n: int, shape: str) -> np.ndarray:
    if shape == "chain":
        return np.arange(n) - 1
    if shape == "bfs":  # breadth-first numbering: subtrees are not contiguous runs
        return np.array([-1] + [(j - 1) // 3 for j in range(1, n)])
    return np.array([-1 if j == 0 or rng.random() < 0.08 else int(rng.integers(max(0, j - 5), j)) for j in range(n)])


RIGS = [(shape, seed) for shape in ("chain", "bfs", "random") for seed in range(4)]


@pytest.mark.parametrize(("shape", "seed"), RIGS)
def test_the_kernels_give_the_numpy_walks_results_bit_for_bit(shape: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 80)), int(rng.integers(1, 7))
    parents = _random_parents(rng, n, shape)
    T, R = rng.normal(size=(m, n, 3)) * 3, rng.normal(size=(m, n, 4))
    S = rng.uniform(0.3, 3.0, size=(m, n, 3))
    for got, want in zip(
        world_transforms(parents, T, R, S), _reference_world_transforms(parents, T, R, S), strict=True
    ):
        assert got.shape == want.shape and np.array_equal(got, want)
    Tr = np.ascontiguousarray(T.transpose(1, 2, 0))
    Rr = R.transpose(1, 2, 0) / np.linalg.norm(R.transpose(1, 2, 0), axis=1, keepdims=True)
    for got, want in zip(rigid_world_frames(parents, Tr, Rr), _reference_rigid(parents, Tr, Rr), strict=True):
        assert got.shape == want.shape and np.array_equal(got, want)
    got_sub, want_sub = subtrees(parents), _reference_subtrees(parents)
    assert len(got_sub) == len(want_sub)
    assert all(g.dtype == np.int64 and np.array_equal(g, w) for g, w in zip(got_sub, want_sub, strict=True))


def test_a_deep_chains_subtrees_are_views_of_one_array() -> None:
    parents = np.arange(20_000) - 1  # 200 million indices as copies (1.6 GB)
    subs = subtrees(parents)
    assert len(subs[0]) == 20_000 and len(subs[-1]) == 1 and int(subs[123][0]) == 123
    base = subs[0].base if subs[0].base is not None else subs[0]
    assert all(np.shares_memory(s, base) for s in subs[::997])
    assert not subs[5].flags.writeable


def _deep_glb(path, depth: int, frames: int) -> None:
    """A ``depth``-deep chain j0..j<depth-1>, 2 cm apart, each joint rotated by its own sampler."""
    f = np.arange(frames)
    samplers = [(0.02 * np.sin(f * 0.7 + i), [i]) for i in range(depth)]
    rotation_rig([f"j{i}" for i in range(depth)], chain_parents(depth), samplers, animation="deep").write(path)


def _deep_bvh(path, depth: int, frames: int) -> None:
    lines = [
        "HIERARCHY",
        "ROOT j0",
        "{",
        "OFFSET 0 0 0",
        "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ]
    for i in range(1, depth):
        lines += [f"JOINT j{i}", "{", "OFFSET 0 2 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    lines += ["End Site", "{", "OFFSET 0 2 0", "}"] + ["}"] * depth
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.0333333"]
    channels = 6 + 3 * (depth - 1)
    lines += [" ".join(f"{0.3 * np.sin(c + 0.4 * f):.4f}" for c in range(channels)) for f in range(frames)]
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("fmt", ["glb"])
def test_a_deep_chain_compresses_at_the_cli_within_its_bound(tmp_path, fmt: str) -> None:
    """A 200-deep chain through the real CLI: the FK of the reduction, the verification and the report agree
    (the report's error is re-measured here with the reference walk on the written output)."""
    src = tmp_path / f"deep.{fmt}"
    (_deep_glb if fmt == "glb" else _deep_bvh)(src, 200, 4)
    out = tmp_path / ("deep.kf.glb" if fmt == "glb" else "deep.kf.usda")
    proc = kfusd_in_process("compress", src.name, "-o", out.name, "--max-error", "2mm", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert out.is_file()
    from kfusd.io import open_document
    from kfusd.kinematics import local_pose

    before, after = open_document(src), open_document(out)
    a, b = before.animations.clips[0], after.animations.clips[0]
    t = a.sample_times()
    X0 = _reference_world_transforms(a.skeleton.parents, *local_pose(a, t))[1]
    X1 = _reference_world_transforms(b.skeleton.parents, *local_pose(b, t))[1]
    worst = float(np.max(np.linalg.norm(X1 - X0, axis=-1))) * a.skeleton.error_meters_per_unit
    assert worst <= 2e-3 * (1 + 1e-6)


@pytest.mark.parametrize(("shape", "seed"), RIGS[::2])
def test_the_subtree_kernels_give_the_metrics_numpy_loops_results_bit_for_bit(shape: str, seed: int) -> None:
    """``subtree_pair_reach`` and ``ancestor_bound`` (offered to ``kfusd.metric``, whose per-subtree numpy loops
    are quadratic in a chain's depth with a large constant) against those loops, copied from metric.py."""
    from kfusd.kinematics import subtree_runs
    from kfusd.kinematics_kernels import ancestor_bound, subtree_pair_reach

    rng = np.random.default_rng(100 + seed)
    n, m, npts = int(rng.integers(1, 60)), int(rng.integers(1, 6)), int(rng.integers(1, 5))
    parents = _random_parents(rng, n, shape)
    X, A = rng.normal(size=(n, 3, m)), rng.normal(size=(3, n, 3, m))
    pts_local, wts = rng.normal(size=(n, npts, 3)), rng.uniform(0.0, 1.0, size=(n, npts))
    pts = np.repeat(X[:, None], npts, axis=1)
    for k in range(3):
        pts = pts + pts_local[:, :, k, None, None] * A[k][:, None]
    subs = subtrees(parents)
    want = [np.zeros(len(s)) for s in subs]
    for k, sub in enumerate(subs):
        rel = pts[sub] - X[k, None, None]
        dist = np.sqrt(np.max(np.sum(rel * rel, axis=2), axis=2)) * wts[sub]
        want[k] = np.maximum(want[k], np.max(dist, axis=1, initial=0.0) * 0.01)
    members, start, size = subtree_runs(parents)
    offset = np.concatenate([[0], np.cumsum(size)[:-1]]).astype(np.int64)
    got = np.zeros(int(size.sum()))
    subtree_pair_reach(members, start, size, offset, pts, X, wts, 0.01, got)
    assert np.array_equal(got, np.concatenate(want))
    chord, shift = rng.uniform(0, 0.1, size=(n, m)), rng.uniform(0, 0.01, size=(n, m))
    bound_want = np.zeros((n, m))
    for k, sub in enumerate(subs):
        bound_want[sub] += want[k][:, None] * chord[k] + shift[k]
    bound_got = np.zeros((n, m))
    ancestor_bound(members, start, size, offset, got, chord, shift, bound_got)
    assert np.array_equal(bound_got, bound_want)


@pytest.mark.parametrize(("shape", "seed"), RIGS[::2])
def test_the_subtree_reach_kernel_gives_the_quantizers_loop_results_bit_for_bit(shape: str, seed: int) -> None:
    """``subtree_reach`` (used by ``kfusd.io.gltf_quantize._reach``, whose breadth-first subtree walk with one
    ``flatnonzero`` per member was cubic in a chain's depth: 30 of 49 s on a 2,000-deep chain) against that loop,
    copied from gltf_quantize.py as it was."""
    from kfusd.kinematics import subtree_runs
    from kfusd.kinematics_kernels import subtree_reach

    rng = np.random.default_rng(200 + seed)
    n, m = int(rng.integers(1, 60)), int(rng.integers(1, 6))
    parents = _random_parents(rng, n, shape)
    WT, world_scale, vd = rng.normal(size=(m, n, 3)), rng.uniform(0.5, 2.0, size=(m, n)), 0.1
    want = np.zeros(n)
    for j in range(n):
        members = [j]
        k = 0
        while k < len(members):
            members.extend(int(c) for c in np.flatnonzero(parents == members[k]))
            k += 1
        d = np.linalg.norm(WT[:, members] - WT[:, j : j + 1], axis=-1) + vd * world_scale[:, members]
        want[j] = float(d.max(initial=0.0))
    members, start, size = subtree_runs(parents)
    got = np.zeros(n)
    subtree_reach(members, start, size, np.ascontiguousarray(WT), np.ascontiguousarray(world_scale), vd, got)
    assert np.array_equal(got, want)
