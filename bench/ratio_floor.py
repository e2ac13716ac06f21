"""Is issue 5's "half of gltf-transform's keys at its own measured error" reachable by a subset of the samples?

Issue 5 asks that, at the max world-space error E that ``gltf-transform resample`` (default tolerance 1e-4)
measures, kfusd keeps at most half as many keys. This bench asks whether any output that keeps a *subset of the
original samples*, played with the format's own interpolation (LINEAR: slerp for rotations, lerp otherwise), can
do that, or whether the data itself puts a floor above 0.5. Per file:

1. ``gltf-transform resample IN OUT`` (``bench/common.py``); its keys and its max world-space error E, measured
   as ``bench/peers.py`` does (``common.compare``: every original sample time, moving nodes and their 3 virtual
   points at 10 cm, kfusd's metric). Keys are those of the channels that move in the original (peers.py's
   "keys" column).
2. kfusd at E: ``kfusd.reduce.bounded.reduce_bounded(clip, max_error_m=E)`` on each animation as kfusd's glTF
   reader gives it, and the same with ``refit=True`` (key values refit: no longer a subset).
3. The *alone floor*. For each key-sharing group (in glTF a sampler; here every group is one channel), the
   fewest keys that group can keep when it is the ONLY reduced group (every other track exact) and the clip
   still verifies within E (to 1e-6 relative: ``SLACK``) with kfusd's exact metric
   (:class:`kfusd.metric.ErrorMeter`: world space, joints and virtual points, every sample time, after storage
   rounding). Summed over the moving groups. Two searches:

   - ``floor`` (exact per group): with only one channel changed, each sample's world error depends only on
     that channel's played value at that sample, so it is computed in closed form from the original's world
     transforms: a local rotation change D = R' R^-1 at joint j moves every point p of j's subtree (joints and
     virtual points) by ``|W_parent (D - I) W_parent^-1 (x_p - x_j)|`` (``2 |u x v|`` for a rigid parent, u the
     vector part of D), a translation change d by ``|W_parent d|`` (it matches the meter to float rounding:
     the meter also rounds every track to float32, which adds about 1e-7 relative). An edge (keep keys i and
     k, drop all between) is feasible when every check sample strictly between them is within E. First, the
     inside of runs that their two outer neighbours reproduce within ``--free`` x E (default 1e-5: holds,
     exactly linear stretches) is dropped, as kfusd's ``free_runs`` does (without it, CMU's constant finger
     channels cost a minute each of quadratic scan). Then edges over the remaining candidate keys are tested
     span by span from each start: every span up to ``--dense`` (64), then ~6% steps up to ``--max-span``
     (1024), until an edge costs more than ``--stop`` x E (4). The fewest-keys path over all feasible tested
     edges is found by dynamic programming (exact on that graph). Holding a single key is tried for 4
     candidate values (first, last, middle, nearest the mean). The chosen keys are then verified with the real
     ErrorMeter; if rounding makes them fail, the edge threshold is lowered by 1e-7 relative steps until they
     pass. Measured on the default files: ``--dense 256`` or ``--stop 16`` change no count; ``--free 0``
     changes none on CesiumMan, Fox and CMU's channels but its two constant-finger ones (there it takes a
     minute each and finds 7 keys, not 3: its probes above 64 are spaced in keys, not in candidates).
   - ``kf-level`` (kfusd's own selection family): the planner of ``kfusd/reduce/planner.py`` (``Planner``,
     ``select_keys`` at multiplier levels m = 2^(k/8) on kfusd's per-track base tolerances at E) searched for
     that one group alone: gallop up from m = 1 by doublings while the alone clip verifies, then bisect; the
     fewest keys of any verified level. It shows what kfusd's uniform local tolerance leaves against the
     per-group world-space optimum.

Why the alone floor is (approximately) a floor for any subset solution at E: in a combined solution every
reduced channel adds its own displacement to the points below it; to first order a point's world error is the
sum over the channels above it of each one's displacement, so if channel g alone already needs N_g keys to keep
its own displacement within E, keeping fewer in a combined solution makes its own displacement exceed E
somewhere, and the others must cancel it there (same time, opposite direction) for the total to stay within E.
This is not a proof: errors of different channels can cancel (a parent's and a child's rotation error can
oppose); and ``floor`` is the fewest keys over the edges its scan tested (candidate keys after the pre-pass,
spans probed above ``--dense``, none beyond the first edge that costs more than ``--stop`` x E, though a longer
edge can in principle be feasible again), so a group's true alone minimum may be a little lower. As a check, the bench
counts the groups where gltf-transform's or kfusd's combined solution keeps fewer keys than the group's
``floor``: each such group is a place where the floor does not hold. gltf-transform's output is itself a subset
solution at E, so its per-group keys are an upper bound of what a group needs there.

    python bench/ratio_floor.py [--only CesiumMan Fox cmu_01_03] [--stop 4] [--max-span 1024] [--no-level]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import CORPUS, GltfFile, channel_moves, compare, gltf_transform_resample, node_tools_present  # noqa: E402
from peers import CMU_CLIPS, EXACT_M, TINY_M, corpus_files  # noqa: E402

from kfusd import quat  # noqa: E402
from kfusd.convert import convert  # noqa: E402
from kfusd.interpolate import evaluate, slerp  # noqa: E402
from kfusd.metric import ErrorMeter  # noqa: E402
from kfusd.model import Clip, Interpolation, Kind, Track  # noqa: E402
from kfusd.options import (
    DEFAULT_MAX_WEIGHT_ERROR,  # noqa: E402
    DEFAULT_VIRTUAL_DISTANCE_M,  # noqa: E402
)
from kfusd.reduce.bounded import reduce_bounded  # noqa: E402
from kfusd.reduce.budget import hierarchy_budget, subtrees, track_tolerances  # noqa: E402
from kfusd.reduce.build import assemble  # noqa: E402
from kfusd.reduce.groups import prepare_groups  # noqa: E402
from kfusd.reduce.planner import LEVEL_STEP, Planner, multiplier_grid  # noqa: E402
from kfusd.reduce.reach import DEFAULT_MAX_SPAN  # noqa: E402
from kfusd.storage import stored_track  # noqa: E402

DEFAULT_FILES = ("CesiumMan", "Fox", "cmu_01_03")
SLACK = 1e-6
"""The floors verify within E (1 + SLACK): E is gltf-transform's error measured by ``common.compare``, and the
channel that sets it, alone, measures E again with ErrorMeter only up to float rounding (e.g. 4.8e-9 relative on
Fox's Walk). Without the slack that channel's own gltf-transform keys would read as "below the floor"."""
_WORK_ELEMENTS = 1 << 21
"""Largest (edges x samples x points) block evaluated at once in the edge scan (x3 float64 each)."""


# ------------------------------------------------------------------------------------------------ keys


def moving_ids(original: GltfFile, a: int) -> dict[str, Kind]:
    """Track ids (and kinds) of the channels of animation ``a`` that move in the original (peers.py's rule)."""
    return {ch.track.id: ch.track.kind for ch in original.animations[a].channels if channel_moves(ch.track)}


def gt_keys_by_track(original: GltfFile, output: GltfFile) -> dict[tuple[int, str], int]:
    """Keys a tool's output keeps per moving original track (animation index, track id); 0 where it dropped it.
    Nodes are matched as ``common.compare`` matches them (by the node keys of ``GltfFile``)."""
    by_key = {k: i for i, k in enumerate(output.node_keys)}
    to_original = {by_key[k]: n for n, k in enumerate(original.node_keys) if k in by_key}
    out: dict[tuple[int, str], int] = {}
    for a, anim in enumerate(original.animations):
        moving = moving_ids(original, a)
        target = {(ch.node, ch.path): ch.track.id for ch in anim.channels if ch.track.id in moving}
        for tid in moving:
            out[(a, tid)] = 0
        peer = output.animation_named(anim.name, a)
        for ch in peer.channels if peer is not None else []:
            tid = target.get((to_original.get(ch.node), ch.path))
            if tid is not None:
                out[(a, tid)] = ch.keys
    return out


# ------------------------------------------------------------------------------------------------ exact alone floor


@dataclass
class _Geometry:
    """What one channel's change does to the world: the parent's world linear map and the subtree's points."""

    rigid: bool
    mpu: float
    w_parent: np.ndarray
    """(M, 3, 3): columns are the images of the parent's local axes (identity for a root)."""
    v: np.ndarray | None
    """(M, P, 3): subtree points (joints and virtual points) minus the joint's origin, in the parent's frame
    (W_parent^-1 applied); None for translations (every point moves alike)."""


def _world(meter: ErrorMeter) -> tuple[np.ndarray, np.ndarray]:
    """The original's world positions (J, 3, M) and axes (3, J, 3, M), all chunks joined."""
    chunks = meter.original_world
    return np.concatenate([x for _, x, _ in chunks], axis=-1), np.concatenate([a for _, _, a in chunks], axis=-1)


def _geometry(meter: ErrorMeter, world: tuple[np.ndarray, np.ndarray], track: Track) -> _Geometry:
    X, A = world
    j = track.joint
    parent = int(meter.parents[j])
    m = X.shape[-1]
    wp = np.broadcast_to(np.eye(3), (m, 3, 3)).copy() if parent < 0 else np.transpose(A[:, parent], (2, 1, 0)).copy()
    v = None
    if track.kind == Kind.ROTATION:
        sub = subtrees(meter.parents)[j]
        d = meter.virtual_distance_m / meter.meters_per_unit
        pts = [X[sub]] + ([X[sub] + d * A[k, sub] for k in range(3)] if d > 0 else [])
        rel = np.transpose(np.concatenate(pts, axis=0), (2, 0, 1)) - X[j].T[:, None, :]  # (M, P, 3)
        v = np.einsum("mij,mpj->mpi", np.linalg.inv(wp), rel)
    return _Geometry(meter.rigid, meter.meters_per_unit, wp, v)


def _errors(geo: _Geometry, kind: Kind, pred: np.ndarray, target: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """World-space error (metres) at check samples ``idx`` (any shape S) when the channel plays ``pred`` (S, C)
    instead of ``target`` (S, C): the worst point of the subtree (rotation) or the joint's shift (translation)."""
    if kind == Kind.TRANSLATION:
        diff = pred - target
        if not geo.rigid:
            diff = np.einsum("...ij,...j->...i", geo.w_parent[idx], diff)
        return np.sqrt(np.sum(diff * diff, axis=-1)) * geo.mpu
    dq = quat.multiply(quat.normalize(pred), quat.conjugate(target))
    u = dq[..., None, :3]
    v = geo.v[idx]
    c = np.cross(u, v)
    if geo.rigid:
        e2 = 4.0 * np.sum(c * c, axis=-1)
    else:
        e = 2.0 * dq[..., None, 3:] * c + 2.0 * np.cross(u, c)  # (D - I) v
        e = np.einsum("...ij,...pj->...pi", geo.w_parent[idx], e)
        e2 = np.sum(e * e, axis=-1)
    return np.sqrt(e2.max(axis=-1)) * geo.mpu


@dataclass
class _Channel:
    track: Track
    geo: _Geometry
    keys: np.ndarray
    """Key values as stored (what the meter plays)."""
    target: np.ndarray
    """The original's values at the meter's times (M, C), rotations unit length."""
    times: np.ndarray
    check_of_key: np.ndarray


def _channel(meter: ErrorMeter, world: tuple[np.ndarray, np.ndarray], track: Track) -> _Channel:
    target = evaluate(track, meter.times)
    if track.kind == Kind.ROTATION:
        target = quat.normalize(target)
    cok = np.searchsorted(meter.times, track.times)
    return _Channel(track, _geometry(meter, world, track), stored_track(track).values, target, meter.times, cok)


def _edge_costs(ch: _Channel, i: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Worst world error (metres) over the check samples strictly between keys i and k (k > i), per edge."""
    cok = ch.check_of_key
    a, b = cok[i], cok[k]
    width = int((b - a - 1).max(initial=0))
    out = np.zeros(len(i))
    if width <= 0:
        return out
    points = 1 if ch.geo.v is None else ch.geo.v.shape[1]
    step = max(1, _WORK_ELEMENTS // (width * points))
    tk = ch.track.times
    for s in range(0, len(i), step):
        ii, kk, aa, bb = i[s : s + step], k[s : s + step], a[s : s + step], b[s : s + step]
        idx = aa[:, None] + 1 + np.arange(width)[None, :]
        inside = idx < bb[:, None]
        idx = np.minimum(idx, len(ch.times) - 1)
        u = np.clip((ch.times[idx] - tk[ii][:, None]) / (tk[kk] - tk[ii])[:, None], 0.0, 1.0)
        k0, k1 = ch.keys[ii][:, None, :], ch.keys[kk][:, None, :]
        pred = slerp(k0, k1, u) if ch.track.kind == Kind.ROTATION else k0 + u[..., None] * (k1 - k0)
        err = _errors(ch.geo, ch.track.kind, pred, ch.target[idx], idx)
        out[s : s + step] = np.where(inside, err, 0.0).max(axis=1)
    return out


def _constant_candidates(ch: _Channel) -> list[int]:
    keys = ch.keys
    if ch.track.kind == Kind.ROTATION:
        mean = quat.normalize(np.sum(quat.make_continuous(keys), axis=0))
        near = int(np.argmax(np.abs(keys @ mean))) if np.all(np.isfinite(mean)) else 0
    else:
        near = int(np.argmin(np.max(np.abs(keys - keys.mean(axis=0)), axis=-1)))
    return sorted({0, len(keys) - 1, len(keys) // 2, near})


def _constant_cost(ch: _Channel, k: int) -> float:
    m = len(ch.times)
    worst = 0.0
    for s in range(0, m, 4096):
        idx = np.arange(s, min(s + 4096, m))
        pred = np.broadcast_to(ch.keys[k], (len(idx), ch.keys.shape[1]))
        worst = max(worst, float(_errors(ch.geo, ch.track.kind, pred, ch.target[idx], idx).max(initial=0.0)))
    return worst


def _free_runs(ch: _Channel, eps: float) -> np.ndarray:
    """Candidate keys (sorted, ends included): every key except the inside of runs that the run's two outer
    neighbours reproduce within ``eps`` metres (holds and exactly linear stretches; kfusd's
    ``selection.free_runs`` with this bench's exact world cost). Keeps long holds from costing a quadratic
    scan."""
    n = ch.track.keys
    if n <= 2:
        return np.arange(n)
    inner = np.arange(1, n - 1)
    removable = np.zeros(n, dtype=bool)
    removable[1:-1] = _edge_costs(ch, inner - 1, inner + 1) <= eps
    while True:
        edges = np.diff(np.concatenate([[0], removable.astype(np.int8), [0]]))
        a, b = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
        a, b = a[b > a], b[b > a]
        if not len(a):
            break
        bad = _edge_costs(ch, a - 1, b + 1) > eps
        if not bad.any():
            break
        removable[(a[bad] + b[bad]) // 2] = False
    return np.flatnonzero(~removable)


def _spans(n: int, max_span: int, dense: int) -> list[int]:
    """Spans scanned from each start key: every span up to ``dense``, then ~6% steps up to ``max_span``."""
    top = min(max_span, n - 1)
    spans = list(range(2, min(dense, top) + 1))
    d = spans[-1] if spans else 1
    while d < top:
        d = min(max(d + 1, int(d * 1.0625)), top)
        spans.append(d)
    return spans


def _fewest_keys(n: int, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Fewest-keys path from key 0 to key n-1 over edges (src -> dst, src < dst; i -> i+1 always present)."""
    order = np.argsort(src, kind="stable")
    src, dst = src[order], dst[order]
    starts = np.searchsorted(src, np.arange(n + 1))
    dist = np.full(n, np.iinfo(np.int64).max // 2, dtype=np.int64)
    prev = np.full(n, -1, dtype=np.int64)
    dist[0] = 1
    for i in range(n - 1):
        to = dst[starts[i] : starts[i + 1]]
        better = dist[i] + 1 < dist[to]
        dist[to[better]] = dist[i] + 1
        prev[to[better]] = i
    path = [n - 1]
    while path[-1] != 0:
        path.append(int(prev[path[-1]]))
    return np.array(path[::-1], dtype=np.int64)


def _alone_clip(clip: Clip, track: Track) -> Clip:
    return clip.with_tracks([track if t.id == track.id else t for t in clip.tracks])


def _verify(meter: ErrorMeter, reduced: Clip) -> float:
    worst, _ = meter.point_errors(reduced)
    return float(worst.max(initial=0.0))


def exact_alone(
    meter: ErrorMeter, world: tuple[np.ndarray, np.ndarray], clip: Clip, track: Track, limit: float, args
) -> tuple[int, float, int]:
    """(verified fewest keys, its measured error in metres, edges found feasible) of ``track`` alone at ``limit``
    (see the module docstring)."""
    ch = _channel(meter, world, track)
    n = track.keys
    for k in _constant_candidates(ch):
        if _constant_cost(ch, k) <= limit:
            one = track.with_keys(track.times[k : k + 1].copy(), track.values[k : k + 1].copy())
            err = _verify(meter, _alone_clip(clip, one))
            if err <= limit:
                return 1, err, 0
    cand = _free_runs(ch, args.free * limit) if args.free > 0 else np.arange(n)
    nc = len(cand)
    src, dst, cost = [np.arange(nc - 1)], [np.arange(1, nc)], [np.zeros(nc - 1)]
    alive = np.arange(nc)
    for d in _spans(nc, args.max_span, args.dense):
        alive = alive[alive + d <= nc - 1]
        if not len(alive):
            break
        c = _edge_costs(ch, cand[alive], cand[alive + d])
        ok = c <= limit
        src.append(alive[ok])
        dst.append(alive[ok] + d)
        cost.append(c[ok])
        alive = alive[c <= args.stop * limit]
    src_a, dst_a, cost_a = np.concatenate(src), np.concatenate(dst), np.concatenate(cost)
    threshold = limit
    for _ in range(20):
        use = cost_a <= threshold
        keep = cand[_fewest_keys(nc, src_a[use], dst_a[use])]
        err = _verify(meter, _alone_clip(clip, track.subset(keep)))
        if err <= limit:
            return len(keep), err, int(use.sum() - (nc - 1))
        threshold *= 1.0 - 1e-7
    raise RuntimeError(f"{track.id}: exact alone selection does not verify ({err} > {limit})")


# ------------------------------------------------------------------------------------------------ kfusd-level alone


class _LevelSearch:
    """kfusd's planner for one clip at bound E, each group searched alone (see the module docstring)."""

    def __init__(self, clip: Clip, meter: ErrorMeter, limit: float, weight_limit: float) -> None:
        budget = hierarchy_budget(meter, clip)
        tolerances = track_tolerances(
            clip, budget, max_error_m=limit, max_rotation_deg=None, max_weight_error=weight_limit
        )
        self.groups = prepare_groups(clip, tolerances, meter.times)
        # as reduce_bounded, plus 3 doublings: a group alone may take far more than its first-order share
        top = int(np.ceil(LEVEL_STEP * np.log2(max(2.0 * budget.max_chain, 2.0)))) + 3 * LEVEL_STEP
        self.planner = Planner(self.groups, multiplier_grid(-2 * LEVEL_STEP, top), DEFAULT_MAX_SPAN, batched=False)
        self.clip, self.meter, self.limit = clip, meter, limit
        self.index = {m.track.id: gi for gi, g in enumerate(self.groups) for m in g.members}

    def search(self, track_id: str) -> tuple[int, float]:
        """(fewest keys of a verified level, its error in metres); every key if no level verifies."""
        gi = self.index[track_id]
        top = len(self.planner.multipliers) - 1
        tried: dict[int, tuple[bool, int, float]] = {}

        def ok(level: int) -> bool:
            if level not in tried:
                sel = [np.arange(g.n, dtype=np.int64) for g in self.groups]
                sel[gi] = self.planner.keys(gi, level)
                err = _verify(self.meter, assemble(self.clip, self.groups, sel))
                tried[level] = (err <= self.limit, self.planner.count(gi, level), err)
            return tried[level][0]

        one = 2 * LEVEL_STEP
        good, bad = (one, None) if ok(one) else (None, one)
        while good is not None and bad is None and good < top:
            nxt = min(good + LEVEL_STEP, top)
            good, bad = (nxt, bad) if ok(nxt) else (good, nxt)
        while good is None and bad > 0:
            nxt = max(bad - LEVEL_STEP, 0)
            good, bad = (nxt, bad) if ok(nxt) else (good, nxt)
        if good is not None and bad is not None:
            while bad - good > 1:
                mid = (good + bad) // 2
                good, bad = (mid, bad) if ok(mid) else (good, mid)
        passed = [(count, err) for p, count, err in tried.values() if p]
        return min(passed) if passed else (self.groups[gi].n, 0.0)


# ------------------------------------------------------------------------------------------------ per file


@dataclass
class Row:
    """One moving track: keys of each solution."""

    anim: str
    track_id: str
    kind: Kind
    original: int
    gt: int
    kf: int
    kf_refit: int
    floor: int
    floor_err_m: float
    level: int | None
    level_err_m: float | None


@dataclass
class FileResult:
    label: str
    e_m: float
    gt_keys: int
    rows: list[Row] = field(default_factory=list)
    gt_anim_err: dict[str, float] = field(default_factory=dict)
    kf_err: dict[str, tuple[float, float]] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    limits: dict[str, float] = field(default_factory=dict)
    """The bound each animation was reduced and its floor searched at (E, or GT's error on it)."""
    note: str = ""


def bench_file(src: Path, label: str, work: Path, args) -> FileResult | None:
    original = GltfFile.load(src)
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    gt_dest = work / f"{src.stem}.gt.glb"
    run = gltf_transform_resample(src, gt_dest)
    if not run.ok:
        print(f"\n== {label}: gltf-transform failed: {run.failure()}")
        return None
    gt = GltfFile.load(gt_dest)
    fig = compare(original, gt)
    seconds["gltf-transform + measure"] = time.perf_counter() - t0
    e_m = fig.position_max_m
    res = FileResult(label, e_m, fig.keys_moving, seconds=seconds)
    res.gt_anim_err = {c.name: c.position_max_m for c in fig.clips}
    if e_m <= EXACT_M:
        res.note = f"gltf-transform exact ({e_m * 1e3:.3g} mm): no equal-error comparison"
        return res
    weight_limit = fig.weights_max if fig.weights_max is not None else DEFAULT_MAX_WEIGHT_ERROR
    weight_limit = max(weight_limit, TINY_M)
    gt_keys = gt_keys_by_track(original, gt)
    for key in ("kfusd", "kfusd refit", "floor", "kf-level"):
        seconds[key] = 0.0
    for a, anim in enumerate(original.animations):
        clip = anim.clip
        moving = moving_ids(original, a)
        if not moving:
            continue
        limit = fig.clips[a].position_max_m if args.per_animation else e_m
        if limit <= EXACT_M:
            res.note = f"{anim.name}: gltf-transform exact there, skipped"
            continue
        res.limits[anim.name] = limit
        t = time.perf_counter()
        kf = reduce_bounded(clip, max_error_m=limit, max_weight_error=weight_limit)
        seconds["kfusd"] += time.perf_counter() - t
        t = time.perf_counter()
        kfr = reduce_bounded(clip, max_error_m=limit, max_weight_error=weight_limit, refit=True)
        seconds["kfusd refit"] += time.perf_counter() - t
        res.kf_err[anim.name] = (kf.error.position_max_m, kfr.error.position_max_m)
        t = time.perf_counter()
        meter = ErrorMeter(clip, None, DEFAULT_VIRTUAL_DISTANCE_M)
        world = _world(meter)
        floors = {}
        for tid in moving:
            track = clip.track(tid)
            supported = track.kind in (Kind.ROTATION, Kind.TRANSLATION) and track.joint >= 0
            supported &= track.interpolation == Interpolation.LINEAR and len(clip.groups()[track.group]) == 1
            floors[tid] = exact_alone(meter, world, clip, track, limit * (1 + SLACK), args) if supported else None
        seconds["floor"] += time.perf_counter() - t
        t = time.perf_counter()
        levels = {}
        if not args.no_level:
            search = _LevelSearch(clip, meter, limit * (1 + SLACK), weight_limit)
            levels = {tid: search.search(tid) for tid in moving}
        seconds["kf-level"] += time.perf_counter() - t
        for tid, kind in moving.items():
            fl = floors[tid]
            lv = levels.get(tid)
            if fl is None:  # not a single LINEAR rotation/translation channel: kfusd's level search stands in
                fl = (lv[0], lv[1], 0) if lv is not None else (clip.track(tid).keys, 0.0, 0)
                res.note = "some groups use kf-level as floor (not single LINEAR rotation/translation channels)"
            res.rows.append(
                Row(
                    anim.name,
                    tid,
                    kind,
                    clip.track(tid).keys,
                    gt_keys[(a, tid)],
                    kf.clip.track(tid).keys,
                    kfr.clip.track(tid).keys,
                    fl[0],
                    fl[1],
                    None if lv is None else lv[0],
                    None if lv is None else lv[1],
                )
            )
    return res


# ------------------------------------------------------------------------------------------------ printing


def _ratio(x: int | None, gt: int) -> str:
    return "-" if x is None or not gt else f"{x / gt:.3f}"


def _sums(rows: list[Row]) -> dict[str, int | None]:
    level = None if any(r.level is None for r in rows) else sum(r.level for r in rows)
    return {
        "original": sum(r.original for r in rows),
        "gt": sum(r.gt for r in rows),
        "kf": sum(r.kf for r in rows),
        "kf_refit": sum(r.kf_refit for r in rows),
        "floor": sum(r.floor for r in rows),
        "level": level,
    }


HEAD = (
    f"  {'':<22} {'orig keys':>9} {'GT keys':>8} {'kfusd':>14} {'kfusd refit':>14} {'alone floor':>14} "
    f"{'alone kf-level':>15}"
)


def _line(name: str, s: dict[str, int | None], gt: int) -> str:
    def cell(k: str, w: int) -> str:
        x = s[k]
        return f"{'-' if x is None else x} ({_ratio(x, gt)})".rjust(w)

    return f"  {name[:22]:<22} {s['original']:>9} {s['gt']:>8} {cell('kf', 14)} {cell('kf_refit', 14)} " + (
        f"{cell('floor', 14)} {cell('level', 15)}"
    )


def print_file(res: FileResult) -> None:
    print(f"\n== {res.label}: gltf-transform's measured max error E = {res.e_m * 1e3:.4f} mm; GT keys {res.gt_keys}")
    if not res.rows:
        print(f"  {res.note}")
        return
    print("  keys of moving channels (ratio to GT keys):")
    print(HEAD)
    anims = list(dict.fromkeys(r.anim for r in res.rows))
    if len(anims) > 1:
        for name in anims:
            rows = [r for r in res.rows if r.anim == name]
            s = _sums(rows)
            own = res.gt_anim_err.get(name, float("nan")) * 1e3
            print(
                _line(name, s, s["gt"])
                + f"   (GT's error on it {own:.4f} mm; bound used {res.limits[name] * 1e3:.4f} mm)"
            )
    s = _sums(res.rows)
    print(_line("file", s, s["gt"]))
    if s["gt"] != res.gt_keys:
        print(f"  (per-track GT keys sum to {s['gt']}, compare() counts {res.gt_keys})")
    for name, (e, er) in res.kf_err.items():
        print(
            f"  kfusd verified error on {name}: {e * 1e3:.4f} mm, refit {er * 1e3:.4f} mm "
            f"(bound {res.limits[name] * 1e3:.4f} mm)"
        )
    worst_floor = max(r.floor_err_m for r in res.rows)
    print(f"  alone floor: every group verified alone within its bound (worst {worst_floor * 1e3:.4f} mm)")
    below_gt = [r for r in res.rows if r.gt < r.floor]
    below_kf = [r for r in res.rows if r.kf < r.floor]
    print(
        f"  groups keeping fewer keys than their alone floor (where the floor does not hold): GT {len(below_gt)}"
        f" of {len(res.rows)}"
        + (f" ({below_gt[0].track_id}: {below_gt[0].gt} < {below_gt[0].floor}...)" if below_gt else "")
        + f", kfusd {len(below_kf)}"
        + (f" ({below_kf[0].track_id}: {below_kf[0].kf} < {below_kf[0].floor}...)" if below_kf else "")
    )
    if any(r.level is not None and r.level < r.floor for r in res.rows):
        print("  note: kf-level below the floor for some group (the floor's scan or pre-pass missed an edge)")
    print("  per track kind:")
    print(HEAD)
    for kind in (Kind.ROTATION, Kind.TRANSLATION, Kind.SCALE, Kind.WEIGHTS):
        rows = [r for r in res.rows if r.kind == kind]
        if rows:
            k = _sums(rows)
            print(_line(f"{kind.value} ({len(rows)} ch.)", k, k["gt"]))
    print("  seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in res.seconds.items()))
    if res.note:
        print(f"  note: {res.note}")


def print_summary(results: list[FileResult], per_animation: bool) -> None:
    bound = "GT's error on each animation" if per_animation else "gltf-transform's measured max error E"
    print(f"\n== summary: keys at {bound} (ratio to gltf-transform's keys)")
    print(
        "| file | GT keys | E mm | kfusd keys | kfusd refit keys | alone floor keys | alone kf-level keys |\n"
        "|---|---|---|---|---|---|---|"
    )
    for res in results:
        if not res.rows:
            print(f"| {res.label} | {res.gt_keys} | {res.e_m * 1e3:.4f} | {res.note} | | | |")
            continue
        s = _sums(res.rows)
        g = s["gt"]

        def cell(k: str, s=s, g=g) -> str:
            return "-" if s[k] is None else f"{s[k]} ({_ratio(s[k], g)})"

        print(
            f"| {res.label} | {g} | {res.e_m * 1e3:.4f} | {cell('kf')} | {cell('kf_refit')} | {cell('floor')} | "
            f"{cell('level')} |"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", default=list(DEFAULT_FILES), help="file stems (default: %(default)s)")
    parser.add_argument("--stop", type=float, default=4.0, help="stop a start key's scan at an edge > STOP x E")
    parser.add_argument("--max-span", type=int, default=DEFAULT_MAX_SPAN, help="longest edge scanned, in keys")
    parser.add_argument("--dense", type=int, default=64, help="every span up to DENSE is scanned, then ~6%% steps")
    parser.add_argument(
        "--free", type=float, default=1e-5, help="drop the inside of runs reproduced within FREE x E first (0: off)"
    )
    parser.add_argument(
        "--per-animation", action="store_true", help="bound each animation by GT's error on it (default: file max)"
    )
    parser.add_argument("--no-level", action="store_true", help="skip the kfusd-level alone search")
    args = parser.parse_args(argv)
    if not node_tools_present():
        print("node tools missing: run `bash scripts/setup-node.sh`", file=sys.stderr)
        return 1
    t_start = time.perf_counter()
    work_dir = tempfile.mkdtemp(prefix="kfusd-ratio-floor-")
    work = Path(work_dir)
    try:
        inputs = [(p, str(p.relative_to(CORPUS / "gltf"))) for p in corpus_files() if p.stem in args.only]
        for name in CMU_CLIPS:
            bvh = CORPUS / "bvh" / f"{name}.bvh"
            if name in args.only and bvh.exists():
                dest = work / f"{name}.glb"
                convert(bvh, dest)
                inputs.append((dest, f"{name}.glb (from BVH)"))
        results = []
        for src, label in inputs:
            res = bench_file(src, label, work, args)
            if res is not None:
                print_file(res)
                results.append(res)
        print_summary(results, args.per_animation)
    finally:
        shutil.rmtree(work_dir, ignore_errors=True)
    print(f"\ntotal {time.perf_counter() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
